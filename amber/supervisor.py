"""Process supervisor behind ``amber up`` and ``amber demo``.

Starts each service of the process list as its own OS process (never forked from a
process that holds a Zenoh session (docs/ARCHITECTURE.md, Library facts), but spawned with ``subprocess``),
once the services it needs are alive; restarts a crashed service with exponential
backoff; kills and restarts a service that runs but has lost its liveliness for too
long (hung); reports a crash loop; stops everything on request: SIGTERM to each process
group, then SIGKILL after a deadline, so nothing is left behind. Each service logs to
``<log_dir>/<name>.log`` (appended across restarts).

The supervisor does not import Zenoh: liveliness is asked through the ``is_alive``
callable it is given, so it is unit-testable.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from amber.processes import LaunchContext, ProcessSpec

log = logging.getLogger("amber.supervisor")


@dataclass
class SupervisorOptions:
    """Tuning of the supervisor (wall-clock seconds: it supervises OS processes).

    Attributes:
        log_dir: Directory of the per-service log files.
        common_args: Zenoh flags passed to every service (``--connect ...``, ``--robot ...``).
        backoff_initial_s, backoff_max_s: Restart delay doubles from initial up to max.
        crash_loop_restarts, crash_loop_window_s: This many restarts within the window is
            reported as a crash loop.
        stop_deadline_s: After SIGTERM, SIGKILL whatever is still running after this long.
        start_timeout_s: How long a dependency may take to become alive before the
            dependant is started anyway (and the wait is reported).
        service_args: Extra flags per service name (e.g. ``--user sim`` in the secure
            deployment), placed after ``common_args``.
        service_env: Extra environment per service name (e.g. ``AMBER_PASSWORD``: a password
            in the environment is not visible in ``ps`` like a ``--password`` flag would be).
        hang_timeout_s: A service whose process runs but whose liveliness token has been gone
            this long (after it was alive once) is hung: it is killed (SIGKILL to its group)
            and restarted like a crash. 0 disables the watchdog.
    """

    log_dir: Path = Path("logs")
    common_args: list[str] = field(default_factory=list)
    backoff_initial_s: float = 1.0
    backoff_max_s: float = 30.0
    crash_loop_restarts: int = 5
    crash_loop_window_s: float = 60.0
    stop_deadline_s: float = 10.0
    start_timeout_s: float = 120.0
    service_args: dict[str, list[str]] = field(default_factory=dict)
    service_env: dict[str, dict[str, str]] = field(default_factory=dict)
    hang_timeout_s: float = 30.0


@dataclass
class ManagedProcess:
    """Supervisor state of one service."""

    spec: ProcessSpec
    popen: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    restart_times: list[float] = field(default_factory=list)
    next_start: float = 0.0
    backoff_s: float = 1.0
    crash_loop: bool = False
    last_exit: int | None = None
    started: bool = False
    was_alive: bool = False
    lost_since: float | None = None
    hang_kills: int = 0


class Supervisor:
    """Runs and watches the services of a process list."""

    def __init__(
        self,
        specs: Sequence[ProcessSpec],
        context: LaunchContext,
        options: SupervisorOptions,
        is_alive: Callable[[str], bool],
        python: str = sys.executable,
    ) -> None:
        self.context = context
        self.options = options
        self.is_alive = is_alive
        self.python = python
        self.processes = {
            spec.name: ManagedProcess(spec, backoff_s=options.backoff_initial_s) for spec in specs
        }
        self.stopping = threading.Event()
        self.killed_at_stop: list[str] = []
        """Services that ignored SIGTERM for ``stop_deadline_s`` and were SIGKILLed."""
        self._waiting_since: dict[str, float] = {}
        options.log_dir.mkdir(parents=True, exist_ok=True)

    def command(self, spec: ProcessSpec) -> list[str]:
        """The command line that starts ``spec``."""
        if spec.command == "router":
            return [
                self.python,
                "-m",
                "amber.cli",
                "router",
                *self.options.service_args.get(spec.name, []),
                *spec.args(self.context),
            ]
        return [
            self.python,
            "-m",
            "amber.cli",
            "service",
            spec.name,
            *self.options.common_args,
            *self.options.service_args.get(spec.name, []),
            *spec.args(self.context),
        ]

    def _spawn(self, proc: ManagedProcess) -> None:
        log_path = self.options.log_dir / f"{proc.spec.name}.log"
        with log_path.open("ab") as log_file:
            log_file.write(f"\n==== start {time.strftime('%Y-%m-%dT%H:%M:%S')} ====\n".encode())
            log_file.flush()
            proc.popen = subprocess.Popen(
                self.command(proc.spec),
                stdout=log_file,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=dict(
                    os.environ,
                    PYTHONUNBUFFERED="1",
                    **self.options.service_env.get(proc.spec.name, {}),
                ),
                start_new_session=True,  # own process group: signals reach its children too
            )
        proc.started = True
        log.info("started %s (pid %d), log %s", proc.spec.name, proc.popen.pid, log_path)

    def _ready_to_start(self, proc: ManagedProcess, now: float) -> bool:
        if now < proc.next_start:
            return False
        missing = [n for n in proc.spec.needs if n in self.processes and not self.is_alive(n)]
        if not missing:
            self._waiting_since.pop(proc.spec.name, None)
            return True
        since = self._waiting_since.setdefault(proc.spec.name, now)
        if now - since > self.options.start_timeout_s:
            log.warning(
                "%s: %s not alive after %.0f s; starting anyway",
                proc.spec.name,
                ", ".join(missing),
                now - since,
            )
            self._waiting_since.pop(proc.spec.name, None)
            return True
        return False

    def poll(self) -> None:
        """One supervision pass: start what may start, notice exits, schedule restarts."""
        now = time.monotonic()
        for proc in self.processes.values():
            if self.stopping.is_set():
                return
            if proc.popen is None:
                if self._ready_to_start(proc, now):
                    self._spawn(proc)
                continue
            code = proc.popen.poll()
            if code is None:
                continue
            proc.last_exit = code
            proc.popen = None
            proc.restarts += 1
            proc.restart_times = [
                t for t in proc.restart_times if now - t < self.options.crash_loop_window_s
            ] + [now]
            if len(proc.restart_times) >= self.options.crash_loop_restarts and not proc.crash_loop:
                proc.crash_loop = True
                log.error(
                    "%s is crash-looping: %d exits in %.0f s (last exit code %d); see its log",
                    proc.spec.name,
                    len(proc.restart_times),
                    self.options.crash_loop_window_s,
                    code,
                )
            proc.next_start = now + proc.backoff_s
            log.warning(
                "%s exited with %d; restart in %.1f s", proc.spec.name, code, proc.backoff_s
            )
            proc.backoff_s = min(proc.backoff_s * 2, self.options.backoff_max_s)

    def mark_healthy(self, name: str) -> None:
        """Reset ``name``'s backoff once it has run well (called when it is alive)."""
        proc = self.processes[name]
        proc.backoff_s = self.options.backoff_initial_s
        proc.crash_loop = False

    def check_hangs(self, now: float | None = None) -> None:
        """Kill services that run but lost liveliness for ``hang_timeout_s`` (see options).

        A frozen process (deadlock, SIGSTOP, swapped out) keeps its PID, so :meth:`poll`
        sees no exit; its liveliness token vanishes after the Zenoh lease. Killing it hands
        it to the normal restart-with-backoff path on the next :meth:`poll`.
        """
        if self.options.hang_timeout_s <= 0:
            return
        now = time.monotonic() if now is None else now
        # While a supervised router is away every token vanishes with it: the services are
        # waiting to reconnect, not hung (the router itself is judged by its own liveness).
        router_down = any(
            p.spec.command == "router" and not self.is_alive(p.spec.name)
            for p in self.processes.values()
        )
        for proc in self.processes.values():
            if proc.popen is None or proc.popen.poll() is not None:
                proc.was_alive, proc.lost_since = False, None
                continue
            if router_down and proc.spec.command != "router":
                proc.lost_since = None
                continue
            if self.is_alive(proc.spec.name):
                proc.was_alive, proc.lost_since = True, None
                continue
            if not proc.was_alive:
                continue  # still starting: dependency waits and start-up are not hangs
            if proc.lost_since is None:
                proc.lost_since = now
            elif now - proc.lost_since >= self.options.hang_timeout_s:
                log.error(
                    "%s (pid %d) runs but has not been alive for %.0f s: hung; killing it",
                    proc.spec.name,
                    proc.popen.pid,
                    now - proc.lost_since,
                )
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.popen.pid, signal.SIGKILL)
                proc.hang_kills += 1
                proc.was_alive, proc.lost_since = False, None

    def run(self, until: Callable[[], bool] | None = None, period_s: float = 0.2) -> None:
        """Supervise until :meth:`stop` is called or ``until()`` returns True."""
        healthy_since: dict[str, float] = {}
        while not self.stopping.is_set():
            self.poll()
            self.check_hangs()
            now = time.monotonic()
            for name, proc in self.processes.items():
                if proc.popen is not None and self.is_alive(name):
                    first = healthy_since.setdefault(name, now)
                    if now - first > self.options.crash_loop_window_s:
                        self.mark_healthy(name)
                else:
                    healthy_since.pop(name, None)
            if until is not None and until():
                return
            self.stopping.wait(period_s)

    def pids(self) -> dict[str, int]:
        """Process id of each running service (name → pid)."""
        return {
            name: proc.popen.pid
            for name, proc in self.processes.items()
            if proc.popen is not None and proc.popen.poll() is None
        }

    def all_alive(self) -> bool:
        """True when every supervised service's liveliness token is visible."""
        return all(self.is_alive(name) for name in self.processes)

    def stop(self) -> None:
        """SIGTERM every service (reverse order), SIGKILL stragglers after the deadline."""
        self.stopping.set()
        running = [
            p
            for p in reversed(list(self.processes.values()))
            if p.popen is not None and p.popen.poll() is None
        ]
        for proc in running:
            assert proc.popen is not None
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.popen.pid, signal.SIGTERM)
        deadline = time.monotonic() + self.options.stop_deadline_s
        for proc in running:
            assert proc.popen is not None
            try:
                proc.popen.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning(
                    "%s ignored SIGTERM for %.0f s; killing",
                    proc.spec.name,
                    self.options.stop_deadline_s,
                )
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.popen.pid, signal.SIGKILL)
                self.killed_at_stop.append(proc.spec.name)
                proc.popen.wait(5)
            log.info("stopped %s (exit %s)", proc.spec.name, proc.popen.returncode)
            proc.popen = None
