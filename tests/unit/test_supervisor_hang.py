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
