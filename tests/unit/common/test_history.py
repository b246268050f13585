"""The stamped history buffer: interpolation, ends, resets, trimming, waiting."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.common.geometry import SE2
from amber.common.history import StampedHistory, interpolate_array, interpolate_se2

stamps_st = st.lists(
    st.floats(0.0, 100.0, allow_nan=False), min_size=2, max_size=40, unique=True
).map(sorted)


@settings(max_examples=100, deadline=None)
@given(stamps=stamps_st, slope=st.floats(-3, 3), frac=st.floats(0.0, 1.0))
def test_linear_values_interpolate_exactly(stamps: list[float], slope: float, frac: float) -> None:
    history: StampedHistory[float] = StampedHistory(lambda a, b, f: a + f * (b - a))
    for t in stamps:
        history.add(t, slope * t)
    query = stamps[0] + frac * (stamps[-1] - stamps[0])
    value = history.at(query)
    assert value is not None
    assert value == pytest.approx(slope * query, abs=1e-9 * (1 + abs(slope) * 100))


@settings(max_examples=100, deadline=None)
@given(yaw0=st.floats(-math.pi, math.pi), turn=st.floats(-3.0, 3.0), f=st.floats(0.0, 1.0))
def test_se2_interpolation_turns_the_short_way_and_stays_wrapped(
    yaw0: float, turn: float, f: float
) -> None:
    a, b = SE2(0.0, 0.0, yaw0), SE2(1.0, 2.0, yaw0 + turn)
    mid = interpolate_se2(a, b, f)
    assert -math.pi <= mid.yaw <= math.pi
    assert math.cos(mid.yaw - (yaw0 + f * turn)) == pytest.approx(1.0, abs=1e-9)
    assert (mid.x, mid.y) == pytest.approx((f, 2 * f))


@settings(max_examples=100, deadline=None)
@given(stamps=stamps_st, query=st.floats(-10.0, 110.0, allow_nan=False))
def test_nearest_is_the_closest_stamp(stamps: list[float], query: float) -> None:
    history: StampedHistory[float] = StampedHistory(capacity=100)
    for t in stamps:
        history.add(t, t)
    best = history.nearest(query)
    assert best is not None
    assert abs(best - query) == min(abs(t - query) for t in stamps)


def test_ends_clamp_within_the_tolerances_and_answer_none_beyond() -> None:
    history: StampedHistory[float] = StampedHistory(lambda a, b, f: a + f * (b - a))
    assert history.at(1.0) is None and history.newest() is None
    history.add(1.0, 10.0)
    history.add(2.0, 20.0)
    assert history.at(1.0) == 10.0 and history.at(2.0) == 20.0
    assert history.at(0.95) is None and history.at(2.05) is None
    assert history.at(0.95, before=0.1) == 10.0
    assert history.at(2.05, after=0.1) == 20.0
    assert history.at(2.2, after=0.1) is None


def test_a_reset_starts_over_and_an_equal_stamp_replaces() -> None:
    history: StampedHistory[float] = StampedHistory()
    history.add(1.0, 1.0)
    history.add(2.0, 2.0)
    history.add(2.0, 3.0)
    assert len(history) == 2 and history.newest() == (2.0, 3.0)
    history.add(0.5, -1.0)  # time went backwards: the sim was reset
    assert history.resets == 1 and len(history) == 1 and history.at(1.5) is None
    assert history.newest_stamp == 0.5


def test_capacity_and_age_limits() -> None:
    by_count: StampedHistory[int] = StampedHistory(capacity=3)
    by_age: StampedHistory[int] = StampedHistory(keep_s=1.0)
    for k in range(10):
        by_count.add(0.5 * k, k)
        by_age.add(0.5 * k, k)
    assert len(by_count) == 3 and by_count.at(3.0) is None
    assert len(by_age) == 3 and by_age.at(3.5) == 7  # 3.5, 4.0 and 4.5 are kept


def test_arrays_interpolate_element_wise_and_step_without_interpolation() -> None:
    joints: StampedHistory[np.ndarray] = StampedHistory(interpolate_array)
    joints.add(0.0, np.zeros(6))
    joints.add(1.0, np.ones(6))
    assert joints.at(0.25) == pytest.approx(np.full(6, 0.25))
    steps: StampedHistory[str] = StampedHistory()
    steps.add(0.0, "a")
    steps.add(1.0, "b")
    assert steps.at(0.99) == "a"


def test_wait_for_returns_when_the_stamp_arrives() -> None:
    history: StampedHistory[float] = StampedHistory()
    assert not history.wait_for(1.0, timeout=0.0)
    added = threading.Event()

    def produce() -> None:
        added.wait()
        history.add(1.0, 1.0)

    thread = threading.Thread(target=produce)
    thread.start()
    added.set()
    assert history.wait_for(1.0, timeout=10.0)
    thread.join()
