"""Robot and operator on two hosts (network namespaces joined by a veth pair).

Runs the ``network`` phase of ``amber bench reliability`` on a short wall section: a
mission started from the operator's namespace completes across the link (``tc netem``
50 ± 10 ms and 2 % loss where the kernel has it), and with the mission service run with
``--require-operator`` a cut of the link pauses the mission, the robot stands still (sim
ground truth and joints) until the link returns, and the mission then completes with
every point stored once. Skipped, with the reason, where namespaces cannot be made.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from amber.bench.reliability import KILL_SPEC, namespaces_unavailable, network
from amber.common.messages.mission import MissionSpec

#: Fewer points than the bench's mission: the test stays short.
SPEC = MissionSpec(walls=KILL_SPEC.walls, spacing=0.4, heights=[1.0], name="network")


@pytest.mark.integration
@pytest.mark.skipif(bool(namespaces_unavailable()), reason=namespaces_unavailable())
def test_mission_across_a_link_and_through_a_link_cut(tmp_path: Path) -> None:
    report = network(tmp_path, seed=11, timeout_s=600.0, spec=SPEC, partition_s=12.0)
    if "network_skipped" in report:
        pytest.skip(report["network_skipped"])
    assert "network_error" not in report, report
    assert report["veth_mission_completed"], report
    if report["netem_applied"]:
        assert report["netem_mission_completed"], report
    assert report["netem_lost_measurements"] == report["netem_duplicated_measurements"] == 0
    assert report["partition_paused"], report
    assert report["partition_robot_still"], report
    assert report["partition_mission_state"] == "completed", report
    assert report["partition_lost_measurements"] == 0
    assert report["partition_duplicated_measurements"] == 0
    assert report["partition_fault_rows"] == 0, report["partition_fault_reasons"]
    assert report["partition_recovered"], report
