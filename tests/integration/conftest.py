"""Fixtures for multi-process integration tests over a real Zenoh session on loopback.

``stack`` opens a Zenoh session in router mode on a free loopback port inside the test
process; services are started as real processes (``python -m amber.cli service NAME``)
that connect to it, each with its own log file. Everything is stopped on teardown
(SIGTERM, then SIGKILL after a deadline), so no process outlives a test.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from amber.common.bus import call
from amber.common.errors import AmberError
from amber.common.keys import Keys
from amber.common.messages.mission import MissionProgress, MissionRef
from amber.common.session import SessionOptions, open_session

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    """A TCP port that is free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@dataclass
class ServiceProcess:
    """A service started by :class:`Stack`."""

    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path

    def log(self) -> str:
        """The service's log so far."""
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def alive(self) -> bool:
        """True while the process runs."""
        return self.popen.poll() is None


@dataclass
class Stack:
    """A router session plus the service processes of one test."""

    session: zenoh.Session
    keys: Keys
    endpoint: str
    log_dir: Path
    processes: list[ServiceProcess] = field(default_factory=list)

    def start(self, service: str, *args: str) -> ServiceProcess:
        """Start ``amber service <service> *args`` connected to this stack's router."""
        log_path = self.log_dir / f"{service}-{len(self.processes)}.log"
        log_file = log_path.open("wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        popen = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "amber.cli",
                "service",
                service,
                "--connect",
                self.endpoint,
                "--robot",
                self.keys.robot,
                *args,
            ],
            cwd=ROOT,
            stdout=log_file,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
        log_file.close()
        proc = ServiceProcess(service, popen, log_path)
        self.processes.append(proc)
        return proc

    def wait_alive(self, service: str, timeout: float = 60.0) -> None:
        """Wait (wall clock) until ``service``'s liveliness token is visible."""
        key = self.keys.alive(service)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for reply in self.session.liveliness().get(key, timeout=1.0):
                if reply.ok is not None:
                    return
            for proc in self.processes:
                if proc.name == service and not proc.alive():
                    raise AssertionError(
                        f"{service} exited with {proc.popen.returncode}:\n{proc.log()[-4000:]}"
                    )
            time.sleep(0.1)  # polling interval of the liveliness query, not a fixed wait
        raise AssertionError(f"{service} not alive after {timeout} s")

    def stop(self, proc: ServiceProcess, deadline_s: float = 10.0) -> int:
        """SIGTERM ``proc`` and wait; SIGKILL after ``deadline_s``. Returns the exit code."""
        if proc.alive():
            os.killpg(proc.popen.pid, signal.SIGTERM)
            try:
                proc.popen.wait(deadline_s)
            except subprocess.TimeoutExpired:
                os.killpg(proc.popen.pid, signal.SIGKILL)
                proc.popen.wait(5)
        return int(proc.popen.returncode)

    def stop_all(self) -> None:
        """Stop every process of this stack (reverse start order)."""
        for proc in reversed(self.processes):
            self.stop(proc)


@pytest.fixture
def stack(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Stack]:
    """A Zenoh router on a free loopback port and a way to start services against it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    options = SessionOptions(mode="router", listen=[endpoint], connect=[])
    robot = "itest"
    with open_session(options) as session:
        result = Stack(session=session, keys=Keys(robot), endpoint=endpoint, log_dir=tmp_path)
        try:
            yield result
        finally:
            result.stop_all()
            failed = getattr(request.node, "rep_call", None)
            if failed is not None and failed.failed:
                for proc in result.processes:
                    sys.stderr.write(f"\n----- {proc.name} log -----\n{proc.log()[-3000:]}\n")


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    """Expose the call-phase report to fixtures so logs are printed on failure."""
    outcome = yield
    report = outcome.get_result()  # type: ignore[attr-defined]
    if report.when == "call":
        item.rep_call = report  # type: ignore[attr-defined]


def mission_status(stack: Stack, mission_id: str) -> MissionProgress | None:
    """The mission's status, or None while the mission service does not answer."""
    try:
        return call(
            stack.session,
            stack.keys.scan_mission_srv_status,
            MissionRef(mission_id=mission_id),
            MissionProgress,
            timeout=10.0,
        )
    except AmberError:
        return None


def wait_for_mission(
    stack: Stack, mission_id: str, done: Callable[[MissionProgress], bool], timeout: float
) -> MissionProgress:
    """Poll the mission's status (wall clock) until ``done(progress)`` holds."""
    deadline = time.monotonic() + timeout
    seen: list[str] = []
    progress: MissionProgress | None = None
    while True:
        progress = mission_status(stack, mission_id) or progress
        if progress is not None:
            if not seen or seen[-1] != progress.state:
                seen.append(progress.state)
            if done(progress):
                return progress
        assert time.monotonic() < deadline, f"timed out; states {seen}, last {progress}"
        time.sleep(0.5)  # status poll interval, not a fixed wait for an outcome
