"""The mapping bench's trajectory evaluation (no bus: the recorder's lists filled here)."""

from __future__ import annotations

import threading

import pytest

from amber.bench.mapping import PoseRecorder


def _recorder(slam: list[tuple[float, float, float, float]], truth_t: list[float]) -> PoseRecorder:
    rec = PoseRecorder.__new__(PoseRecorder)
    rec.lock = threading.Lock()
    rec.slam = slam
    rec.truth_t = truth_t
    rec.truth = [(0.5 * t, 0.0, 0.0) for t in truth_t]  # driving along x at 0.5 m/s
    return rec


def test_errors_against_the_interpolated_truth_in_stamp_order() -> None:
    truth_t = [0.02 * k for k in range(100)]
    # arrivals out of order must not matter; 1 cm off in y at t = 0.51
    rec = _recorder([(0.51, 0.255, 0.01, 0.0), (0.3, 0.15, 0.0, 0.0)], truth_t[::-1])
    errors, skipped = rec.errors()
    assert skipped == 0
    assert [s for s, _ in errors] == [0.3, 0.51]
    assert errors[0][1] == pytest.approx(0.0, abs=1e-9)
    assert errors[1][1] == pytest.approx(0.01, abs=1e-9)


def test_a_pose_inside_a_gap_of_the_truth_record_is_counted_not_scored() -> None:
    truth_t = [0.02 * k for k in range(20)] + [1.0 + 0.02 * k for k in range(20)]
    # at 0.7 s the truth record has no sample between 0.38 and 1.0 s
    rec = _recorder([(0.2, 0.1, 0.0, 0.0), (0.7, 0.35, 0.0, 0.0), (1.1, 0.55, 0.0, 0.0)], truth_t)
    errors, skipped = rec.errors()
    assert skipped == 1
    assert [s for s, _ in errors] == [0.2, 1.1]
