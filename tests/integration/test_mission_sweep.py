"""A sweep on the whole stack: sim, localisation, base and arm planners, mission.

The default room's east wall (wall 1), two 0.1 m rows (band 0.85–1.05 m) at 0.3 m/s. The
mission is canceled once the first station's sweep is stored, so the test covers one wall
section. Checked from the store: every 0.1 s reading of the section has the detector's
measured path (start and end in ``map``), orientation and joints; the detector moved at
the requested speed along the rows, at the standoff, facing the wall; the readings fill
the section's cells; nothing is duplicated.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
from conftest import Stack, wait_for_mission

from amber.common.bus import call
from amber.common.geometry import quat_to_matrix
from amber.common.messages.mission import MissionProgress, MissionRef, MissionSpec, StartRequest
from amber.services.scan_mission.service import STORE_NAME
from amber.services.scan_mission.store import ResultsStore

SERVICES = ("sim", "localization", "base_planner", "arm_planner", "scan_mission")
SPEED = 0.3
SPEC = MissionSpec(walls=[1], band=[0.85, 1.05], sweep_speed=SPEED, followups=False)
END_STATES = ("completed", "canceled", "failed")
#: Wall seconds to the first stored sweep at rtf 4 on a loaded 2-core machine.
TIMEOUT_S = 300.0


def test_one_wall_section_is_swept_at_constant_speed(stack: Stack, tmp_path: Path) -> None:
    results = tmp_path / "results"
    stack.start("sim", "--world", "worlds/default_room.toml", "--rtf", "4")
    stack.start(
        "localization", "--map", "maps/default_room.yaml", "--initial-pose", "3", "2.5", "0"
    )
    stack.start("base_planner", "--map", "maps/default_room.yaml")
    stack.start("arm_planner")
    stack.start("scan_mission", "--results-dir", str(results))
    for service in SERVICES:
        stack.wait_alive(service, timeout=120)
    started = call(
        stack.session,
        stack.keys.scan_mission_srv_start,
        StartRequest(spec=SPEC, mission_id="itest-sweep"),
        MissionProgress,
        timeout=30.0,
    )
    mid = started.mission_id
    first = wait_for_mission(
        stack, mid, lambda p: p.state in END_STATES or p.station >= 1, TIMEOUT_S
    )
    assert first.state not in END_STATES, first
    call(
        stack.session,
        stack.keys.scan_mission_srv_cancel,
        MissionRef(mission_id=mid),
        MissionProgress,
        timeout=30.0,
    )
    wait_for_mission(stack, mid, lambda p: p.state in END_STATES, 300.0)

    with ResultsStore(results / STORE_NAME) as store:
        plan = store.plan(mid)
        readings = [r for r in store.readings(mid) if r["station"] == 0]
        rows = store.rows(mid)
    station = plan.stations[0]
    wall = next(w for w in plan.walls if w.wall_id == 1)
    assert len(plan.heights) == 2
    assert len(readings) >= 20
    stamps = [r["stamp"] for r in readings]
    assert all(b > a for a, b in itertools.pairwise(stamps))  # none twice
    start = np.array([[r["x0"], r["y0"], r["z0"]] for r in readings])
    end = np.array([[r["x1"], r["y1"], r["z1"]] for r in readings])
    mid_xy = 0.5 * (start + end)
    distance = np.array([wall.distance(p) for p in mid_xy])
    on_row = np.min(np.abs(mid_xy[:, 2:3] - np.array([plan.heights])), axis=1) < 0.01
    # At the standoff (the lidar-corrected wall is within a couple of cm of the map's).
    near = on_row & (np.abs(distance - SPEC.standoff) < 0.03)
    assert near.sum() >= 10
    # The detector axis is horizontal and normal to the wall while it sweeps.
    for r in np.array(readings, dtype=object)[near]:
        axis = quat_to_matrix(r["qx"], r["qy"], r["qz"], r["qw"])[:, 2]
        assert abs(axis[2]) < 0.05 and float(axis[:2] @ -wall.normal) > 0.99
    # The measured speed of the readings along the rows: the requested one, away from the
    # ends of the rows where it accelerates and turns.
    speeds = np.linalg.norm(end - start, axis=1) / np.array([r["dwell_s"] for r in readings])
    along = np.array([wall.along(p) for p in mid_xy])
    section = [p.u for p in plan.points if p.point_id in set(station.point_ids)]
    # Readings taken standing (at a sweep's first pose while its trajectory is planned;
    # where a cut sweep resumes mid-row, that is inside the row) are no sweep: the detector
    # did not move during them.
    moving = np.linalg.norm(end - start, axis=1) > 1e-3
    inner = near & moving & (along > min(section) + 0.08) & (along < max(section) - 0.08)
    assert inner.sum() >= 5
    assert np.median(speeds[inner]) == np.clip(np.median(speeds[inner]), 0.9 * SPEED, 1.1 * SPEED)
    # Every planned point of the section has a row, measured from its cell's readings.
    section_rows = [r for r in rows if r["point_id"] in set(station.point_ids)]
    assert len(section_rows) == len(station.point_ids)
    measured = [r for r in section_rows if r["status"] == "measured"]
    assert len(measured) >= 0.9 * len(section_rows), [r["reason"] for r in section_rows]
    assert len(readings) and len(joints := readings[0]["joints0"]) == 6 and all(np.isfinite(joints))
