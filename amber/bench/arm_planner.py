"""Benchmark of the arm planner on the wall-scan workload, with pyroboplan's RRT-Connect as
the peer on the same problems.

``amber bench arm_planner [--json] [--goals N] [--pyroboplan-problems N] [--seed S]``

Workload (``base_link`` frame, the arm base at ``MOUNTS.arm_base_xyz``): a wall parallel to the
robot's y–z plane; detector goals on the scan plane ``d`` in front of the arm base
(d ∈ [0.4, 0.8] m), heights 0.2–1.6 m above the floor, lateral −0.4…0.4 m, detector axis
normal to the wall (+x), ``5dof`` (roll free). The wall itself is a point cloud (2 cm grid,
plus floor points) ``STANDOFF`` behind the scan plane, fed through the same filter and octree
as the sim's depth points. Each wall is a zig-zag raster: rows 0.2 m apart, columns a random
5–10 cm apart. Consecutive visited goals on a row at most 10 cm apart are neighbour moves
(``cartesian`` planner, ``rrt_connect`` as fallback); moves to the next row, from home, or
across an unreachable gap are row moves (``rrt_connect``: the straight joint move if it is
free, else RRT-Connect; ``rrt_tree_*`` counts the moves that needed a tree).

Reachability: the UR5 (reach ≈ 0.85 m) on its 0.85 m pedestal cannot reach all of that box
with the detector horizontal. A grid goal counts as reachable if an oracle — the same IK with
64 random restarts and no time pressure — finds a collision-free solution for it; only those
goals are visited, and the number of sampled goals outside the reachable part is reported.
``success_rate`` is over the visited goals: a goal succeeds if the planner returns a validated
timed trajectory whose end pose is within 1 mm and 0.01 rad of the goal.

``collisions`` re-validates every returned path and every timed trajectory with an
independent collision model at 0.005 rad joint resolution (half the planner's).

``true_collisions``: every trajectory is also EXECUTED in the sim (MuJoCo, the servo
tracking included) with the base parked so that the sim's room wall stands where the
benchmark's wall cloud is, and the sim's safety controller measures the arm against the
true geometry (walls and floor, convex hulls of the collision meshes): a trajectory with
any arm contact counts; ``min_true_clearance_m`` is the smallest arm–world distance seen.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import platform
import statistics
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from amber.common.robot import MOUNTS
from amber.common.world import parse_world
from amber.services.arm_planner.collision import CollisionModel
from amber.services.arm_planner.core import ArmPlanner
from amber.services.arm_planner.errors import ArmPlannerError
from amber.services.arm_planner.ik import LevenbergMarquardtIK, pose_error
from amber.services.arm_planner.node import trajectory_message
from amber.services.arm_planner.planners import path_length
from amber.services.arm_planner.timing import TimedTrajectory, limit_ratio
from amber.services.sim.core import SimConfig, Simulation

STANDOFF = 0.10
"""Distance from the scan plane (detector goals) to the wall surface, m."""
ROW_HEIGHTS = np.round(np.arange(0.2, 1.61, 0.2), 3)
"""Scan rows, m above the floor."""
LATERAL = (-0.4, 0.4)
"""Lateral extent of a wall raster, m (base_link y)."""
DISTANCES = (0.4, 0.5, 0.6, 0.7, 0.8)
"""Scan-plane distances in front of the arm base, m."""
FACING_WALL = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
"""Detector orientation with +z along base_link +x (towards the wall)."""


@dataclass
class Goal:
    """A detector goal: 4×4 pose and whether it opens a row (a large move)."""

    pose: np.ndarray
    row_start: bool


def wall_points(x_wall: float, spacing: float = 0.02) -> np.ndarray:
    """Points of a wall face at ``x = x_wall`` and of the floor in front of it, base_link, m."""
    ys, zs = np.meshgrid(np.arange(-1.5, 1.5, spacing), np.arange(0.0, 2.2, spacing))
    wall = np.stack([np.full(ys.size, x_wall), ys.ravel(), zs.ravel()], axis=1)
    xf, yf = np.meshgrid(np.arange(0.5, x_wall, 0.05), np.arange(-1.5, 1.5, 0.05))
    floor = np.stack([xf.ravel(), yf.ravel(), np.zeros(xf.size)], axis=1)
    return np.vstack([wall, floor])


def goal_pose(x: float, y: float, z: float) -> np.ndarray:
    """Detector pose facing the wall at (x, y, z)."""
    pose = np.eye(4)
    pose[:3, :3] = FACING_WALL
    pose[:3, 3] = (x, y, z)
    return pose


def raster(d: float, rng: np.random.Generator) -> list[tuple[float, float, float]]:
    """Zig-zag grid of goal positions on the scan plane ``d`` in front of the arm base."""
    x = MOUNTS.arm_base_xyz[0] + d
    columns = [LATERAL[0] + float(rng.uniform(0.0, 0.05))]
    while True:
        step = float(rng.uniform(0.05, 0.10))
        if columns[-1] + step > LATERAL[1]:
            break
        columns.append(columns[-1] + step)
    out = []
    for r, z in enumerate(ROW_HEIGHTS):
        ordered = columns if r % 2 == 0 else columns[::-1]
        out += [(x, y, float(z)) for y in ordered]
    return out


TRUE_ROOM_FACE_X = 6.0
"""Map x of the sim room's east wall face (the outline; the wall box lies behind it)."""


class TrueWorld:
    """The sim's true world for replaying trajectories: a 6 × 5 m room whose east wall face
    is the benchmark's wall (the base parked facing it at the wall's distance)."""

    def __init__(self, seed: int) -> None:
        world = parse_world(
            {
                "name": "arm_bench",
                "room": {
                    "outline": [[0.0, 0.0], [6.0, 0.0], [6.0, 5.0], [0.0, 5.0]],
                    "attenuation_per_m": 15.0,
                },
                "robot": {"start": [3.0, 2.5, 0.0]},
            }
        )
        self.sim = Simulation(world, SimConfig(seed=seed).noiseless())

    def replay(
        self, x_wall: float, start: np.ndarray, trajectory: TimedTrajectory
    ) -> tuple[bool, float]:
        """Execute ``trajectory`` from ``start`` with the wall face ``x_wall`` ahead of
        ``base_link``; returns (any arm contact, smallest arm–world distance, m)."""
        sim = self.sim
        sim.teleport_base(TRUE_ROOM_FACE_X - x_wall, 2.5, 0.0)
        sim.set_arm_configuration(start)
        sim.safety.reset()
        end = sim.execute_trajectory(trajectory_message(trajectory))
        while sim.time < end + 0.1 and not sim.protective_stop:
            sim.advance(0.05)
        state = sim.safety.state
        return state.arm_contacts > 0 or state.protective_stop, state.min_arm_clearance_m


def percentile(values: Sequence[float], q: float) -> float:
    """The ``q``-th percentile (linear), NaN if empty."""
    return float(np.percentile(values, q)) if values else float("nan")


def median(values: Sequence[float]) -> float:
    """Median, NaN if empty."""
    return float(statistics.median(values)) if values else float("nan")


def pyroboplan_rrt(
    planner: ArmPlanner,
    problems: list[tuple[np.ndarray, np.ndarray, float]],
    seed: int,
    time_limit: float,
) -> dict[str, Any]:
    """pyroboplan's RRT-Connect (bidirectional, connect) on the same (start, goal, wall x)
    problems, with the same Pinocchio model and collision GeometryModel (rebuilt per wall).
    Its time covers its own direct-connection check and tree search (it has no shortcutting,
    re-validation or timing inside ``plan``, which ours include)."""
    try:
        from pyroboplan.planning.rrt import RRTPlanner, RRTPlannerOptions
    except ImportError:
        return {"available": False}
    # Its defaults except: RRT-Connect, bidirectional, our time limit and seed, a 0.02 rad
    # collision-check step (ours: 0.02 rad in OMPL, 0.01 rad in the dense re-validation), and
    # one padding for every pair (it has no per-pair margins): our self padding, 5 mm, so it
    # is never stricter than ours (against the wall ours is 10 mm).
    options = RRTPlannerOptions(
        max_step_size=0.02,
        rrt_connect=True,
        bidirectional_rrt=True,
        max_planning_time=time_limit,
        rng_seed=seed,
        fast_return=True,
        collision_distance_padding=planner.config.self_padding,
    )
    times: list[float] = []
    per_problem: list[float | None] = []
    ratios: list[float] = []
    failures = 0
    endpoint_rejections = 0
    current_wall = None
    rrt = None
    for start, goal, x_wall in problems:
        if x_wall != current_wall or rrt is None:
            planner.collision.set_environment(wall_points(x_wall), planner.arm.home)
            rrt = RRTPlanner(planner.arm.model, planner.collision.geometry, options=options)
            current_wall = x_wall
        began = time.perf_counter()
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):  # it prints progress to stdout
            path = rrt.plan(start, goal)
        elapsed = time.perf_counter() - began
        if "in collision" in printed.getvalue():
            endpoint_rejections += 1
        if path is None or len(path) == 0:  # pyroboplan returns [] when it times out
            failures += 1
            per_problem.append(None)
            continue
        times.append(elapsed * 1000.0)
        per_problem.append(elapsed * 1000.0)
        straight = float(np.linalg.norm(goal - start))
        if straight > 1e-6:
            ratios.append(path_length(np.array(path)) / straight)
    return {
        "available": True,
        "problems": len(problems),
        "failures": failures,
        "start_or_goal_rejected": endpoint_rejections,
        "plan_ms_median": median(times),
        "plan_ms_p95": percentile(times, 95),
        "times_ms": per_problem,
        "path_length_ratio_median": median(ratios),
        "time_limit_s": time_limit,
    }


def run(
    goal_count: int, pyroboplan_problems: int, seed: int, true_geometry: bool = True
) -> dict[str, Any]:
    """Run the workload; returns the result dictionary (see module docstring)."""
    rng = np.random.default_rng(seed)
    true_world = TrueWorld(seed) if true_geometry else None
    true_collisions = 0
    true_clearances: list[float] = []
    planner = ArmPlanner(seed=seed)
    checker = CollisionModel(
        planner.arm,
        environment_padding=planner.config.environment_padding,
        self_padding=planner.config.self_padding,
    )
    oracle = LevenbergMarquardtIK(planner.arm, planner.collision, seed_rng=seed + 7)
    if planner.smooth is not None:  # imports outside the timings
        planner.smooth.parameterize(np.array([planner.arm.home, planner.arm.home + 0.1]))

    sampled = unreachable = visited = successes = 0
    neighbour_ms: list[float] = []
    rrt_ms: list[float] = []
    rrt_search_ms: list[float] = []
    rrt_tree_ms: list[float] = []
    rrt_needs_tree: list[bool] = []
    rrt_tree_ratios: list[float] = []
    rrt_ratios: list[float] = []
    all_ratios: list[float] = []
    cartesian_fallbacks = 0
    collisions = 0
    limit_violations = 0
    failures: dict[str, int] = {}
    rrt_problems: list[tuple[np.ndarray, np.ndarray, float]] = []
    unreachable_by_height: dict[str, int] = {}
    walls = 0
    began = time.perf_counter()
    while visited < goal_count:
        d = DISTANCES[walls % len(DISTANCES)]
        walls += 1
        x_wall = MOUNTS.arm_base_xyz[0] + d + STANDOFF
        points = wall_points(x_wall)
        planner.collision.set_environment(points, planner.arm.home)
        checker.set_environment(points, planner.arm.home)
        goals: list[Goal] = []
        previous_row = None
        for x, y, z in raster(d, rng):
            sampled += 1
            pose = goal_pose(x, y, z)
            if not oracle.solve(
                pose, planner.arm.home, mode="5dof", max_solutions=1, max_attempts=64
            ):
                unreachable += 1
                unreachable_by_height[f"{z:.1f}"] = unreachable_by_height.get(f"{z:.1f}", 0) + 1
                continue
            goals.append(Goal(pose, row_start=z != previous_row))
            previous_row = z
        q = planner.arm.home.copy()
        last_position = None
        for goal in goals:
            if visited >= goal_count:
                break
            visited += 1
            neighbour = (
                not goal.row_start
                and last_position is not None
                and float(np.linalg.norm(goal.pose[:3, 3] - last_position)) <= 0.1001
            )
            t0 = time.perf_counter()
            try:
                if neighbour:
                    try:
                        result = planner.plan(
                            goal_pose=goal.pose, start=q, planner="cartesian", mode="5dof"
                        )
                    except ArmPlannerError:
                        cartesian_fallbacks += 1
                        result = planner.plan(
                            goal_pose=goal.pose, start=q, planner="rrt_connect", mode="5dof"
                        )
                else:
                    result = planner.plan(
                        goal_pose=goal.pose, start=q, planner="rrt_connect", mode="5dof"
                    )
            except ArmPlannerError as exc:
                failures[exc.code] = failures.get(exc.code, 0) + 1
                continue
            elapsed_ms = (time.perf_counter() - t0) * 1000.0
            position_error, angle_error = pose_error(planner.arm, result.goal_q, goal.pose, "5dof")
            if position_error > 1e-3 or angle_error > 0.01:
                failures["goal_missed"] = failures.get("goal_missed", 0) + 1
                continue
            waypoints = result.path.waypoints
            if (
                checker.first_invalid(waypoints, 0.005) is not None
                or checker.first_invalid(result.trajectory.positions, 0.005) is not None
            ):
                collisions += 1
            if true_world is not None:
                hit, clearance = true_world.replay(x_wall, q, result.trajectory)
                true_collisions += int(hit)
                true_clearances.append(clearance)
            if (
                limit_ratio(
                    result.trajectory, planner.arm.velocity_limit, planner.arm.acceleration_limit
                )
                > 1.0 + 1e-9
            ):
                limit_violations += 1
            straight = float(np.linalg.norm(waypoints[-1] - waypoints[0]))
            ratio = result.path.length / straight if straight > 1e-6 else 1.0
            all_ratios.append(ratio)
            if neighbour:
                # Includes the neighbour moves that fell back to RRT-Connect (their full time).
                neighbour_ms.append(elapsed_ms)
            else:
                rrt_ms.append(elapsed_ms)
                if not result.path.details.get("direct", 0.0):
                    rrt_tree_ms.append(elapsed_ms)
                    rrt_tree_ratios.append(ratio)
                    rrt_search_ms.append(result.path.details.get("rrt_s", 0.0) * 1000.0)
                rrt_ratios.append(ratio)
                rrt_problems.append((q.copy(), result.goal_q.copy(), x_wall))
                rrt_needs_tree.append(not result.path.details.get("direct", 0.0))
            successes += 1
            q = result.goal_q
            last_position = goal.pose[:3, 3]
    ours_s = time.perf_counter() - began

    # pyroboplan on the same problems (its per-problem time is far larger, so a subset): an
    # evenly spaced sample of all row moves (comparable with rrt_plan_ms_median) plus every
    # row move where our straight joint move was blocked (the ones that need a tree).
    peer: dict[str, Any] = {"available": False}
    ours_same: dict[str, float] = {}
    if pyroboplan_problems > 0 and rrt_problems:
        sample = list(range(len(rrt_problems)))[
            :: max(1, len(rrt_problems) // pyroboplan_problems)
        ][:pyroboplan_problems]
        tree = [i for i, needs in enumerate(rrt_needs_tree) if needs][:pyroboplan_problems]
        chosen = sorted(set(sample) | set(tree))
        peer = pyroboplan_rrt(planner, [rrt_problems[i] for i in chosen], seed, time_limit=5.0)
        if peer.get("available"):
            times = dict(zip(chosen, peer.pop("times_ms")))
            peer["sample_problems"] = len(sample)
            peer["sample_plan_ms_median"] = median(
                [times[i] for i in sample if times[i] is not None]
            )
            peer["sample_failures"] = sum(times[i] is None for i in sample)
            peer["tree_problems"] = len(tree)
            peer["tree_plan_ms_median"] = median([times[i] for i in tree if times[i] is not None])
            peer["tree_failures"] = sum(times[i] is None for i in tree)
            ours_same = {
                "sample_plan_ms_median": median([rrt_ms[i] for i in sample]),
                "tree_plan_ms_median": median([rrt_ms[i] for i in tree]),
            }
    return {
        "benchmark": "arm_planner",
        "goals": visited,
        "success_rate": successes / visited if visited else float("nan"),
        "sampled_goals": sampled,
        "unreachable_goals": unreachable,
        "unreachable_by_height_m": unreachable_by_height,
        "walls": walls,
        "neighbour_moves": len(neighbour_ms),
        "neighbour_plan_ms_median": median(neighbour_ms),
        "neighbour_plan_ms_p95": percentile(neighbour_ms, 95),
        "cartesian_fallbacks_to_rrt": cartesian_fallbacks,
        "rrt_moves": len(rrt_ms),
        "rrt_plan_ms_median": median(rrt_ms),
        "rrt_plan_ms_p95": percentile(rrt_ms, 95),
        "rrt_tree_moves": len(rrt_tree_ms),
        "rrt_tree_plan_ms_median": median(rrt_tree_ms),
        "rrt_search_ms_median": median(rrt_search_ms),
        "path_length_ratio_median": median(rrt_ratios),
        "path_length_ratio_p95": percentile(rrt_ratios, 95),
        "path_length_ratio_median_tree_moves": median(rrt_tree_ratios),
        "path_length_ratio_max_tree_moves": max(rrt_tree_ratios, default=float("nan")),
        "path_length_ratio_median_all_moves": median(all_ratios),
        "collisions": collisions,
        "true_collisions": true_collisions if true_world is not None else None,
        "true_replays": len(true_clearances),
        "min_true_clearance_m": min(true_clearances, default=float("nan")),
        "true_clearance_m_p5": percentile(true_clearances, 5),
        "limit_violations": limit_violations,
        "failures": failures,
        "pyroboplan_rrt_plan_ms_median": peer.get("sample_plan_ms_median", float("nan")),
        "ours_rrt_plan_ms_median_same_problems": ours_same.get(
            "sample_plan_ms_median", float("nan")
        ),
        "pyroboplan_rrt_tree_plan_ms_median": peer.get("tree_plan_ms_median", float("nan")),
        "ours_rrt_tree_plan_ms_median_same_problems": ours_same.get(
            "tree_plan_ms_median", float("nan")
        ),
        "pyroboplan": peer,
        "ours_total_s": ours_s,
        "seed": seed,
        "machine": f"{platform.machine()} {platform.python_implementation()} {platform.python_version()}",
    }


def _strict(value: Any) -> Any:
    """``value`` with NaN/inf floats replaced by None (strict JSON)."""
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_strict(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``amber bench arm_planner``."""
    parser = argparse.ArgumentParser(prog="amber bench arm_planner", description=__doc__)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--goals", type=int, default=1000)
    parser.add_argument("--pyroboplan-problems", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--no-true-geometry",
        action="store_true",
        help="skip replaying each trajectory in the sim against the true world",
    )
    args = parser.parse_args(argv)
    result = run(args.goals, args.pyroboplan_problems, args.seed, not args.no_true_geometry)
    if args.json:
        print(json.dumps(_strict(result), allow_nan=False))
    else:
        for key, value in result.items():
            print(f"{key:40s} {value}")
    return 0 if result["collisions"] == 0 and not result["true_collisions"] else 1


if __name__ == "__main__":
    sys.exit(main())
