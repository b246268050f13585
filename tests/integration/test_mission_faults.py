"""A frozen planner pauses the mission; after SIGCONT the mission recovers.

The whole stack on one wall section of default_room at rtf 4. While the arm is scanning,
the arm planner is frozen with SIGSTOP (its sockets stay open, so only timeouts tell):
its calls time out, the mission pauses with the reason, and no point is stored as
unreachable for it. After SIGCONT the mission runs again and measures more points.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

from conftest import Stack, wait_for_mission

from amber.common.bus import call
from amber.common.messages.mission import MissionProgress, MissionRef, MissionSpec, StartRequest
from amber.services.scan_mission.service import STORE_NAME
from amber.services.scan_mission.store import ResultsStore

SERVICES = ("sim", "localization", "base_planner", "arm_planner", "scan_mission")
SPEC = MissionSpec(walls=[1], spacing=0.3, heights=[0.9, 1.3], mode="stop", followups=False)
END_STATES = ("completed", "canceled", "failed")
TIMEOUT_S = 600.0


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
    scanning = wait_for_mission(
        stack, mid, lambda p: p.state in END_STATES or p.points.measured >= 2, TIMEOUT_S
    )
    assert scanning.state == "running", scanning

    os.kill(arm.popen.pid, signal.SIGSTOP)
    try:
        paused = wait_for_mission(stack, mid, lambda p: p.state != "running", 120.0)
        assert paused.state == "paused", paused
        assert "arm planner" in paused.detail, paused.detail
        frozen = paused.points
    finally:
        os.kill(arm.popen.pid, signal.SIGCONT)

    recovered = wait_for_mission(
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
    wait_for_mission(stack, mid, lambda p: p.state in END_STATES, 300.0)
    with ResultsStore(results / STORE_NAME) as store:
        rows = store.rows(mid)
    # the freeze cost no point: nothing stored as unreachable on account of the planner
    assert not [r for r in rows if r["status"] != "measured" and "arm planner" in r["reason"]]
    assert arm.alive()
