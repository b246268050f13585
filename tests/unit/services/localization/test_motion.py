"""Odometry motion model: samples have the moments of Probabilistic Robotics table 5.6."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amber.common.geometry import SE2
from amber.services.localization.motion import OdometryDelta, OdometryMotionModel


def test_decomposition_reconstructs_the_motion() -> None:
    before, after = SE2(1.0, 2.0, 0.3), SE2(1.4, 2.3, -0.2)
    d = OdometryDelta.between(before, after)
    heading = before.yaw + d.rot1
    assert before.x + d.trans * math.cos(heading) == pytest.approx(after.x)
    assert before.y + d.trans * math.sin(heading) == pytest.approx(after.y)
    assert before.yaw + d.rot1 + d.rot2 == pytest.approx(after.yaw)


def test_sample_moments_match_the_model() -> None:
    model = OdometryMotionModel(alpha1=0.1, alpha2=0.05, alpha3=0.02, alpha4=0.03)
    delta = OdometryDelta(rot1=0.2, trans=0.5, rot2=-0.1)
    start = np.array([1.0, 2.0, 0.3])
    n = 200_000
    out = model.sample(np.tile(start, (n, 1)), delta, np.random.default_rng(7))
    dx, dy = out[:, 0] - start[0], out[:, 1] - start[1]
    rot1 = np.arctan2(dy, dx) - start[2]
    trans = np.hypot(dx, dy)
    rot2 = (out[:, 2] - start[2] - rot1 + np.pi) % (2 * np.pi) - np.pi
    var = model.variances(delta)
    for samples, mean, variance in zip(
        (rot1, trans, rot2), (delta.rot1, delta.trans, delta.rot2), var
    ):
        assert samples.mean() == pytest.approx(mean, abs=4 * math.sqrt(variance / n))
        # Sample variance of n normals: relative std error sqrt(2/n) ≈ 0.3 %.
        assert samples.var() == pytest.approx(variance, rel=0.02)
    # Table 5.6's variances, written out (translation noise small enough that the
    # sampled translation never turns negative, which would alias rot1 by pi).
    assert var[0] == pytest.approx(0.1 * 0.2**2 + 0.05 * 0.5**2)
    assert var[1] == pytest.approx(0.02 * 0.5**2 + 0.03 * (0.2**2 + 0.1**2))
    assert var[2] == pytest.approx(0.1 * 0.1**2 + 0.05 * 0.5**2)


def test_backward_motion_is_not_a_half_turn() -> None:
    model = OdometryMotionModel()
    backward = OdometryDelta.between(SE2(0, 0, 0), SE2(-0.2, 0, 0))
    assert abs(backward.rot1) == pytest.approx(math.pi)
    forward = OdometryDelta.between(SE2(0, 0, 0), SE2(0.2, 0, 0))
    assert model.variances(backward) == pytest.approx(model.variances(forward))


def test_no_motion_no_noise() -> None:
    model = OdometryMotionModel()
    particles = np.array([[1.0, 1.0, 0.5], [2.0, 0.0, -1.0]])
    out = model.sample(particles, OdometryDelta(0.0, 0.0, 0.0), np.random.default_rng(0))
    np.testing.assert_allclose(out, particles)
