"""Supervisor hang watchdog: a running service that lost liveliness is killed and restarted."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from amber.common.world import Room, World
from amber.processes import LaunchContext, ProcessSpec
from amber.supervisor import Supervisor, SupervisorOptions


class SleeperSupervisor(Supervisor):
    """Runs a sleeping Python process instead of a service."""

    def command(self, spec: ProcessSpec) -> list[str]:
        return [sys.executable, "-c", "import time; time.sleep(600)"]


def make(tmp_path: Path, alive: set[str], hang_timeout_s: float) -> Supervisor:
    world = World(name="w", room=Room(outline=((0.0, 0.0), (1.0, 0.0), (1.0, 1.0))))
    context = LaunchContext(world, Path("w.toml"), Path("w.yaml"), 1.0, 0)
    options = SupervisorOptions(
        log_dir=tmp_path, backoff_initial_s=0.05, hang_timeout_s=hang_timeout_s
    )
    return SleeperSupervisor(
        [ProcessSpec("svc", lambda _: [])], context, options, alive.__contains__
    )


def test_a_service_that_stays_not_alive_after_being_alive_is_killed_and_restarted(
    tmp_path: Path,
) -> None:
    alive: set[str] = set()
    sup = make(tmp_path, alive, hang_timeout_s=0.3)
    try:
        sup.poll()
        proc = sup.processes["svc"]
        assert proc.popen is not None
        first_pid = proc.popen.pid
        sup.check_hangs()
        time.sleep(0.5)  # longer than the hang timeout: never alive yet, so not a hang
        sup.check_hangs()
        assert proc.hang_kills == 0
        alive.add("svc")
        sup.check_hangs()
        alive.discard("svc")  # frozen: the token vanished, the process still runs
        deadline = time.monotonic() + 10
        while proc.popen is None or proc.popen.pid == first_pid:
            sup.check_hangs()
            sup.poll()
            assert time.monotonic() < deadline, "hung service was not restarted"
            time.sleep(0.02)  # supervision period
        assert proc.hang_kills == 1 and proc.restarts == 1
    finally:
        sup.stop()


def test_watchdog_off_when_timeout_is_zero(tmp_path: Path) -> None:
    alive = {"svc"}
    sup = make(tmp_path, alive, hang_timeout_s=0.0)
    try:
        sup.poll()
        sup.check_hangs()
        alive.clear()
        sup.check_hangs()
        time.sleep(0.1)
        sup.check_hangs()
        assert sup.processes["svc"].hang_kills == 0
        assert sup.processes["svc"].popen is not None and sup.processes["svc"].popen.poll() is None
    finally:
        sup.stop()


def test_services_are_not_hung_while_the_supervised_router_is_down(tmp_path: Path) -> None:
    world = World(name="w", room=Room(outline=((0.0, 0.0), (1.0, 0.0), (1.0, 1.0))))
    context = LaunchContext(world, Path("w.toml"), Path("w.yaml"), 1.0, 0)
    options = SupervisorOptions(log_dir=tmp_path, backoff_initial_s=0.05, hang_timeout_s=0.2)
    alive = {"router", "svc"}
    specs = [
        ProcessSpec("router", lambda _: [], command="router"),
        ProcessSpec("svc", lambda _: []),
    ]
    sup = SleeperSupervisor(specs, context, options, alive.__contains__)
    try:
        sup.poll()
        sup.check_hangs()
        alive.clear()  # the router went away: every token with it
        started = time.monotonic()
        while time.monotonic() - started < 0.6:  # three hang timeouts
            sup.check_hangs()
            time.sleep(0.02)  # supervision period
        assert sup.processes["svc"].hang_kills == 0
        assert sup.processes["router"].hang_kills == 1  # the router itself is judged
        alive.add("router")  # back, but the service never reconnects: that is a hang
        deadline = time.monotonic() + 5
        while sup.processes["svc"].hang_kills == 0:
            sup.check_hangs()
            assert time.monotonic() < deadline, "a service lost with the router up was not killed"
            time.sleep(0.02)  # supervision period
    finally:
        sup.stop()


def test_router_entry_runs_amber_router_without_the_service_flags(tmp_path: Path) -> None:
    world = World(name="w", room=Room(outline=((0.0, 0.0), (1.0, 0.0), (1.0, 1.0))))
    context = LaunchContext(world, Path("w.toml"), Path("w.yaml"), 1.0, 0)
    options = SupervisorOptions(
        log_dir=tmp_path, common_args=["--connect", "tcp/127.0.0.1:1"], service_args={}
    )
    spec = ProcessSpec("router", lambda _: ["--listen", "tcp/127.0.0.1:2"], command="router")
    sup = Supervisor([spec], context, options, lambda _: False, python="py")
    assert sup.command(spec) == ["py", "-m", "amber.cli", "router", "--listen", "tcp/127.0.0.1:2"]
