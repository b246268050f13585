"""Wheel odometry integration and its error model (pure)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.services.sim.odometry import OdometryNoise, WheelOdometry

R, B = 0.16, 0.56
NOISELESS = OdometryNoise(0.0, 0.0, 2.0, 0.0)


def feed(
    odometry: WheelOdometry, rates: tuple[float, float], duration: float, hz: float = 50.0
) -> float:
    """Wheel angular rates (rad/s) held for ``duration`` s, sampled at ``hz``; returns the
    duration actually fed (whole samples), s."""
    steps = round(duration * hz)
    angles = np.array(odometry.last_angles)
    stamp = odometry.stamp
    for _ in range(steps):
        angles = angles + np.array(rates) / hz
        stamp += 1.0 / hz
        odometry.update(angles, stamp)
    return steps / hz


# A wheel that turns less than STANDSTILL_RAD per step counts as standing still, so the
# rates are either 0 or clearly above that resolution.
WHEEL_RATE = st.one_of(st.just(0.0), st.floats(0.01, 3.0), st.floats(-3.0, -0.01))


@settings(max_examples=40, deadline=None, derandomize=True)
@given(WHEEL_RATE, WHEEL_RATE, st.floats(0.5, 4.0))
def test_constant_wheel_rates_give_the_exact_arc(
    left: float, right: float, duration: float
) -> None:
    odometry = WheelOdometry(R, B, NOISELESS, np.random.default_rng(0))
    odometry.reset(1.0, 2.0, 0.3, stamp=0.0, angles=np.zeros(2))
    duration = feed(odometry, (left, right), duration)
    v = R * (left + right) / 2
    w = R * (right - left) / B
    if abs(w) < 1e-9:
        x, y = 1.0 + v * duration * math.cos(0.3), 2.0 + v * duration * math.sin(0.3)
    else:
        x = 1.0 + v / w * (math.sin(0.3 + w * duration) - math.sin(0.3))
        y = 2.0 - v / w * (math.cos(0.3 + w * duration) - math.cos(0.3))
    # Midpoint integration is exact for arcs up to O(dθ³) per step.
    assert odometry.x == pytest.approx(x, abs=1e-4)
    assert odometry.y == pytest.approx(y, abs=1e-4)
    assert math.remainder(odometry.yaw - (0.3 + w * duration), 2 * math.pi) == pytest.approx(
        0.0, abs=1e-9
    )
    assert odometry.linear_x == pytest.approx(v, abs=1e-9)
    assert odometry.angular_z == pytest.approx(w, abs=1e-9)


def test_radius_error_makes_a_straight_drive_curve() -> None:
    noise = OdometryNoise(encoder_noise_std=0.0, slip_std=0.0, wheel_radius_error_std=0.01)
    odometry = WheelOdometry(R, B, noise, np.random.default_rng(3))
    odometry.reset(0.0, 0.0, 0.0, stamp=0.0, angles=np.zeros(2))
    feed(odometry, (3.0, 3.0), 10.0)  # ≈ 4.8 m straight
    assert abs(odometry.yaw) > 1e-3  # a systematic heading drift
    assert odometry.x == pytest.approx(4.8, rel=0.05)


def test_noise_is_reproducible_by_seed() -> None:
    def run(seed: int) -> tuple[float, float, float]:
        odometry = WheelOdometry(R, B, OdometryNoise(), np.random.default_rng(seed))
        odometry.reset(0.0, 0.0, 0.0, stamp=0.0, angles=np.zeros(2))
        feed(odometry, (2.0, 2.5), 5.0)
        return odometry.x, odometry.y, odometry.yaw

    assert run(5) == run(5)
    assert run(5) != run(6)


def test_standing_still_does_not_drift() -> None:
    odometry = WheelOdometry(R, B, OdometryNoise(), np.random.default_rng(1))
    odometry.reset(1.0, 1.0, 0.5, stamp=0.0, angles=np.zeros(2))
    feed(odometry, (2.0, 2.0), 1.0)
    pose = (odometry.x, odometry.y, odometry.yaw)
    feed(odometry, (0.0, 0.0), 10.0)
    assert (odometry.x, odometry.y, odometry.yaw) == pose
    assert odometry.linear_x == 0.0 and odometry.angular_z == 0.0
    feed(odometry, (2.0, 2.0), 1.0)  # moves again after the pause
    assert odometry.x > pose[0] + 0.2
