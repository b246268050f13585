"""A full results disk stops the mission with an error naming the disk; resume completes it.

Runs the ``disk_full`` phase of ``amber bench reliability`` on a short wall section: in a
private mount namespace the results directory is a small tmpfs, filled to the last byte
after a third of the points. The mission must end ``failed`` with code ``disk_full`` and
a detail naming the directory and the tmpfs; the SQLite store must pass
``PRAGMA integrity_check``; after the filler is removed, ``resume`` must complete the
mission with every planned point stored exactly once and write its report. Skipped,
with the reason, where a mount namespace cannot be made (not root).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from amber.bench.reliability import KILL_SPEC, disk_full, mount_namespace_unavailable
from amber.common.messages.mission import MissionSpec

#: A few points and no follow-ups (they would double the mission): the test stays short.
SPEC = MissionSpec(walls=KILL_SPEC.walls, spacing=0.6, heights=[1.0], followups=False, name="disk")


@pytest.mark.integration
@pytest.mark.skipif(bool(mount_namespace_unavailable()), reason=mount_namespace_unavailable())
def test_a_full_disk_stops_the_mission_cleanly_and_resume_completes_it(tmp_path: Path) -> None:
    report = disk_full(tmp_path, seed=11, timeout_s=300.0, spec=SPEC)
    if "disk_full_skipped" in report:
        pytest.skip(report["disk_full_skipped"])
    assert report["disk_full_state"] == "failed", report
    assert report["disk_full_error_code"] == "disk_full", report
    assert "results disk full" in report["disk_full_detail"], report
    assert "tmpfs mounted at" in report["disk_full_detail"], report
    assert report["disk_full_error"] is True, report
    assert report["disk_full_integrity"] == "ok", report
    # stopped at the fill: nothing measured after it was stored
    assert report["disk_full_rows_at_stop"] < report["disk_full_points_planned"], report
    assert report["disk_full_resume_state"] == "completed", report
    assert report["lost_measurements"] == report["duplicated_measurements"] == 0, report
    assert report["disk_full_fault_rows"] == 0, report["disk_full_fault_reasons"]
    assert report["disk_full_report_written"], report
    assert report["disk_full_clean_error"] is True, report
