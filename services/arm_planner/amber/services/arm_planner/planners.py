"""Joint-space path planners for the mounted UR5, chosen by name.

* ``cartesian``: straight tool line (position linear, orientation slerped; in ``5dof`` mode
  only the detector axis is interpolated), solved by IK from waypoint to waypoint with a
  joint-jump check; returns the fraction of the line achieved. Used between neighbouring
  scan points.
* ``rrt_connect``: a straight joint move if it is free, else OMPL's RRT-Connect (Kuffner &
  LaValle 2000) in joint space, then greedy vertex reduction and random partial shortcuts.
  Used for larger moves and as the fallback.
* ``auto``: ``cartesian`` for tool-pose goals closer than ``cartesian_max_distance``, then a
  direct joint-space move if it is collision-free, then ``rrt_connect``.

Every planner returns a piecewise-linear joint path (waypoints, rad). Paths are re-validated
densely by the caller (:mod:`amber.services.arm_planner.core`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import pinocchio as pin

from amber.services.arm_planner.collision import CollisionModel
from amber.services.arm_planner.errors import (  # noqa: F401  (re-exported)
    ArmPlannerError,
    CollisionError,
    IkFailed,
    InvalidRequest,
    PlanFailed,
)
from amber.services.arm_planner.ik import IkMode, LevenbergMarquardtIK, _align_axis
from amber.services.arm_planner.model import ArmModel, FloatArray


@dataclass
class PlanningProblem:
    """Start configuration (rad) and a goal: joint positions or a detector pose (4×4 in
    ``base_link``). With a pose goal, ``goal_q`` may carry the IK solution chosen for it."""

    start: FloatArray
    goal_q: FloatArray | None = None
    goal_pose: FloatArray | None = None
    mode: IkMode = "5dof"
    via_poses: list[FloatArray] = field(default_factory=list)
    """Detector poses (4×4) a Cartesian path passes through, in order, before ``goal_pose``."""


@dataclass
class PlannedPath:
    """A joint path: waypoints (N, 6) rad, the planner that made it, the fraction of the
    requested motion achieved (1.0 unless a Cartesian plan stopped early) and timings."""

    waypoints: FloatArray
    planner: str
    fraction: float = 1.0
    planning_time_s: float = 0.0
    details: dict[str, float] = field(default_factory=dict)
    stop_reason: str = ""
    """Why a Cartesian plan stopped early (empty when it did not)."""
    path_param: FloatArray | None = None
    """Tool path length at each waypoint, m (Cartesian plans; ``None`` otherwise)."""
    segment_ends: list[int] = field(default_factory=list)
    """Cartesian plans: index of the waypoint ending each completed segment (one per via
    pose or goal reached, in order)."""

    @property
    def length(self) -> float:
        """Joint-space length (sum of Euclidean segment lengths), rad."""
        return path_length(self.waypoints)


def path_length(waypoints: FloatArray) -> float:
    """Sum of Euclidean joint-space segment lengths, rad."""
    w = np.asarray(waypoints)
    return float(np.sum(np.linalg.norm(np.diff(w, axis=0), axis=1))) if len(w) > 1 else 0.0


class PathPlanner(Protocol):
    """A path planner slot: one work method."""

    def plan(self, problem: PlanningProblem) -> PlannedPath:
        """A valid joint path for ``problem`` or an :class:`ArmPlannerError`."""
        ...


def resolve_goal(
    problem: PlanningProblem,
    ik: LevenbergMarquardtIK,
    collision: CollisionModel,
    *,
    max_attempts: int = 48,
) -> FloatArray:
    """Goal joints of ``problem``: given, or the IK solution nearest the start."""
    if problem.goal_q is not None:
        goal = np.asarray(problem.goal_q, dtype=np.float64)
        if not collision.is_valid(goal):
            raise CollisionError(f"goal configuration is in collision: {collision.contacts(goal)}")
        return goal
    if problem.goal_pose is None:
        raise InvalidRequest("problem has neither goal joints nor a goal pose")
    # The seed attempt nearly always yields the nearest branch; a second solution is only
    # searched for when the first needs a large joint motion.
    solutions = ik.solve(
        problem.goal_pose,
        problem.start,
        mode=problem.mode,
        max_solutions=1,
        max_attempts=max_attempts,
    )
    if not solutions:
        raise IkFailed(
            f"no collision-free IK solution for the goal ({problem.mode}): {ik.failure_summary()}"
        )
    return solutions[0].q


class CartesianPlanner:
    """Straight-line tool motion by interpolated IK.

    Args:
        arm, collision, ik: Model, collision model, IK solver.
        position_step: Largest tool translation between waypoints, m.
        angle_step: Largest tool rotation between waypoints, rad.
        max_joint_jump: Largest joint change allowed between consecutive waypoints, rad;
            a larger change means a branch switch or a singularity, and the plan stops.
        check_resolution: Joint resolution of the collision check between waypoints, rad.
    """

    name = "cartesian"

    def __init__(
        self,
        arm: ArmModel,
        collision: CollisionModel,
        ik: LevenbergMarquardtIK,
        *,
        position_step: float = 0.02,
        angle_step: float = 0.1,
        max_joint_jump: float = 0.3,
        check_resolution: float = 0.02,
    ) -> None:
        self.arm = arm
        self.collision = collision
        self.ik = ik
        self.position_step = position_step
        self.angle_step = angle_step
        self.max_joint_jump = max_joint_jump
        self.check_resolution = check_resolution
        self.data = arm.create_data()

    def plan(self, problem: PlanningProblem) -> PlannedPath:
        """Waypoints along the tool line (through ``problem.via_poses`` first, if any);
        ``fraction`` < 1 if it stopped early. ``path_param`` of the result is the tool's
        path length at each waypoint (see :func:`tool_path_length`).

        Raises:
            InvalidRequest: without a goal pose.
            CollisionError: if the start is in collision.
        """
        began = time.perf_counter()
        if problem.goal_pose is None:
            raise InvalidRequest("the cartesian planner needs a goal pose")
        start = np.asarray(problem.start, dtype=np.float64)
        if not self.collision.is_valid(start):
            raise CollisionError(
                f"start configuration is in collision: {self.collision.contacts(start)}"
            )
        targets = [np.asarray(v, dtype=np.float64) for v in problem.via_poses]
        targets.append(np.asarray(problem.goal_pose, dtype=np.float64))
        segment_start = self.arm.frame_pose(start, data=self.data)
        waypoints = [start]
        params = [0.0]
        segment_ends: list[int] = []
        q = start
        total_steps = 0
        achieved = 0
        stop_reason = ""
        for index, goal in enumerate(targets):
            steps, line = self._line(segment_start, goal, problem.mode)
            total_steps += steps
            if stop_reason:
                continue
            previous = segment_start
            for k in range(1, steps + 1):
                target = line(k / steps, q)
                if k == steps and problem.mode == "6dof":
                    target = goal
                q_next = self.ik.converge(target, q, problem.mode)
                where = f"step {k}/{steps}" + (
                    f" of segment {index + 1}" if len(targets) > 1 else ""
                )
                if q_next is None:
                    stop_reason = f"IK did not converge at {where}"
                    break
                if float(np.max(np.abs(q_next - q))) > self.max_joint_jump:
                    stop_reason = f"joint jump at {where}"
                    break
                # Only the waypoint (≤ 2 cm / 6° of tool motion from the last) is checked here;
                # the segments are covered by the dense re-validation of the timed result.
                if not self.collision.is_valid(q_next):
                    if not self.arm.within_limits(q_next):
                        stop_reason = f"joint limit at {where}"
                    else:
                        pairs = ", ".join(f"{a}–{b}" for a, b in self.collision.contacts(q_next))
                        stop_reason = f"collision {pairs} at {where}"
                    break
                waypoints.append(q_next)
                params.append(params[-1] + tool_path_length(previous, target))
                previous = target
                q = q_next
                achieved += 1
            if not stop_reason:
                segment_ends.append(len(waypoints) - 1)
            # The next segment starts from this segment's goal as asked (the IK residual is
            # sub-millimetre), so the tool line does not drift segment after segment.
            segment_start = goal
        return PlannedPath(
            waypoints=np.array(waypoints),
            planner=self.name,
            fraction=achieved / total_steps if total_steps else 1.0,
            planning_time_s=time.perf_counter() - began,
            details={"steps": float(total_steps)},
            stop_reason=stop_reason,
            path_param=np.array(params),
            segment_ends=segment_ends,
        )

    def _line(
        self, start_pose: FloatArray, goal: FloatArray, mode: IkMode
    ) -> tuple[int, Callable[[float, FloatArray], FloatArray]]:
        """Step count and the interpolated target at fraction ``t`` of one straight segment
        (position linear; orientation slerped, or in ``5dof`` only the axis turned)."""
        translation = goal[:3, 3] - start_pose[:3, 3]
        if mode == "5dof":
            a, b = start_pose[:3, 2], goal[:3, 2]
            turn_axis = np.cross(a, b)
            turn = math.atan2(float(np.linalg.norm(turn_axis)), float(np.clip(a @ b, -1.0, 1.0)))
            rotation_log = (
                turn_axis / np.linalg.norm(turn_axis) * turn if turn > 1e-9 else np.zeros(3)
            )
        else:
            rotation_log = np.asarray(pin.log3(start_pose[:3, :3].T @ goal[:3, :3]))
            turn = float(np.linalg.norm(rotation_log))
        steps = max(
            1,
            math.ceil(
                max(float(np.linalg.norm(translation)) / self.position_step, turn / self.angle_step)
            ),
        )

        def line(t: float, q: FloatArray) -> FloatArray:
            target = np.eye(4)
            target[:3, 3] = start_pose[:3, 3] + t * translation
            if mode == "5dof":
                # Axis turned in the world frame; the roll is whatever IK keeps.
                axis = pin.exp3(t * rotation_log) @ start_pose[:3, 2]
                target[:3, :3] = _align_axis(self.arm.frame_pose(q, data=self.data)[:3, :3], axis)
            else:
                target[:3, :3] = start_pose[:3, :3] @ pin.exp3(t * rotation_log)
            return target

        return steps, line


#: Lever arm that converts a tool rotation into a path length, m: a turn of θ about the
#: detector counts as ``TOOL_TURN_RADIUS · θ`` of path (the detector offset from the
#: flange), so a turn in place at a corner still has a length and a speed.
TOOL_TURN_RADIUS = 0.10


def tool_path_length(a: FloatArray, b: FloatArray) -> float:
    """Length of the tool motion between poses ``a`` and ``b`` (4×4), m:
    ``sqrt(|Δp|² + (TOOL_TURN_RADIUS · Δθ)²)`` with Δθ the angle between the tool axes."""
    dp = float(np.linalg.norm(b[:3, 3] - a[:3, 3]))
    cos = float(np.clip(a[:3, 2] @ b[:3, 2], -1.0, 1.0))
    return math.hypot(dp, TOOL_TURN_RADIUS * math.acos(cos))


JOINT_LIMIT_TOLERANCE = 1e-6
"""A goal configuration this far beyond a joint limit (rad) is rounding, and is clamped
onto the limit; farther, it is outside the limits and refused."""


class RrtConnectPlanner:
    """OMPL RRT-Connect in joint space with shortcutting.

    Args:
        arm, collision, ik: Model, collision model, IK solver (for pose goals).
        check_budget: State validity checks one RRT-Connect attempt may spend (its first
            tries get half each). A budget in checks, not wall seconds, keeps the answer
            independent of machine load and of the sim's real-time factor: the same
            request with the same seed explores the same tree.
        extension_range: RRT-Connect step (``setRange``), rad.
        check_resolution: Joint-space resolution of OMPL's motion checks, rad (Euclidean).
        shortcut_iterations: Random partial-shortcut attempts after vertex reduction.
        sampling_margin: The joint sampling box is start/goal ± this, within the limits, rad.
            UR5 joints turn ±2π; a useful path never winds more than half a turn beyond its
            endpoints, and a smaller box makes RRT-Connect's samples far more relevant.
        seed: OMPL and shortcut random seed.
        wall_limit_s: Wall seconds one solve may take whatever the checks say. Only a
            backstop: with no valid goal state OMPL waits for one without checking
            anything, so a budget in checks never ran out (a whole-room mission's move
            hung for 900 s on a goal "outside the bounds"; such goals are now refused
            before the solve, and this bound keeps any other such wait finite).
    """

    name = "rrt_connect"

    def __init__(
        self,
        arm: ArmModel,
        collision: CollisionModel,
        ik: LevenbergMarquardtIK,
        *,
        check_budget: int = 20000,
        extension_range: float = 0.8,
        check_resolution: float = 0.02,
        shortcut_iterations: int = 30,
        sampling_margin: float = math.pi,
        seed: int = 1,
        wall_limit_s: float = 30.0,
    ) -> None:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou

        ou.setLogLevel(ou.LogLevel.LOG_WARN)
        ou.RNG.setSeed(seed)
        self._ob, self._og = ob, og
        self.arm = arm
        self.collision = collision
        self.ik = ik
        self.check_budget = check_budget
        self.extension_range = extension_range
        self.check_resolution = check_resolution
        self.shortcut_iterations = shortcut_iterations
        self.sampling_margin = sampling_margin
        self.wall_limit_s = wall_limit_s
        self.rng = np.random.default_rng(seed)
        self.checks = 0

    def _valid(self, state: object) -> bool:
        self.checks += 1
        q = np.fromiter((state[i] for i in range(6)), dtype=np.float64, count=6)  # type: ignore[index]
        return self.collision.is_valid(q)

    def plan(self, problem: PlanningProblem) -> PlannedPath:
        """A shortcut RRT-Connect path.

        For a pose goal, the first solve targets the IK solution nearest the start; if that
        fails (the nearest branch can be boxed in by the wall or the chassis), a second solve
        grows the goal tree from every distinct IK solution found (OMPL ``GoalStates``).

        Raises:
            CollisionError: start or goal invalid. IkFailed: pose goal without IK solution.
            PlanFailed: no path within the budget.
        """
        began = time.perf_counter()
        start = np.asarray(problem.start, dtype=np.float64)
        if not self.collision.is_valid(start):
            raise CollisionError(
                f"start configuration is in collision: {self.collision.contacts(start)}"
            )
        goal = resolve_goal(problem, self.ik, self.collision)
        ik_done = time.perf_counter()
        goals = [goal]
        direct = self.collision.motion_valid(start, goal, self.check_resolution)
        try:
            # A free straight joint move needs no tree (pyroboplan and MoveIt's planners also
            # try it first); otherwise RRT-Connect to the nearest IK solution.
            raw = (
                np.array([start, goal])
                if direct
                else self._solve(start, goals, self.check_budget // 2)
            )
        except PlanFailed:
            if problem.goal_pose is not None:
                goals += [
                    s.q
                    for s in self.ik.solve(
                        problem.goal_pose,
                        start,
                        mode=problem.mode,
                        max_solutions=6,
                        max_attempts=32,
                    )
                    if float(np.max(np.abs(s.q - goal))) > 1e-3
                ]
            # The same configurations wound the other way round (q ± 2π on the shoulder and
            # wrist-1 joints): the shorter winding can sweep the arm through the chassis
            # while the longer one passes behind it.
            goals = self._windings(goals)
            try:
                raw = self._solve(start, goals, self.check_budget // 2)
            except PlanFailed:
                # Last resort: retreat to home and go from there. A start wedged between the
                # wall and the chassis can need a reconfiguration that a single tree rarely
                # finds, while home is open and connects to most of the workspace.
                home = self.arm.home
                if not self.collision.is_valid(home) or float(np.max(np.abs(start - home))) < 1e-6:
                    raise
                to_home = self._solve(start, [home], self.check_budget)
                from_home = self._solve(home, goals, self.check_budget)
                raw = np.vstack([to_home, from_home[1:]])
        solved = time.perf_counter()
        path = self.shortcut(raw)
        done = time.perf_counter()
        return PlannedPath(
            waypoints=path,
            planner=self.name,
            planning_time_s=done - began,
            details={
                "ik_s": ik_done - began,
                "rrt_s": solved - ik_done,
                "shortcut_s": done - solved,
                "raw_length": path_length(raw),
                "raw_waypoints": float(len(raw)),
                "direct": float(direct),
            },
        )

    def _windings(
        self, goals: list[FloatArray], joints: tuple[int, ...] = (0, 1, 3)
    ) -> list[FloatArray]:
        """``goals`` plus their valid 2π-equivalents on ``joints`` (duplicates removed)."""
        out: list[FloatArray] = []
        for goal in goals:
            variants = [np.array(goal)]
            for j in joints:
                extra = []
                for v in variants:
                    for shift in (-2.0 * math.pi, 2.0 * math.pi):
                        w = v.copy()
                        w[j] += shift
                        if self.arm.lower[j] - 1e-9 <= w[j] <= self.arm.upper[j] + 1e-9:
                            extra.append(w)
                variants += extra
            for v in variants:
                if all(float(np.max(np.abs(v - o))) > 1e-6 for o in out):
                    out.append(v)
        return out

    def _solve(self, start: FloatArray, goals: list[FloatArray], max_checks: int) -> FloatArray:
        ob, og = self._ob, self._og
        # OMPL skips a goal outside its bounds and then waits for a valid one (see
        # ``wall_limit_s``): goals within rounding of the limits are clamped onto them,
        # goals beyond are refused here.
        lower, upper = self.arm.lower, self.arm.upper
        goals = [
            np.clip(g, lower, upper)
            for g in goals
            if bool(
                np.all((g >= lower - JOINT_LIMIT_TOLERANCE) & (g <= upper + JOINT_LIMIT_TOLERANCE))
            )
        ]
        if not goals:
            raise PlanFailed("every goal configuration lies outside the joint limits")
        space = ob.RealVectorStateSpace(6)
        bounds = ob.RealVectorBounds(6)
        stacked = np.vstack([start, *goals])
        low = np.maximum(self.arm.lower, stacked.min(axis=0) - self.sampling_margin)
        high = np.minimum(self.arm.upper, stacked.max(axis=0) + self.sampling_margin)
        for j in range(6):
            bounds.setLow(j, float(low[j]))
            bounds.setHigh(j, float(high[j]))
        space.setBounds(bounds)
        setup = og.SimpleSetup(space)
        setup.setStateValidityChecker(self._valid)
        info = setup.getSpaceInformation()
        info.setStateValidityCheckingResolution(self.check_resolution / space.getMaximumExtent())
        start_state = space.allocState()
        for j in range(6):
            start_state[j] = float(start[j])
        setup.setStartState(start_state)
        goal_states = ob.GoalStates(info)
        for goal in goals:
            state = space.allocState()
            for j in range(6):
                state[j] = float(goal[j])
            goal_states.addState(state)
        setup.setGoal(goal_states)
        planner = og.RRTConnect(info)
        planner.setRange(self.extension_range)
        setup.setPlanner(planner)
        # Stop on the first exact solution or when the check budget is spent (RRT-Connect
        # polls the condition every iteration); solve(seconds) would wait in its timer
        # thread (docs/ARCHITECTURE.md, Library facts).
        limit = self.checks + max_checks
        deadline = time.monotonic() + self.wall_limit_s
        condition = ob.plannerOrTerminationCondition(
            ob.exactSolnPlannerTerminationCondition(setup.getProblemDefinition()),
            ob.PlannerTerminationCondition(
                lambda: self.checks >= limit or time.monotonic() > deadline
            ),
        )
        status = setup.solve(condition)
        if status.getStatus() != ob.PlannerStatus.EXACT_SOLUTION:
            raise PlanFailed(
                f"RRT-Connect found no path within {max_checks} validity checks "
                f"({status.asString()})"
            )
        solution = setup.getSolutionPath()
        out = np.array(
            [[solution.getState(i)[j] for j in range(6)] for i in range(solution.getStateCount())]
        )
        out[0] = start
        # Snap the end onto the goal state it reached (exactly, not a float copy of it).
        out[-1] = min(goals, key=lambda g: float(np.linalg.norm(g - out[-1])))
        return out

    def shortcut(self, path: FloatArray) -> FloatArray:
        """Greedy vertex reduction (connect each vertex to the furthest one it sees), then random
        partial shortcuts between points on the path; every new segment is collision-checked."""
        points = [np.asarray(p) for p in path]
        reduced = [points[0]]
        i = 0
        while i < len(points) - 1:
            j = len(points) - 1
            while j > i + 1 and not self.collision.motion_valid(
                points[i], points[j], self.check_resolution
            ):
                j -= 1
            reduced.append(points[j])
            i = j
        result = np.array(reduced)
        for _ in range(self.shortcut_iterations):
            if len(result) < 3:
                break
            lengths = np.linalg.norm(np.diff(result, axis=0), axis=1)
            cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
            total = cumulative[-1]
            s1, s2 = np.sort(self.rng.uniform(0.0, total, 2))
            i1 = int(np.searchsorted(cumulative, s1, side="right") - 1)
            i2 = int(np.searchsorted(cumulative, s2, side="right") - 1)
            if i1 == i2:
                continue
            i2 = min(i2, len(result) - 2)
            p1 = result[i1] + (result[i1 + 1] - result[i1]) * (
                (s1 - cumulative[i1]) / max(lengths[i1], 1e-12)
            )
            p2 = result[i2] + (result[i2 + 1] - result[i2]) * (
                (s2 - cumulative[i2]) / max(lengths[i2], 1e-12)
            )
            old = (
                np.linalg.norm(p1 - result[i1 + 1])
                + np.sum(lengths[i1 + 1 : i2])
                + np.linalg.norm(result[i2] - p2)
            )
            if np.linalg.norm(p2 - p1) >= old - 1e-9:
                continue
            if self.collision.motion_valid(p1, p2, self.check_resolution):
                result = np.vstack([result[: i1 + 1], p1, p2, result[i2 + 1 :]])
        return result


class AutoPlanner:
    """Cartesian for nearby tool goals, else a direct joint move, else RRT-Connect."""

    name = "auto"

    def __init__(
        self,
        cartesian: CartesianPlanner,
        rrt: RrtConnectPlanner,
        *,
        cartesian_max_distance: float = 0.25,
    ) -> None:
        self.cartesian = cartesian
        self.rrt = rrt
        self.cartesian_max_distance = cartesian_max_distance

    def plan(self, problem: PlanningProblem) -> PlannedPath:
        """See the class docstring; the returned ``planner`` names what produced the path."""
        began = time.perf_counter()
        collision = self.rrt.collision
        if problem.goal_pose is not None:
            start_pose = self.rrt.arm.frame_pose(problem.start)
            distance = float(np.linalg.norm(start_pose[:3, 3] - problem.goal_pose[:3, 3]))
            if distance <= self.cartesian_max_distance:
                path = self.cartesian.plan(problem)
                if path.fraction >= 1.0:
                    path.planning_time_s = time.perf_counter() - began
                    return path
        if not collision.is_valid(problem.start):
            raise CollisionError(
                f"start configuration is in collision: {collision.contacts(problem.start)}"
            )
        goal = resolve_goal(problem, self.rrt.ik, collision)
        if collision.motion_valid(problem.start, goal, self.rrt.check_resolution):
            return PlannedPath(
                np.array([problem.start, goal]),
                "direct",
                planning_time_s=time.perf_counter() - began,
            )
        path = self.rrt.plan(PlanningProblem(problem.start, goal_q=goal, mode=problem.mode))
        path.planning_time_s = time.perf_counter() - began
        return path
