"""RRT-Connect's budget is counted in validity checks, not wall seconds: a slower machine
(or a faster sim) gets the same plan, and a solve that cannot succeed stops when its
checks are spent."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from amber.services.arm_planner.core import ArmPlanner
from amber.services.arm_planner.planners import PlanFailed

from .scene import facing_wall, wall_cloud

X_WALL = 0.9

PLAN = """
import json, sys, time
import numpy as np
sys.path.insert(0, {here!r})
from scene import facing_wall, wall_cloud
from amber.services.arm_planner.core import ArmPlanner
planner = ArmPlanner(seed=5)
planner.collision.set_environment(wall_cloud({x_wall}), planner.arm.home)
if {slow}:
    valid = planner.collision.is_valid
    def slow_valid(q):
        end = time.perf_counter() + 2e-4  # ~5x a check's own cost: a loaded machine
        while time.perf_counter() < end:
            pass
        return valid(q)
    planner.collision.is_valid = slow_valid
rrt = planner.planners["rrt_connect"]
start = planner.solve_ik(facing_wall(0.8, 0.35, 1.3), planner.arm.home)[0].q
goal = planner.solve_ik(facing_wall(0.8, -0.35, 0.6), planner.arm.home)[0].q
# Through RRT-Connect's own tree (not the direct joint move).
raw = rrt._solve(start, [goal], 4000)
print(json.dumps({{"raw": raw.round(12).tolist(), "checks": rrt.checks}}))
"""


def _plan_in_fresh_process(slow: bool) -> dict[str, object]:
    # A fresh process each: OMPL's random generator is seeded once per process.
    code = PLAN.format(here=str(Path(__file__).parent), x_wall=X_WALL, slow=slow)
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
        env=dict(os.environ, PYTHONHASHSEED="0"),
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_slower_validity_check_gives_the_same_tree_and_path() -> None:
    fast = _plan_in_fresh_process(slow=False)
    slow = _plan_in_fresh_process(slow=True)
    assert fast["checks"] == slow["checks"]
    assert np.array_equal(np.array(fast["raw"]), np.array(slow["raw"]))


def test_a_solve_stops_when_its_checks_are_spent() -> None:
    planner = ArmPlanner(seed=5)
    planner.collision.set_environment(wall_cloud(X_WALL), planner.arm.home)
    rrt = planner.planners["rrt_connect"]
    # A move along the wall that needs a tree (the straight joint move is blocked) and
    # far more than 30 checks to find one.
    start = planner.solve_ik(facing_wall(0.8, 0.35, 1.3), planner.arm.home)[0].q
    goal = planner.solve_ik(facing_wall(0.8, -0.35, 0.6), planner.arm.home)[0].q
    assert not planner.collision.motion_valid(start, goal, 0.02)
    before = rrt.checks
    with pytest.raises(PlanFailed, match="30 validity checks"):
        rrt._solve(start, [goal], 30)
    spent = rrt.checks - before
    # One RRT-Connect iteration checks at most a few extension steps (each a motion
    # check at 0.02 rad over ≤ 0.8 rad): the overshoot is bounded by one iteration.
    assert 30 <= spent <= 30 + 2 * int(0.8 / 0.02 + 2)


def test_a_goal_beyond_the_joint_limits_is_refused_not_waited_for() -> None:
    """OMPL skips a goal outside its bounds and then waits for a valid one without a
    single check, so the check budget never ran out (a mission's move hung 900 s)."""
    planner = ArmPlanner(seed=5)
    rrt = planner.planners["rrt_connect"]
    start = planner.arm.home.copy()
    beyond = planner.arm.home.copy()
    beyond[0] = planner.arm.upper[0] + 0.05
    began = time.monotonic()
    with pytest.raises(PlanFailed, match="outside the joint limits"):
        rrt._solve(start, [beyond], 4000)
    assert time.monotonic() - began < 5.0
    # A goal off by rounding is clamped onto the limit and planned to.
    near = planner.arm.home.copy()
    near[0] = planner.arm.upper[0] + 1e-9
    path = rrt._solve(start, [near], 4000)
    assert path[-1][0] == planner.arm.upper[0]


def test_a_solve_that_counts_no_checks_still_ends_at_its_wall_limit() -> None:
    """The backstop: a solve whose checks are not counted (as while OMPL waits for a
    valid goal) ends after ``wall_limit_s``, not never."""
    planner = ArmPlanner(seed=5)
    rrt = planner.planners["rrt_connect"]
    rrt.wall_limit_s = 0.5
    start = planner.arm.home.copy()
    goal = planner.arm.home.copy()
    goal[1] += 0.5
    ends = (tuple(start), tuple(goal))

    def only_the_ends(state: object) -> bool:  # uncounted; nothing between them is free
        q = tuple(float(state[i]) for i in range(6))  # type: ignore[index]
        return q in ends

    rrt._valid = only_the_ends  # type: ignore[method-assign]
    began = time.monotonic()
    with pytest.raises(PlanFailed):
        rrt._solve(start, [goal], 10)
    assert time.monotonic() - began < 10.0
