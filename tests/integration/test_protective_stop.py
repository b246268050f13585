"""The arm is driven into a wall it cannot know about; the protective stop fires and the
mission goes on.

The whole stack (sim, localisation, base and arm planners, mission) at rtf 4 in the
default room's geometry with a glass pane (``sensed = false``: no lidar or depth ray stops
at it) 10 cm in front of the east wall, across the first station's second column. The arm
planner's collision world is right to call that space free (its rays pass through), so
the planned move drives the detector into the pane. Checked: the sim's safety controller
latches a protective stop and halts the arm before the probe gets to where the move was
taking it, the mission unlocks it, backs off and goes on to measure the columns beyond
the pane, and the pane's column gets no reading.
"""

from __future__ import annotations

from pathlib import Path

from conftest import ROOT, Stack, wait_for_mission

from amber.common.bus import Latest, call, subscribe
from amber.common.messages.core import SafetyStatus
from amber.common.messages.mission import MissionProgress, MissionRef, MissionSpec, StartRequest
from amber.services.scan_mission.service import STORE_NAME
from amber.services.scan_mission.store import ResultsStore

SERVICES = ("sim", "localization", "base_planner", "arm_planner", "scan_mission")
WORLD = ROOT / "tests" / "integration" / "data" / "glass_pane_room.toml"
SPEC = MissionSpec(walls=[1], spacing=0.3, heights=[1.1], mode="stop", dwell=0.5)
PANE_Y = (0.30, 0.54)
END_STATES = ("completed", "canceled", "failed")
#: Wall seconds to the third measured point on a loaded 2-core machine.
TIMEOUT_S = 300.0
#: How far into the pane the move at its column would take the probe, m: the detector
#: centre at the 0.12 m standoff (x = 5.88) and the probe 3.5 cm beyond it, against the
#: pane's face at x = 5.90. The stop fires within a physics step of the contact (0.4 to
#: 3.3 mm in, measured) and the held arm brakes over up to 7 mm more (worst 10.5 mm in,
#: measured): a halted arm stays short of this.
PLANNED_PENETRATION_M = 0.015


def test_arm_driven_into_an_unseen_pane_is_stopped_and_the_mission_goes_on(
    stack: Stack, tmp_path: Path
) -> None:
    results = tmp_path / "results"
    stack.start("sim", "--world", str(WORLD), "--rtf", "4")
    stack.start(
        "localization", "--map", "maps/default_room.yaml", "--initial-pose", "3", "2.5", "0"
    )
    stack.start("base_planner", "--map", "maps/default_room.yaml")
    stack.start("arm_planner")
    stack.start("scan_mission", "--results-dir", str(results))
    safety: Latest[SafetyStatus] = Latest()
    _sub = subscribe(stack.session, stack.keys.sim_safety, SafetyStatus, safety)
    for service in SERVICES:
        stack.wait_alive(service, timeout=120)
    mid = "itest-stop"
    call(
        stack.session,
        stack.keys.scan_mission_srv_start,
        StartRequest(spec=SPEC, mission_id=mid),
        MissionProgress,
        timeout=30.0,
    )
    # Past the pane: the first column (y = 0.12) and two beyond it (0.71, 1.01).
    progress = wait_for_mission(
        stack, mid, lambda p: p.state in END_STATES or p.points.measured >= 3, TIMEOUT_S
    )
    assert progress.state == "running", progress
    call(
        stack.session,
        stack.keys.scan_mission_srv_cancel,
        MissionRef(mission_id=mid),
        MissionProgress,
        timeout=30.0,
    )
    wait_for_mission(stack, mid, lambda p: p.state in END_STATES, 120.0)

    status = safety.get()
    assert status is not None
    assert status.protective_stops >= 1, status
    assert "touched obstacle_2" in status.fault, status.fault  # the pane
    assert not status.protective_stop, "the mission left the stop latched"
    assert status.min_arm_clearance_m > -PLANNED_PENETRATION_M, status
    with ResultsStore(results / STORE_NAME) as store:
        rows = store.rows(mid)
    measured = [r for r in rows if r["status"] == "measured"]
    assert not [r for r in measured if PANE_Y[0] <= r["y"] <= PANE_Y[1]], measured
    assert [r for r in measured if r["y"] > PANE_Y[1]], "nothing measured beyond the pane"
