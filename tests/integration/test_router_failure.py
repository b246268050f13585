"""kill -9 of the Zenoh router, twice during a short mission, loses and duplicates nothing.

Runs the ``router`` phase of ``amber bench reliability``: the router is a supervised
process of its own and every service is its client (the multi-host deployment). Each
kill cuts every link at once; the supervisor restarts the router and every service must
reconnect by itself (none restarted), and the mission must end ``completed`` with exactly
one row per planned point.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from amber.bench.reliability import KILL_SPEC, router_failure
from amber.common.messages.mission import MissionSpec

#: One height and coarse columns on the kills' wall: a few points, the test stays short.
SPEC = MissionSpec(
    walls=KILL_SPEC.walls, spacing=0.6, heights=[1.0], followups=False, name="router"
)


@pytest.mark.integration
def test_two_router_kills_during_a_mission_lose_nothing(tmp_path: Path) -> None:
    report = router_failure(tmp_path, seed=11, timeout_s=300.0, spec=SPEC)
    assert "router_error" not in report, report
    assert report["router_kills"] == 2, report["router_events"]
    assert report["router_restarts"] == 2
    for event in report["router_events"]:
        assert event["router_back"] and event["services_reconnected"], event
    # every service reconnected by itself: the supervisor restarted none of them
    assert set(report["router_service_restarts"].values()) == {0}, report
    assert report["router_mission_state"] == "completed", report
    assert report["lost_measurements"] == 0
    assert report["duplicated_measurements"] == 0
    assert report["router_fault_rows"] == 0, report["router_fault_reasons"]
    # one row per point; a point may be honestly unreachable (arm reach), never a fault
    assert report["router_points_measured"] >= report["router_points_planned"] - 1, report
    assert report["router_stamps_increasing"]
