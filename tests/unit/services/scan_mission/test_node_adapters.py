"""Bus-side helpers of the node that hold logic: pose interpolation, dwell integration."""

from __future__ import annotations

import math

import pytest

from amber.common.geometry import SE2
from amber.common.messages.core import RadiationReading
from amber.services.scan_mission.errors import DependencyUnavailable
from amber.services.scan_mission.node import PoseHistory, RadiationIntegrator


def test_pose_history_interpolates_and_wraps_yaw() -> None:
    history = PoseHistory()
    history.add(1.0, SE2(0.0, 0.0, math.pi - 0.1))
    history.add(2.0, SE2(1.0, 2.0, -math.pi + 0.1))
    mid = history.at(1.5, wall_timeout=0.0)
    assert math.isclose(mid.x, 0.5) and math.isclose(mid.y, 1.0)
    assert math.isclose(abs(math.remainder(mid.yaw, 2 * math.pi)), math.pi, abs_tol=1e-9)
    with pytest.raises(DependencyUnavailable):
        history.at(5.0, wall_timeout=0.0)


def test_radiation_integrator_sums_the_dwell_after_the_start() -> None:
    integrator = RadiationIntegrator()
    for k in range(1, 31):  # 10 Hz readings of 0.1 s
        counts = 10 if k <= 10 else 100
        integrator.add(
            RadiationReading(
                stamp=0.1 * k, dose_rate_usv_h=counts / 10.0, counts=counts, dwell_s=0.1
            )
        )
    reading = integrator.integrate(1.0, 1.0, wall_timeout=0.0)
    # Readings from 1.0 s on only (the arm had arrived): 10 × 100 counts.
    assert reading.counts == 1000 and math.isclose(reading.dwell_s, 1.0)
    assert math.isclose(reading.dose_rate_usv_h, 10.0)
    with pytest.raises(DependencyUnavailable):
        integrator.integrate(2.5, 1.0, wall_timeout=0.0)
