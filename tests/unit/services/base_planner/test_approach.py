"""The final approach converges inside the tolerance without oscillating."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from amber.common.geometry import wrap_angle
from amber.services.base_planner.approach import FinalApproach

DT = 0.05


def simulate(
    approach: FinalApproach, pose: list[float], steps: int, noise: float = 0.0, seed: int = 0
) -> tuple[list[float], list[float], list[str]]:
    """Unicycle with the base's acceleration limits; the controller sees a noisy pose."""
    rng = np.random.default_rng(seed)
    v = w = 0.0
    yaw_rates: list[float] = []
    phases: list[str] = []
    for _ in range(steps):
        seen = (
            pose[0] + noise * rng.standard_normal(),
            pose[1] + noise * rng.standard_normal(),
            pose[2] + noise * rng.standard_normal(),
        )
        cmd_v, cmd_w = approach.step(seen)
        phases.append(approach.phase)
        if approach.phase == "rotate":
            yaw_rates.append(cmd_w)
        for _ in range(10):
            h = DT / 10
            v += float(np.clip(cmd_v - v, -0.8 * h, 0.8 * h))
            w += float(np.clip(cmd_w - w, -2.0 * h, 2.0 * h))
            pose[0] += v * math.cos(pose[2]) * h
            pose[1] += v * math.sin(pose[2]) * h
            pose[2] = wrap_angle(pose[2] + w * h)
    return pose, yaw_rates, phases


def sign_changes(values: list[float]) -> int:
    signs = [math.copysign(1.0, x) for x in values if abs(x) > 1e-9]
    return sum(1 for a, b in itertools.pairwise(signs) if a != b)


@pytest.mark.parametrize(
    "start",
    [
        (-0.5, 0.04, 0.1),  # on the lead-in, a little off the line
        (-0.3, -0.06, -0.4),
        (0.05, 0.02, 0.0),  # just past the goal
        (-0.2, 0.15, 1.2),  # far off the goal heading
        (0.1, -0.1, 2.8),  # facing away
        (0.0, 0.0, 1.0),  # on the point, wrong yaw
    ],
)
def test_final_approach_converges_without_oscillation(start: tuple[float, float, float]) -> None:
    goal = (2.0, 1.0, 0.3)
    c, s = math.cos(goal[2]), math.sin(goal[2])
    pose = [
        goal[0] + c * start[0] - s * start[1],
        goal[1] + s * start[0] + c * start[1],
        goal[2] + start[2],
    ]
    approach = FinalApproach(goal, xy_tolerance=0.03, yaw_tolerance=math.radians(1.0))
    pose, yaw_rates, phases = simulate(approach, pose, steps=1200)
    assert approach.phase == "done"
    assert math.hypot(pose[0] - goal[0], pose[1] - goal[1]) < 0.03
    assert abs(wrap_angle(pose[2] - goal[2])) < math.radians(1.0)
    assert sign_changes(yaw_rates) <= 1
    assert approach.reversals <= 1
    # once done it stays done: no command flips back to translate/rotate
    assert "translate" not in phases[phases.index("done") :]


def test_latch_holds_under_pose_noise() -> None:
    goal = (0.0, 0.0, 0.0)
    approach = FinalApproach(goal, xy_tolerance=0.03, yaw_tolerance=math.radians(1.0))
    pose, _, _ = simulate(approach, [-0.4, 0.02, 0.05], steps=600)
    assert approach.phase == "done"
    # localisation jitter well inside the hysteresis band must not restart the motion
    pose_before = list(pose)
    pose, _, phases = simulate(approach, pose, steps=400, noise=0.004, seed=3)
    assert all(p == "done" for p in phases)
    assert pose == pose_before
