"""kill -9 of each service during a short mission loses and duplicates nothing.

Runs the ``kills`` phase of ``amber bench reliability`` (whole stack under the
supervisor, rtf 4, a few points of one wall): localisation, base planner, arm planner and the
mission service are each killed with SIGKILL at seeded random moments; the supervisor
restarts them, the mission pauses while they are away and is resumed after its own
kill. The store must then hold exactly one row per planned point, none of them a
fault stored as a result.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from amber.bench.reliability import KILL_SPEC, KILL_VICTIMS, kills
from amber.common.messages.mission import MissionSpec

#: The bench's stop-and-measure wall with one row and coarse columns: a few points (one at a
#: time, so the four kills fall at distinct moments); the test stays short.
SPEC = MissionSpec(
    walls=KILL_SPEC.walls, spacing=0.6, heights=[1.0], mode="stop", followups=False, name="kills"
)


@pytest.mark.integration
def test_kill_minus_nine_of_every_service_loses_nothing(tmp_path: Path) -> None:
    report = kills(tmp_path, seed=11, timeout_s=300.0, spec=SPEC)
    assert "kill_error" not in report, report
    assert report["kills"] == len(KILL_VICTIMS), report["kill_events"]
    assert all(e["restarted_alive"] for e in report["kill_events"]), report["kill_events"]
    assert report["kill_mission_state"] == "completed", report
    assert report["lost_measurements"] == 0
    assert report["duplicated_measurements"] == 0
    assert report["kill_fault_rows"] == 0, report["kill_fault_reasons"]
    assert report["kill_points_measured"] >= report["kill_points_planned"] - 2, report
    assert report["kill_stamps_increasing"]
    # the faults were seen as pauses, not as a failed mission
    assert "paused" in report["kill_states_seen"]
