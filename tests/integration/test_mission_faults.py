"""A frozen planner pauses the mission; after SIGCONT the mission recovers.

The whole stack on one wall section of default_room at rtf 4. While the arm is scanning,
the arm planner is frozen with SIGSTOP (its sockets stay open, so only timeouts tell):
its calls time out, the mission pauses with the reason, and no point is stored as
unreachable for it. After SIGCONT the mission runs again and measures more points.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from conftest import Stack

from amber.common.bus import call
from amber.common.errors import AmberError
from amber.common.messages.mission import MissionProgress, MissionRef, MissionSpec, StartRequest
from amber.services.scan_mission.service import STORE_NAME
from amber.services.scan_mission.store import ResultsStore

SERVICES = ("sim", "localization", "base_planner", "arm_planner", "scan_mission")
SPEC = MissionSpec(walls=[1], spacing=0.3, heights=[0.9, 1.3])
END_STATES = ("completed", "canceled", "failed")
TIMEOUT_S = 600.0


def _status(stack: Stack, mission_id: str) -> MissionProgress | None:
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


def _wait_for(stack: Stack, mission_id: str, done: object, timeout: float) -> MissionProgress:
    deadline = time.monotonic() + timeout
    seen: list[str] = []
    while True:
        progress = _status(stack, mission_id)
        if progress is not None:
            if not seen or seen[-1] != progress.state:
                seen.append(progress.state)
            if done(progress):  # type: ignore[operator]
                return progress
        assert time.monotonic() < deadline, f"timed out; states {seen}, last {progress}"
        time.sleep(0.5)  # status poll interval


def test_frozen_arm_planner_pauses_the_mission_and_it_recovers(
    stack: Stack, tmp_path: Path
) -> None:
    results = tmp_path / "results"
    stack.start("sim", "--world", "worlds/default_room.toml", "--rtf", "4")
    stack.start(
        "localization", "--map", "maps/default_room.yaml", "--initial-pose", "3", "2.5", "0"
    )
    stack.start("base_planner", "--map", "maps/default_room.yaml")
    arm = stack.start("arm_planner")
    stack.start("scan_mission", "--results-dir", str(results))
    for service in SERVICES:
        stack.wait_alive(service, timeout=120)
    mid = "faults-arm"
    call(
        stack.session,
        stack.keys.scan_mission_srv_start,
        StartRequest(spec=SPEC, mission_id=mid),
        MissionProgress,
        timeout=30.0,
    )
    scanning = _wait_for(
        stack, mid, lambda p: p.state in END_STATES or p.points.measured >= 2, TIMEOUT_S
    )
    assert scanning.state == "running", scanning

    os.kill(arm.popen.pid, signal.SIGSTOP)
    try:
        paused = _wait_for(stack, mid, lambda p: p.state != "running", 120.0)
        assert paused.state == "paused", paused
        assert "arm planner" in paused.detail, paused.detail
        frozen = paused.points
    finally:
        os.kill(arm.popen.pid, signal.SIGCONT)

    recovered = _wait_for(
        stack,
        mid,
        lambda p: (
            p.state in END_STATES or (p.state == "running" and p.points.measured > frozen.measured)
        ),
        TIMEOUT_S,
    )
    assert recovered.state == "running", recovered
    call(
        stack.session,
        stack.keys.scan_mission_srv_cancel,
        MissionRef(mission_id=mid),
        MissionProgress,
        timeout=30.0,
    )
    _wait_for(stack, mid, lambda p: p.state in END_STATES, 300.0)
    with ResultsStore(results / STORE_NAME) as store:
        rows = store.rows(mid)
    # the freeze cost no point: nothing stored as unreachable on account of the planner
    assert not [r for r in rows if r["status"] != "measured" and "arm planner" in r["reason"]]
    assert arm.alive()
