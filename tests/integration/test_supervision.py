"""Supervision: a frozen service looks unavailable within its lease and recovers after.

SIGSTOP freezes the localization process (its sockets stay open, so only the lease
notices): calls to it time out with ServiceUnavailable and its liveliness token vanishes
within the 3 s lease; after SIGCONT it answers again and is alive again. ``amber status``
reports the running service with its rates.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, Stack

from amber.common.bus import call
from amber.common.errors import ServiceUnavailable
from amber.common.messages.core import OccupancyGrid
from amber.common.session import LEASE_MS

LEASE_S = LEASE_MS / 1000.0


def token_present(stack: Stack, service: str) -> bool:
    """True if ``service``'s liveliness token answers a liveliness query now."""
    replies = stack.session.liveliness().get(stack.keys.alive(service), timeout=0.5)
    return any(reply.ok is not None for reply in replies)


def all_threads_stopped(pid: int) -> bool:
    """True once every thread of ``pid`` is in the stopped state (``T`` in /proc)."""
    states = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            states.append((task / "stat").read_text().rsplit(")", 1)[1].split()[0])
    return bool(states) and all(state in ("T", "t") for state in states)


def map_served(stack: Stack) -> bool:
    """True if the localization map query is answered now."""
    try:
        grid = call(
            stack.session, stack.keys.localization_srv_map, None, OccupancyGrid, timeout=2.0
        )
    except ServiceUnavailable:
        return False
    return grid.info.width > 0


def wait_for(predicate: object, timeout_s: float) -> float:
    """Poll ``predicate`` until true; returns the wall seconds it took."""
    started = time.monotonic()
    while not predicate():  # type: ignore[operator]
        if time.monotonic() - started > timeout_s:
            raise AssertionError(f"condition not met within {timeout_s} s")
        time.sleep(0.05)  # polling interval
    return time.monotonic() - started


def test_sigstop_makes_calls_time_out_and_liveliness_vanish_then_sigcont_recovers(
    stack: Stack,
) -> None:
    proc = stack.start("localization", "--map", "maps/default_room.yaml")
    stack.wait_alive("localization")
    key = stack.keys.localization_srv_map
    # The token is declared before the node's body declares its queryables: wait until served.
    wait_for(lambda: map_served(stack), 30.0)

    os.kill(proc.popen.pid, signal.SIGSTOP)
    try:
        frozen_at = time.monotonic()
        # kill() returns before a thread running on another core has stopped.
        wait_for(lambda: all_threads_stopped(proc.popen.pid), 5.0)
        with pytest.raises(ServiceUnavailable):
            grid = call(stack.session, key, None, OccupancyGrid, timeout=2.0)
            print(
                f"frozen service answered after {time.monotonic() - frozen_at:.3f} s: {grid.info}"
            )
        gone_after = wait_for(lambda: not token_present(stack, "localization"), 4 * LEASE_S)
        # Within the lease (plus one keep-alive period of slack for the liveliness query).
        assert time.monotonic() - frozen_at <= LEASE_S + 2.5, gone_after
    finally:
        os.kill(proc.popen.pid, signal.SIGCONT)

    wait_for(lambda: token_present(stack, "localization"), 30.0)
    grid = call(stack.session, key, None, OccupancyGrid, timeout=10.0)
    assert grid.info.width > 0
    assert proc.alive()


def test_status_shows_alive_services_with_rates(stack: Stack) -> None:
    stack.start("sim", "--world", "worlds/default_room.toml", "--rtf", "1")
    stack.wait_alive("sim")
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "amber.cli",
            "status",
            "--json",
            "--connect",
            stack.endpoint,
            "--robot",
            stack.keys.robot,
        ],
        cwd=ROOT,
        capture_output=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr.decode(errors="replace")
    status = json.loads(result.stdout)
    sim = status["sim"]
    assert sim["alive"] and sim["state"] == "ok"
    assert sim["rates"]["clock"] > 10.0 and sim["rates"]["scan"] > 5.0
    # A known service that is not running is listed as down, not left out.
    assert status["localization"] == {"alive": False}
