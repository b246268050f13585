"""The sim (the robot's driver) restarts mid-mission: the mission pauses and completes.

Runs the ``simrestart`` phase of ``amber bench reliability`` on a short wall section:
kill -9 of the sim after a third of the points; the supervisor restarts it, and from its
launch's state file it continues where the robot was (no jump), in a new odometry epoch.
Localisation (not restarted) must re-initialise from its last pose rather than difference
the new odometry frame against the old one, and then track the true pose; the mission
must pause while the sim is away, resume by itself and complete with one row per point.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from amber.bench.reliability import (
    KILL_SPEC,
    RESTART_POSE_ERROR_M,
    restart_jump_bound_m,
    sim_restart,
)
from amber.common.messages.mission import MissionSpec

#: A few points and no follow-ups (they would triple the mission): the test stays short.
SPEC = MissionSpec(
    walls=KILL_SPEC.walls, spacing=0.6, heights=[1.0], followups=False, name="simrestart"
)


@pytest.mark.integration
def test_a_sim_restart_pauses_the_mission_and_localisation_reinitialises(tmp_path: Path) -> None:
    report = sim_restart(tmp_path, seed=11, timeout_s=300.0, spec=SPEC)
    assert "sim_restart_error" not in report, report
    assert report["sim_restart_back"] and report["sim_restart_from_stored_state"], report
    # only the sim restarted: every other service rode it out
    assert report["sim_restart_service_restarts"]["sim"] == 1, report
    assert sum(report["sim_restart_service_restarts"].values()) == 1, report
    assert report["sim_restart_clock_after_s"] >= report["sim_restart_clock_before_s"], report
    # at most the motion of the last save period is lost (the sim resumes from its store)
    assert report["sim_restart_jump_m"] <= restart_jump_bound_m(), report
    assert report["sim_restart_localization_reinitialised"], report
    assert report["sim_restart_pose_samples"] > 10, report
    assert report["sim_restart_pose_error_max_m"] <= RESTART_POSE_ERROR_M, report
    assert report["sim_restart_paused"], report["sim_restart_logged_states"]
    assert report["sim_restart_mission_state"] == "completed", report
    assert report["lost_measurements"] == report["duplicated_measurements"] == 0, report
    assert report["sim_restart_fault_rows"] == 0, report["sim_restart_fault_reasons"]
    assert report["sim_restart_recovered"], report
