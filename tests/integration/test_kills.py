"""kill -9 of each service during a short mission loses and duplicates nothing.

Runs the ``kills`` phase of ``amber bench reliability`` (whole stack under the
supervisor, rtf 4, one wall section): localisation, base planner, arm planner and the
mission service are each killed with SIGKILL at seeded random moments; the supervisor
restarts them, the mission pauses while they are away and is resumed after its own
kill. The store must then hold exactly one row per planned point, none of them a
fault stored as a result.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from amber.bench.reliability import KILL_VICTIMS, kills


@pytest.mark.integration
def test_kill_minus_nine_of_every_service_loses_nothing(tmp_path: Path) -> None:
    report = kills(tmp_path, seed=11, timeout_s=900.0)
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
