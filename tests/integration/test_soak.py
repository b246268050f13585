"""Missions back to back under one stack: no lost rows, no leaking fds or threads.

Runs the ``soak`` phase of ``amber bench reliability`` with three short missions (the
bench runs whole rooms) under ``amber up``'s process list, the mapping service included.
Checked: every mission completes with one row per planned point
and no service restarts; from the end of the second mission (report written) to the end of
the third, no service gains a single fd or thread — a leak of one per mission (the
matplotlib font each report thread used to keep open) fails it. The first mission is the
warm-up: Zenoh maps a shared-memory segment per new peer and starts a watchdog thread
lazily. RSS is the bench's figure on whole rooms: on missions this short it is warm-up.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from amber.bench.reliability import KILL_SPEC, soak
from amber.common.messages.mission import MissionSpec

SPEC = MissionSpec(walls=KILL_SPEC.walls, spacing=0.6, heights=[1.0], followups=False, name="soak")


@pytest.mark.integration
def test_three_missions_back_to_back_leak_nothing(tmp_path: Path) -> None:
    report = soak(tmp_path, missions=3, spec=SPEC, timeout_s=600.0)
    assert "soak_error" not in report, report
    # the ends first: pytest cuts a long report's repr before them
    ends = report["soak_mission_ends"]
    assert report["soak_missions"] == 3 and report["soak_reports"] == 3, (ends, report)
    assert set(report["soak_restarts"].values()) == {0}, report
    assert report["soak_lost_measurements"] == report["soak_duplicated_measurements"] == 0
    second, third = report["soak_samples"][1], report["soak_samples"][2]
    for name, after in third.items():
        assert after["fds"] <= second[name]["fds"], (name, report["soak_samples"])
        assert after["threads"] <= second[name]["threads"], (name, report["soak_samples"])
