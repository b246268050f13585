"""The scan mission on the whole stack: sim, localisation, base and arm planners, mission.

One wall of the default room (wall 1, x = 6 m) at a coarse spacing and one height, so a
run takes a few minutes at ``--rtf 4``. Over the bus: start (accepted at once while it
plans), cancel after a few readings, resume, completion; then the store and the report
are checked — one row per planned point, honest unreachable rows, measured positions at
the planned points, report files written.
"""

from __future__ import annotations

import itertools
import json
import time
from pathlib import Path

import numpy as np
from conftest import Stack, wait_for_mission

from amber.common.bus import call
from amber.common.messages.mission import MissionProgress, MissionRef, MissionSpec, StartRequest
from amber.services.scan_mission.service import STORE_NAME
from amber.services.scan_mission.store import ResultsStore

SERVICES = ("sim", "localization", "base_planner", "arm_planner", "scan_mission")
SPEC = MissionSpec(walls=[1], spacing=0.3, heights=[0.9], mode="stop", followups=False)
END_STATES = ("completed", "canceled", "failed")
#: Wall seconds the whole mission may take at rtf 4 on a loaded 2-core machine.
MISSION_TIMEOUT_S = 900.0
#: A measured detector position may differ from its planned point by this much, m
#: (localisation error + lidar re-placement of the point against the fitted wall line).
POSITION_TOLERANCE_M = 0.12


def _completed_summary(path: Path, timeout: float) -> dict[str, object]:
    """The report is written by the worker after the state turns completed: wait for it."""
    deadline = time.monotonic() + timeout
    while True:
        if path.is_file():
            summary: dict[str, object] = json.loads(path.read_text())
            if summary.get("status") == "completed":
                return summary
        assert time.monotonic() < deadline, f"no completed summary at {path}"
        time.sleep(0.5)  # poll interval for the report file


def test_mission_on_the_stack_cancel_resume_complete(stack: Stack, tmp_path: Path) -> None:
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
        StartRequest(spec=SPEC, mission_id="itest-wall1"),
        MissionProgress,
        timeout=30.0,
    )
    # Accepted at once; the plan is made in the service's worker.
    assert started.mission_id == "itest-wall1" and started.state == "planning"
    mid = started.mission_id

    # Cancel over the bus after a few readings; the mission stays resumable.
    running = wait_for_mission(
        stack,
        mid,
        lambda p: p.state in END_STATES or p.points.measured >= 3,
        MISSION_TIMEOUT_S,
    )
    assert running.state not in END_STATES, running
    call(
        stack.session,
        stack.keys.scan_mission_srv_cancel,
        MissionRef(mission_id=mid),
        MissionProgress,
        timeout=30.0,
    )
    canceled = wait_for_mission(stack, mid, lambda p: p.state in END_STATES, 300.0)
    assert canceled.state == "canceled", canceled
    with ResultsStore(results / STORE_NAME) as store:
        before = {r["point_id"]: r for r in store.rows(mid)}
    assert 3 <= len(before) < canceled.points.planned

    call(
        stack.session,
        stack.keys.scan_mission_srv_resume,
        MissionRef(mission_id=mid),
        MissionProgress,
        timeout=30.0,
    )
    final = wait_for_mission(stack, mid, lambda p: p.state in END_STATES, MISSION_TIMEOUT_S)
    assert final.state == "completed", final

    with ResultsStore(results / STORE_NAME) as store:
        plan = store.plan(mid)
        rows = store.rows(mid)
        assert store.mission(mid).state == "completed"
    planned = {p.point_id: p for p in plan.points}
    ids = [r["point_id"] for r in rows]
    # Exactly one row per planned point: nothing lost, nothing duplicated by the resume.
    assert sorted(ids) == sorted(planned) and len(ids) == len(set(ids))
    after = {r["point_id"]: r for r in rows}
    for pid, row in before.items():
        assert after[pid] == row  # rows stored before the cancel were not redone
    measured = [r for r in rows if r["status"] == "measured"]
    others = [r for r in rows if r["status"] != "measured"]
    # The cancel came after three readings; under load the base planner can honestly
    # give up a station (stuck after its recoveries), so no share beyond those is asserted.
    assert len(measured) >= 3, [r["reason"] for r in others]
    assert not any("localization_stale" in r["reason"] for r in others)
    for row in others:
        assert row["status"] in ("unreachable", "skipped") and row["reason"]
        assert row["dose_rate_usv_h"] is None and row["counts"] is None
    for row in measured:
        assert row["counts"] is not None and row["dwell_s"] >= SPEC.dwell - 1e-6
        point = planned[row["point_id"]]
        error = float(np.linalg.norm(np.array([row["x"], row["y"], row["z"]]) - point.position))
        assert error < POSITION_TOLERANCE_M, (row["point_id"], error)
    # Every reading is its own: stamps strictly increase in storage order.
    stamps = [r["stamp"] for r in measured]
    assert all(b > a for a, b in itertools.pairwise(stamps))

    folder = results / mid
    summary = _completed_summary(folder / "summary.json", timeout=120.0)
    points = summary["points"]
    assert isinstance(points, dict)
    assert points["planned"] == len(planned) and points["measured"] == len(measured)
    assert (folder / "measurements.csv").is_file()
    assert (folder / "wall_1.png").is_file() and (folder / "top_view.png").is_file()
