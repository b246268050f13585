"""Robot and operator on two hosts (network namespaces joined by an emulated link).

Runs the ``network`` phase of ``amber bench reliability`` on a short wall section, in
one mission: the mission is started from the operator's namespace across a link with
50 ± 10 ms one-way delay and 2 % loss (``tc netem`` where the kernel has it, else the
TAP relay of ``amber.bench.linkemu``), and with the mission service run with
``--require-operator`` a cut of the link pauses it, the robot stands still (sim ground
truth and joints) until the link returns, and the mission then completes with every
point stored once. Skipped, with the reason, where namespaces cannot be made.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from amber.bench.reliability import KILL_SPEC, LINK, namespaces_unavailable, network
from amber.common.messages.mission import MissionSpec

#: Fewer points than the bench's mission: the test stays short.
SPEC = MissionSpec(
    walls=KILL_SPEC.walls, spacing=0.6, heights=[1.0], followups=False, name="network"
)


@pytest.mark.integration
@pytest.mark.skipif(bool(namespaces_unavailable()), reason=namespaces_unavailable())
def test_mission_across_a_lossy_link_and_through_a_link_cut(tmp_path: Path) -> None:
    report = network(
        tmp_path, seed=11, timeout_s=300.0, spec=SPEC, partition_s=8.0, one_mission=True
    )
    if "network_skipped" in report:
        pytest.skip(report["network_skipped"])
    assert "network_error" not in report, report
    assert report["link_emulator"] in ("netem", "tap_relay"), report
    # the link really delays: a TCP connect is one round trip, 2 × (50 ± 10) ms
    assert 2 * (LINK["delay_ms"] - LINK["jitter_ms"]) <= report["link_rtt_ms_median"] < 400.0
    if report["link_emulator"] == "tap_relay":
        # and really loses frames (2 %; a few hundred frames at least cross it)
        assert report["link_frames"] > 200 and 0.0 < report["link_loss_observed"] < 0.06, report
    assert report["partition_paused"], report
    assert report["partition_robot_still"], report
    assert report["netem_mission_state"] == "completed", report
    assert report["netem_lost_measurements"] == report["netem_duplicated_measurements"] == 0
    assert report["netem_fault_rows"] == 0, report["netem_fault_reasons"]
    assert report["netem_mission_completed"] and report["partition_recovered"], report
