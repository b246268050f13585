"""The navigate-to-pose core: global plan, DWA following, final approach, progress and
stuck detection with recoveries. No bus: the node (or a benchmark) feeds it poses and
scans with their sim stamps and applies the commands it returns.

State machine (one :meth:`Navigator.step` per control period, in sim time):

``follow`` (DWA on the local costmap along the global path) → ``approach`` (the
latched :class:`FinalApproach`) → ``succeeded``. While following, a progress checker
requires the remaining path length to shrink by ``progress_distance`` every
``progress_window`` sim s and DWA to find an admissible command; otherwise recoveries run
in turn — clear the local costmap and replan, rotate in place, escape (a short
sequence of arcs to a pose where the footprint can turn in place, see
:mod:`~amber.services.base_planner.escape`: in a corner a diff-drive base with a
rectangular footprint can neither turn nor back out straight) — and after
``max_recoveries`` without progress the goal aborts with ``stuck``. A pose older than
``pose_timeout`` sim s stops the base at once; after ``pose_abort`` s the goal aborts.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Literal

import msgspec
import numpy as np
from numpy.typing import NDArray

from amber.common.geometry import SE2, wrap_angle
from amber.common.messages.core import LaserScan
from amber.common.params import require
from amber.common.registry import Registry
from amber.common.robot import BASE, MOUNTS
from amber.services.base_planner.approach import ApproachConfig, FinalApproach
from amber.services.base_planner.astar import AStarPlanner, GridPlanner, smooth_path
from amber.services.base_planner.costmap import (
    Costmap,
    InflationConfig,
    LocalCostmap,
    LocalCostmapConfig,
    build_global_costmap,
)
from amber.services.base_planner.dwa import DwaConfig, DwaController, LocalController
from amber.services.base_planner.errors import (
    BasePlannerError,
    InObstacle,
    NavigationTimeout,
    NoPose,
    OffMap,
    Stuck,
)
from amber.services.base_planner.escape import (
    ArcTracker,
    EscapeConfig,
    Primitive,
    TrackingConfig,
    plan_escape,
    reversed_sequence,
    sequence_end,
)
from amber.services.base_planner.footprint import Footprint
from amber.services.base_planner.grid import GridMap

State = Literal[
    "idle", "follow", "approach", "dock", "recovery", "waiting_for_pose", "succeeded", "aborted"
]
Pose2 = tuple[float, float, float]


def _base_dwa() -> DwaConfig:
    return DwaConfig(
        max_speed=BASE.max_linear_speed,
        max_yaw_rate=BASE.max_angular_speed,
        max_accel=BASE.max_linear_accel,
        max_yaw_accel=BASE.max_angular_accel,
    )


class NavigatorConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Navigation: plugins, global plan, following, progress checking and recoveries
    (module docstring); the DWA limits default to ``amber.common.robot.BASE``."""

    global_planner: str = "astar"
    """Global planner plugin (``GLOBAL_PLANNERS``)."""
    controller: str = "dwa"
    """Local controller plugin (``LOCAL_CONTROLLERS``)."""
    cost_weight: float = 3.0
    """Weight of the inflation cost against distance in the global plan: an edge costs
    ``length · (1 + cost_weight · cost / 252)``."""
    footprint_margin: float = 0.02
    """Clearance the controller keeps between the footprint and obstacles, m."""
    path_spacing: float = 0.05
    """Spacing of the resampled global path, m."""
    pregoal_distance: float = 1.0
    """Longest straight lead-in behind the goal along its yaw the plan goes through, m
    (0: none)."""
    approach_radius: float = 0.60
    """The final approach starts with this much path left, m."""
    approach_close: float = 0.30
    """... or this close to the goal in a straight line, m."""
    max_approach_attempts: int = 3
    """Final approaches re-run when the latch closes outside the goal tolerance."""
    direct_approach_time: float = 40.0
    """A goal within ``approach_radius`` is driven by the final approach alone when,
    simulated on a kinematic unicycle, it ends there within this long with the footprint
    clear (no staging or undocking arcs), sim s (0: never)."""
    slowdown_decel: float = 0.3
    """Deceleration of the speed limit before the approach radius, m/s²."""
    approach_entry_speed: float = 0.18
    """Speed limit at the approach radius, m/s."""
    local_path_length: float = 2.5
    """Length of the global path handed to the local controller, m."""
    replan_deviation: float = 0.5
    """Replan when the base is farther than this from the path, m."""
    pose_timeout: float = 1.0
    """A localised pose older than this stops the base, sim s."""
    pose_abort: float = 5.0
    """... and after this long without a fresh pose the goal aborts, sim s."""
    progress_window: float = 8.0
    """The remaining path must shrink by ``progress_distance`` within this, sim s."""
    progress_distance: float = 0.10
    """Progress that counts, m."""
    blocked_time: float = 1.5
    """The controller finding no admissible command this long starts a recovery, sim s."""
    max_recoveries: int = 5
    """Recoveries without progress before the goal aborts with ``stuck``."""
    recovery_rotate: float = math.pi / 2
    """Turn of the rotate recovery, rad."""
    shim_angle: float = 1.0
    """Rotation shim: turn in place first when the path leaves at more than this from the
    heading, rad."""
    shim_release: float = 0.35
    """... until the heading is within this of it (hysteresis), rad."""
    shim_lookahead: float = 0.4
    """Straight-line distance to the path point the shim aims at, m."""
    inflation: InflationConfig = msgspec.field(default_factory=InflationConfig)
    """Global costmap inflation."""
    local: LocalCostmapConfig = msgspec.field(default_factory=LocalCostmapConfig)
    """Local costmap."""
    dwa: DwaConfig = msgspec.field(default_factory=_base_dwa)
    """DWA local controller."""
    approach: ApproachConfig = msgspec.field(default_factory=ApproachConfig)
    """Final approach."""
    escape: EscapeConfig = msgspec.field(default_factory=EscapeConfig)
    """Escape arcs (recovery, undocking, staging)."""
    tracking: TrackingConfig = msgspec.field(default_factory=TrackingConfig)
    """Closed-loop tracking of escape and docking arcs."""

    def __post_init__(self) -> None:
        require(self.cost_weight >= 0, "cost_weight", "must be >= 0")
        require(self.footprint_margin >= 0, "footprint_margin", "must be >= 0")
        require(self.path_spacing > 0, "path_spacing", "must be > 0")
        require(self.pregoal_distance >= 0, "pregoal_distance", "must be >= 0")
        require(self.pose_timeout > 0, "pose_timeout", "must be > 0")
        require(self.pose_abort >= self.pose_timeout, "pose_abort", "must be >= pose_timeout")
        require(self.progress_window > 0, "progress_window", "must be > 0")
        require(self.max_recoveries >= 0, "max_recoveries", "must be >= 0")
        require(self.direct_approach_time >= 0, "direct_approach_time", "must be >= 0")
        require(self.shim_release <= self.shim_angle, "shim_release", "must be <= shim_angle")
        require(self.local_path_length > 0, "local_path_length", "must be > 0")


GLOBAL_PLANNERS: Registry[GridPlanner] = Registry("global planner")
"""Global planner slot: factories ``(NavigatorConfig) -> GridPlanner``."""
GLOBAL_PLANNERS.register("astar", lambda c: AStarPlanner(cost_weight=c.cost_weight))

LOCAL_CONTROLLERS: Registry[LocalController] = Registry("local controller")
"""Local controller slot: factories ``(NavigatorConfig, Footprint) -> LocalController``."""
LOCAL_CONTROLLERS.register("dwa", lambda c, footprint: DwaController(c.dwa, footprint))


@dataclass
class PlannedPath:
    """A global plan: resampled poses (N, 3) in ``map`` and its grid cost (m)."""

    poses: NDArray[np.float64]
    cost: float
    length: float
    leadin: float = 0.0


@dataclass
class StepOutput:
    """What one control step decided.

    Attributes:
        linear, angular: Command, m/s and rad/s.
        state: Navigator state after the step.
        error: Set when the goal aborted.
        distance_remaining: Remaining path length, m.
    """

    linear: float
    angular: float
    state: State
    error: BasePlannerError | None = None
    distance_remaining: float = 0.0


@dataclass
class _Recovery:
    kind: RecoveryKind
    start_pose: Pose2
    start_time: float
    target_yaw: float = 0.0
    sequence: list[Primitive] | None = None
    segment_start: float = 0.0


RecoveryKind = Literal["clear_replan", "rotate", "escape"]
RECOVERY_ORDER: tuple[RecoveryKind, ...] = ("clear_replan", "rotate", "escape")


class Navigator:
    """Plans and drives to one goal at a time (see module docstring)."""

    def __init__(
        self,
        grid: GridMap,
        config: NavigatorConfig | None = None,
        planner: GridPlanner | None = None,
    ) -> None:
        self.config = config or NavigatorConfig()
        c = self.config
        self.grid = grid
        self.costmap: Costmap = build_global_costmap(grid, c.inflation)
        self.planner: GridPlanner = planner or GLOBAL_PLANNERS.create(c.global_planner, c)
        self.planner.prepare(self.costmap)
        self.footprint = Footprint(
            BASE.footprint(),
            BASE.inscribed_radius,
            BASE.circumscribed_radius,
            margin=c.footprint_margin,
        )
        self.local = LocalCostmap(c.local, self.costmap)
        self.controller: LocalController = LOCAL_CONTROLLERS.create(c.controller, c, self.footprint)
        self.state: State = "idle"
        self.path: PlannedPath | None = None
        self.goal: Pose2 = (0.0, 0.0, 0.0)
        self.target: Pose2 = self.goal
        self._dock: list[Primitive] = []
        self._dock_start = 0.0
        self._dock_tracker: ArcTracker | None = None
        self._undock: list[Primitive] = []
        self.approach: FinalApproach | None = None
        self.recoveries = 0
        self._local_costmap: Costmap | None = None
        self._reset_goal_state(0.0)

    def set_map(self, grid: GridMap) -> None:
        """Replace the static map (a SLAM map that grows while exploring): the global
        costmap follows; the local costmap keeps its lidar obstacles. The planner's
        per-map tables are rebuilt on the next plan."""
        self.grid = grid
        self.costmap = build_global_costmap(grid, self.config.inflation)
        self.local.set_static(self.costmap)
        self._local_costmap = None

    # ------------------------------------------------------------------ planning
    def plan(self, start: Pose2, goal: Pose2) -> PlannedPath:
        """Global plan from ``start`` to ``goal`` (map, m/rad), smoothed and resampled.

        When the footprint fits there, the plan goes through a pre-goal pose
        ``pregoal_distance`` behind the goal along its yaw, so the base arrives already
        facing the goal yaw and the final in-place rotation is small.

        Raises:
            StartOffMap, OffMap, StartInObstacle, InObstacle, Unreachable.
        """
        cm = self.costmap
        self.check_goal(goal)
        start_cell = cm.world_to_cell(start[0], start[1])
        goal_cell = cm.world_to_cell(goal[0], goal[1])
        planner = self.planner
        planner.check_endpoints(cm, start_cell, goal_cell)
        target_cell, tail = goal_cell, None
        pre = self._pregoal(goal)
        if (
            pre is not None
            and self._can_turn_at(goal)
            and math.hypot(goal[0] - start[0], goal[1] - start[1])
            < 2 * self.config.pregoal_distance
        ):
            # a short hop to a goal the base can turn at: a lead-in would only add a
            # U-turn behind the goal
            pre = None
        leadin = 0.0
        if pre is not None:
            pre_cell = cm.world_to_cell(pre[0], pre[1])
            if (
                cm.contains(*pre_cell)
                and cm.labels()[pre_cell[1], pre_cell[0]] == cm.labels()[goal_cell[1], goal_cell[0]]
            ):
                target_cell, tail = pre_cell, np.array([[goal[0], goal[1]]])
                leadin = math.hypot(goal[0] - pre[0], goal[1] - pre[1])
        grid_path = planner.plan(cm, start_cell, target_cell)
        vertices = smooth_path(cm, grid_path.cells, self.config.cost_weight)
        xy = np.array([cm.cell_to_world(c, r) for c, r in vertices])
        xy[0] = start[:2]
        if tail is not None:
            xy = np.vstack([xy, tail])
        else:
            xy[-1] = goal[:2]
        poses = _resample(xy, self.config.path_spacing, goal[2])
        length = (
            float(np.sum(np.hypot(*np.diff(poses[:, :2], axis=0).T))) if len(poses) > 1 else 0.0
        )
        return PlannedPath(poses=poses, cost=grid_path.cost, length=length, leadin=leadin)

    def _pregoal(self, goal: Pose2) -> Pose2 | None:
        """The start of a straight lead-in to the goal along its yaw: the farthest pose up
        to ``pregoal_distance`` behind the goal such that the footprint stays free along
        the lead-in and the base can turn in place at its start (centre clearance above
        the circumscribed radius). None if no lead-in of at least 0.2 m qualifies."""
        d = self.config.pregoal_distance
        if d <= 0:
            return None
        c, s = math.cos(goal[2]), math.sin(goal[2])
        samples = np.arange(0.0, d + 1e-9, 0.05)
        poses = np.stack(
            [goal[0] - c * samples, goal[1] - s * samples, np.full_like(samples, goal[2])], axis=1
        )
        free = ~self.footprint.collides(self.costmap, poses)
        n_free = len(free) if bool(np.all(free)) else int(np.argmin(free))
        turn_ok = self.costmap.distance_at(poses[:, :2]) > (
            self.footprint.circumscribed_radius + self.footprint.threshold + 0.03
        )
        for i in range(n_free - 1, 3, -1):
            if turn_ok[i]:
                return (float(poses[i, 0]), float(poses[i, 1]), goal[2])
        return None

    def _can_turn_at(self, pose: Pose2) -> bool:
        """True if the footprint can turn in place through a full circle at ``pose``."""
        need = self.footprint.circumscribed_radius + self.footprint.threshold + 0.03
        return bool(self.costmap.distance_at(np.array([pose[:2]]))[0] > need)

    def check_goal(self, goal: Pose2) -> None:
        """Raise if the footprint at ``goal`` (map) touches a static obstacle.

        Raises:
            OffMap, InObstacle.
        """
        cm = self.costmap
        cell = cm.world_to_cell(goal[0], goal[1])
        if not cm.contains(*cell):
            raise OffMap(f"goal ({goal[0]:.2f}, {goal[1]:.2f}) is outside the map")
        if bool(self.footprint.collides(cm, np.array([goal]))[0]):
            x, y, yaw = goal
            raise InObstacle(
                f"the footprint at goal ({x:.2f}, {y:.2f}, {yaw:.2f}) touches an obstacle"
            )

    # ----------------------------------------------------------------- sensing
    def update_scan(self, scan: LaserScan, pose: Pose2) -> None:
        """Mark/clear the local costmap with ``scan`` taken at robot ``pose`` (map)."""
        lidar = SE2(*pose) * SE2(MOUNTS.lidar_xyz[0], MOUNTS.lidar_xyz[1], MOUNTS.lidar_yaw)
        self.local.move_to(pose[0], pose[1])
        angles = scan.angle_min + scan.angle_increment * np.arange(
            len(scan.ranges), dtype=np.float64
        )
        self.local.update(
            (lidar.x, lidar.y), lidar.yaw, angles, np.asarray(scan.ranges), scan.range_max
        )
        self._local_costmap = None

    def local_costmap(self, pose: Pose2) -> Costmap:
        """The current inflated local window (rolled to ``pose``)."""
        before = (self.local.origin_col, self.local.origin_row)
        self.local.move_to(pose[0], pose[1])
        if self._local_costmap is None or before != (self.local.origin_col, self.local.origin_row):
            self._local_costmap = self.local.costmap(self.config.inflation)
        return self._local_costmap

    # ------------------------------------------------------------------ goals
    def _reset_goal_state(self, now: float) -> None:
        self.recoveries = 0
        self._path_index = 0
        self._command: tuple[float, float] = (0.0, 0.0)
        self._progress_best = math.inf
        self._progress_time = now
        self._blocked_since: float | None = None
        self._recovery: _Recovery | None = None
        self._recovery_index = 0
        self._pose_ok_time = now
        self.start_time = now
        self.travelled = 0.0
        self._last_pose: Pose2 | None = None
        self._shim_active = False
        self._approach_attempts = 0

    def start(
        self,
        goal: Pose2,
        xy_tolerance: float,
        yaw_tolerance: float,
        pose: Pose2,
        now: float,
        timeout: float = 0.0,
    ) -> PlannedPath:
        """Begin navigating to ``goal`` from ``pose`` at sim time ``now``; returns the plan.

        Raises:
            The planning errors of :meth:`plan` (the goal is then not started).
        """
        self.goal = goal
        self.xy_tolerance = xy_tolerance
        self.yaw_tolerance = yaw_tolerance
        self.timeout = timeout
        self._dock_tracker = None
        if self._direct_approach_free(pose, goal):
            # a short move the final approach makes on its own (a re-park, the next
            # station a few centimetres back along the wall): no staging, no undocking
            self.target, self._dock, self._undock = goal, [], []
            self.check_goal(goal)
            path = _direct_path(pose, goal)
            self.path = path
            self.approach = self._target_approach()
            self._reset_goal_state(now)
            self.state = "approach"
            return path
        self.target, self._dock = self._staging(goal, pose)
        self._undock = self._undocking(pose)
        path = self.plan(sequence_end(pose, self._undock) if self._undock else pose, self.target)
        if self._undock:
            path.poses[0, :2] = pose[:2]  # progress is measured from where the base is
        self.path = path
        self.approach = self._target_approach()
        self._reset_goal_state(now)
        self.state = "follow"
        if self._undock:
            self.state = "dock"
            self._dock_start = now
            self._dock_tracker = ArcTracker(pose, self._undock, self.config.tracking)
        return path

    def _direct_approach_free(self, start: Pose2, goal: Pose2) -> bool:
        """True if ``goal`` is within ``approach_radius`` of ``start`` and the final
        approach alone, simulated on a kinematic unicycle from ``start``, ends at the goal
        with the footprint clear by the margin along the way on both the static and the
        current local costmap.

        Why: the staging and undocking arcs (:meth:`_staging`, :meth:`_undocking`) exist
        for goals and starts the base cannot turn at, and for a move of a few
        centimetres between two such poses (the next station along a wall beside an
        obstacle, a re-park) they replace a straight back-up by a manoeuvre of half a
        metre or more around the obstacle, checked on the static map only: where the
        map is more optimistic than the lidar (an obstacle face the exploration saw
        poorly, range noise marking the cell in front of a face) those arcs are blocked
        as they run, and the recoveries that follow found no way back (two l_room
        stations beside its box were lost so)."""
        c = self.config
        if c.direct_approach_time <= 0:
            return False
        if math.hypot(goal[0] - start[0], goal[1] - start[1]) > c.approach_radius:
            return False
        poses = _simulate_approach(
            FinalApproach(goal, self.xy_tolerance, self.yaw_tolerance, c.approach),
            start,
            c.dwa.control_period,
            c.direct_approach_time,
        )
        if poses is None:
            return False
        for costmap in (self.costmap, self.local_costmap(start)):
            if bool(np.any(self.footprint.collides(costmap, poses))):
                return False
        return True

    def _undocking(self, start: Pose2) -> list[Primitive]:
        """Arcs out of a start pose the footprint cannot turn at (the mirror of
        :meth:`_staging`): without them the follower's first turn toward the path is
        blocked, and the recoveries' escape arcs are not aimed at the path."""
        if self._can_turn_at(start):
            return []
        if math.hypot(self.target[0] - start[0], self.target[1] - start[1]) < 0.05:
            return []
        return self._arcs_to_turnable(start, self.target, start)

    def _arcs_costmap(self, robot: Pose2, pose: Pose2) -> Costmap:
        """The costmap to plan arcs from ``pose`` on, the robot being at ``robot``: the
        local window (the static map's obstacles plus what the lidar sees now, which is
        what the arcs are checked against as they run) when ``pose`` lies far enough
        inside it for the arcs to stay in it, else the static costmap."""
        local = self.local_costmap(robot)
        reach = (
            self.config.escape.depth
            * self.config.escape.primitive_time
            * (self.config.escape.speed)
            + self.footprint.circumscribed_radius
        )
        x0, y0 = local.origin_x, local.origin_y
        x1 = x0 + local.width * local.resolution
        y1 = y0 + local.height * local.resolution
        inside = x0 + reach <= pose[0] <= x1 - reach and y0 + reach <= pose[1] <= y1 - reach
        return local if inside else self.costmap

    def _arcs_to_turnable(self, pose: Pose2, toward: Pose2, robot: Pose2) -> list[Primitive]:
        """Arcs from ``pose`` to where the base can turn, ending near ``toward``, with the
        widest footprint clearance some arcs keep (the tracker holds them to ~1 cm);
        [] if none reach such a pose. ``robot``: where the base is now."""
        costmap = self._arcs_costmap(robot, pose)
        for extra in (0.03, 0.015, 0.0):
            arcs, reached = plan_escape(
                self.footprint,
                costmap,
                pose,
                (toward[0], toward[1]),
                self.config.escape,
                min_clearance=self.footprint.margin + extra,
            )
            if reached:
                return arcs
        return []

    def _staging(self, goal: Pose2, start: Pose2) -> tuple[Pose2, list[Primitive]]:
        """Where to park first and the arcs from there to ``goal``.

        A goal the footprint cannot turn at (a corner) can only be entered along a
        curve: search the escape arcs *from* the goal to a pose where the base can turn,
        park there, then retrace them backwards (exact for constant arcs). Any other
        goal: itself, no arcs.
        """
        self.check_goal(goal)
        if self._can_turn_at(goal):
            return goal, []
        arcs = self._arcs_to_turnable(goal, start, start)
        if not arcs:
            return goal, []
        return sequence_end(goal, arcs), reversed_sequence(arcs)

    def _target_approach(self) -> FinalApproach:
        """Final approach to the current target (the staging pose: tight tolerances, as
        the arcs after it run open loop)."""
        if self.target == self.goal:
            return FinalApproach(
                self.goal, self.xy_tolerance, self.yaw_tolerance, self.config.approach
            )
        return FinalApproach(
            self.target,
            min(self.xy_tolerance, 0.03),
            min(self.yaw_tolerance, math.radians(2.0)),
            self.config.approach,
        )

    def cancel(self) -> StepOutput:
        """Stop: the caller must send the returned zero command."""
        self.state = "idle"
        self._command = (0.0, 0.0)
        return StepOutput(0.0, 0.0, "idle")

    # ------------------------------------------------------------------- control
    def step(self, now: float, pose: Pose2 | None, pose_stamp: float) -> StepOutput:
        """One control step at sim time ``now`` with the latest localised ``pose``."""
        c = self.config
        if self.state in ("idle", "succeeded", "aborted"):
            return StepOutput(0.0, 0.0, self.state)
        if self.timeout > 0 and now - self.start_time > self.timeout:
            return self._abort(
                NavigationTimeout(f"goal not reached within {self.timeout:.1f} sim s")
            )
        if pose is None or now - pose_stamp > c.pose_timeout:
            if now - self._pose_ok_time > c.pose_abort:
                return self._abort(
                    NoPose(f"no localised pose for {now - self._pose_ok_time:.1f} sim s")
                )
            self._command = (0.0, 0.0)
            self._progress_time = now  # do not count the wait as lack of progress
            return StepOutput(
                0.0, 0.0, "waiting_for_pose", distance_remaining=self._remaining(pose)
            )
        self._pose_ok_time = now
        if self._last_pose is not None:
            self.travelled += math.hypot(pose[0] - self._last_pose[0], pose[1] - self._last_pose[1])
        self._last_pose = pose
        assert self.approach is not None
        dist_goal, _ = self.approach.errors(pose)
        if self.state == "recovery":
            return self._recover(now, pose)
        if self.state == "dock":
            return self._run_dock(now, pose, dist_goal)
        if self.state == "follow" and (
            self._remaining(pose) < c.approach_radius or dist_goal < c.approach_close
        ):
            self.state = "approach"
        if self.state == "approach":
            if dist_goal > c.approach_radius * 2.0:
                self.state = "follow"  # pushed away: follow the path again
            else:
                return self._final_approach(now, pose, dist_goal)
        return self._follow(now, pose, dist_goal)

    def _remaining(self, pose: Pose2 | None) -> float:
        if self.path is None:
            return 0.0
        pts = self.path.poses[self._path_index :, :2]
        if len(pts) < 2:
            return (
                0.0
                if pose is None
                else math.hypot(self.target[0] - pose[0], self.target[1] - pose[1])
            )
        rest = float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
        if pose is not None:
            rest += math.hypot(pts[0, 0] - pose[0], pts[0, 1] - pose[1])
        return rest

    def _follow(self, now: float, pose: Pose2, dist_goal: float) -> StepOutput:
        c = self.config
        assert self.path is not None
        pts = self.path.poses[:, :2]
        window = pts[self._path_index : self._path_index + 80]
        nearest = int(np.argmin(np.hypot(window[:, 0] - pose[0], window[:, 1] - pose[1])))
        self._path_index += nearest
        deviation = math.hypot(*(pts[self._path_index] - pose[:2]))
        if deviation > c.replan_deviation:
            try:
                self.path = self.plan(pose, self.target)
                self._path_index = 0
            except BasePlannerError:
                pass  # keep the old path; the progress checker decides
        remaining = self._remaining(pose)
        if remaining < self._progress_best - c.progress_distance:
            self._progress_best = remaining
            self._progress_time = now
            self._recovery_index = 0
        if now - self._progress_time > c.progress_window:
            return self._begin_recovery(now, pose, remaining)
        n_local = max(2, int(c.local_path_length / c.path_spacing))
        local_path = _until_cusp(self.path.poses[self._path_index : self._path_index + n_local, :2])
        shim = self._rotate_to_path(now, pose, local_path)
        if shim is not None:
            return StepOutput(shim[0], shim[1], "follow", distance_remaining=remaining)
        # slow down before the goal so the final approach starts at a gentle speed
        limit = math.sqrt(
            c.approach_entry_speed**2
            + 2.0 * c.slowdown_decel * max(0.0, remaining - c.approach_radius)
        )
        cmd = self.controller.command(
            pose, self._command, local_path, self.local_costmap(pose), speed_limit=limit
        )
        if not cmd.valid or (cmd.linear == 0.0 and abs(cmd.angular) < 1e-3):
            if self._blocked_since is None:
                self._blocked_since = now
            elif now - self._blocked_since > c.blocked_time:
                return self._begin_recovery(now, pose, remaining)
        else:
            self._blocked_since = None
        self._command = (cmd.linear, cmd.angular)
        return StepOutput(cmd.linear, cmd.angular, "follow", distance_remaining=remaining)

    def _rotate_to_path(
        self, now: float, pose: Pose2, local_path: NDArray[np.float64]
    ) -> tuple[float, float] | None:
        """Rotation shim (as Nav2's RotationShimController): if the path leaves at more
        than ``shim_angle`` from the heading, turn in place toward it first (when the
        footprint can turn there); DWA scores a large heading error poorly against the
        clearance it costs and would otherwise creep."""
        c = self.config
        if len(local_path) < 2:
            return None
        # the first path point ``shim_lookahead`` away in a straight line, not along the
        # path: where the path doubles back (a U-turn onto a lead-in) a point a fixed
        # arc length ahead can sit right beside the robot and give no direction at all
        gaps = np.hypot(local_path[:, 0] - pose[0], local_path[:, 1] - pose[1])
        far = np.nonzero(gaps >= c.shim_lookahead)[0]
        ahead = local_path[int(far[0])] if len(far) else local_path[-1]
        if math.hypot(ahead[0] - pose[0], ahead[1] - pose[1]) < 0.1:
            return None
        err = wrap_angle(math.atan2(ahead[1] - pose[1], ahead[0] - pose[0]) - pose[2])
        threshold = c.shim_angle if not self._shim_active else c.shim_release
        if abs(err) < threshold:
            self._shim_active = False
            return None
        probe = np.array([[pose[0], pose[1], pose[2] + math.copysign(0.15, err)]])
        if bool(self.footprint.collides(self.local_costmap(pose), probe)[0]):
            self._shim_active = False
            return None
        self._shim_active = True
        v0 = self._command[0]
        v = max(0.0, abs(v0) - c.dwa.max_accel * c.dwa.control_period) * (1.0 if v0 >= 0 else -1.0)
        w = math.copysign(min(c.dwa.max_yaw_rate * 0.6, 2.0 * abs(err)), err)
        # no progress credit for turning: a half turn takes 4.4 s of the 8 s window, and a
        # shim that alternates with DWA at a tight spot must not hold off the recoveries
        self._command = (v, w)
        return v, w

    def _final_approach(self, now: float, pose: Pose2, dist_goal: float) -> StepOutput:
        assert self.approach is not None
        v, w = self.approach.step(pose)
        # safety: the footprint a short time ahead must stay free
        ahead = np.array(
            [
                [
                    pose[0] + 0.3 * v * math.cos(pose[2]),
                    pose[1] + 0.3 * v * math.sin(pose[2]),
                    pose[2] + 0.3 * w,
                ]
            ]
        )
        if (v != 0.0 or w != 0.0) and bool(
            self.footprint.collides(self.local_costmap(pose), ahead)[0]
        ):
            v, w = 0.0, 0.0
            if self._blocked_since is None:
                self._blocked_since = now
            elif now - self._blocked_since > self.config.blocked_time:
                self.approach = self._target_approach()
                return self._begin_recovery(now, pose, dist_goal, first="escape")
        else:
            self._blocked_since = None
        self._command = (v, w)
        if self.approach.phase == "done":
            self._command = (0.0, 0.0)
            dist, yaw_err = self.approach.errors(pose)
            if (dist > self.xy_tolerance or abs(yaw_err) > self.yaw_tolerance) and (
                self._approach_attempts < self.config.max_approach_attempts
            ):
                # latched outside the tolerance (e.g. the pose estimate moved): approach again
                self._approach_attempts += 1
                self.approach = self._target_approach()
                return StepOutput(0.0, 0.0, "approach", distance_remaining=dist_goal)
            if self._dock:
                self.state = "dock"
                self._dock_start = now
                return StepOutput(0.0, 0.0, "dock", distance_remaining=dist_goal)
            self.state = "succeeded"
            return StepOutput(0.0, 0.0, "succeeded", distance_remaining=dist_goal)
        return StepOutput(v, w, "approach", distance_remaining=dist_goal)

    def _run_dock(self, now: float, pose: Pose2, dist_goal: float) -> StepOutput:
        """Track the undocking arcs out of the start, or the staging arcs back into the
        goal (then approach it precisely)."""
        if self._undock:
            return self._run_undock(now, pose, dist_goal)
        if self._dock_tracker is None:
            self._dock_tracker = ArcTracker(self.target, self._dock, self.config.tracking)
        tracker = self._dock_tracker
        t = now - self._dock_start
        if t < tracker.duration + 1.0:
            v, w = tracker.command(t, pose)
            if not self._touches(self.local_costmap(pose), pose, 0.1 * v, 0.1 * w):
                self._command = (v, w)
                return StepOutput(v, w, "dock", distance_remaining=dist_goal)
        # done (or blocked by something new): the final approach corrects what is left
        self._dock = []
        self._dock_tracker = None
        self.target = self.goal
        self.approach = self._target_approach()
        self.state = "approach"
        self._command = (0.0, 0.0)
        return StepOutput(0.0, 0.0, "approach", distance_remaining=dist_goal)

    def _run_undock(self, now: float, pose: Pose2, dist_goal: float) -> StepOutput:
        tracker = self._dock_tracker
        assert tracker is not None
        t = now - self._dock_start
        if t < tracker.duration + 0.5:
            v, w = tracker.command(t, pose)
            if not self._touches(self.local_costmap(pose), pose, 0.1 * v, 0.1 * w):
                self._command = (v, w)
                return StepOutput(v, w, "dock", distance_remaining=self._remaining(pose))
        self._undock = []
        self._dock_tracker = None
        self.state = "follow"
        self._progress_time = now
        self._command = (0.0, 0.0)
        return StepOutput(0.0, 0.0, "follow", distance_remaining=self._remaining(pose))

    # --------------------------------------------------------------- recoveries
    def _begin_recovery(
        self,
        now: float,
        pose: Pose2,
        remaining: float,
        first: RecoveryKind | None = None,
    ) -> StepOutput:
        if self.recoveries >= self.config.max_recoveries:
            return self._abort(
                Stuck(f"no progress after {self.recoveries} recoveries ({remaining:.2f} m left)")
            )
        if first is not None:
            kind = first
        else:
            kind = RECOVERY_ORDER[self._recovery_index % len(RECOVERY_ORDER)]
            self._recovery_index += 1
        self.recoveries += 1
        self._recovery = _Recovery(
            kind, pose, now, target_yaw=wrap_angle(pose[2] + self.config.recovery_rotate)
        )
        self.state = "recovery"
        self._blocked_since = None
        return self._recover(now, pose)

    def _end_recovery(self, now: float) -> None:
        self._recovery = None
        self.state = "follow"
        self._progress_time = now
        self._blocked_since = None
        # keep the best remaining distance so only real progress resets the recovery order

    def _recover(self, now: float, pose: Pose2) -> StepOutput:
        rec = self._recovery
        assert rec is not None
        c = self.config
        if rec.kind == "clear_replan":
            self.local.clear()
            self._local_costmap = None
            try:
                self.path = self.plan(pose, self.target)
                self._path_index = 0
            except BasePlannerError as exc:
                return self._abort(exc)
            self._end_recovery(now)
            return StepOutput(0.0, 0.0, "recovery")
        costmap = self.local_costmap(pose)
        if rec.kind == "rotate":
            err = wrap_angle(rec.target_yaw - pose[2])
            if abs(err) < 0.05 or now - rec.start_time > 6.0:
                self._end_recovery(now)
                return StepOutput(0.0, 0.0, "recovery")
            if self._touches(costmap, pose, 0.0, math.copysign(0.15, err)):
                # blocked this way: try the other way round once, else give up
                if abs(err) <= math.pi and not self._touches(
                    costmap, pose, 0.0, -math.copysign(0.15, err)
                ):
                    rec.target_yaw = wrap_angle(
                        pose[2] - math.copysign(2 * math.pi - abs(err), err)
                    )
                    err = -math.copysign(2 * math.pi - abs(err), err)
                else:
                    self._end_recovery(now)
                    return StepOutput(0.0, 0.0, "recovery")
            w = math.copysign(min(0.6, 1.5 * abs(err)), err)
            self._command = (0.0, w)
            return StepOutput(0.0, w, "recovery")
        if rec.sequence is None:
            rec.sequence, _ = plan_escape(
                self.footprint, costmap, pose, (self.target[0], self.target[1]), c.escape
            )
            rec.segment_start = now
        elapsed = now - rec.segment_start
        while rec.sequence and elapsed >= rec.sequence[0][2]:
            elapsed -= rec.sequence[0][2]
            rec.segment_start += rec.sequence[0][2]
            rec.sequence.pop(0)
        if not rec.sequence:
            self._end_recovery(now)
            return StepOutput(0.0, 0.0, "recovery")
        v, w, _ = rec.sequence[0]
        # the plan was checked on the costmap of its start; stop on any new contact
        if self._touches(costmap, pose, 0.1 * v, 0.1 * w):
            self._end_recovery(now)
            return StepOutput(0.0, 0.0, "recovery")
        self._command = (v, w)
        return StepOutput(v, w, "recovery")

    def _touches(self, costmap: Costmap, pose: Pose2, forward: float, turn: float) -> bool:
        """True if the footprint moved by ``forward`` m and turned by ``turn`` rad touches an
        obstacle (no margin: recoveries may move within the margin, never into contact)."""
        c, s = math.cos(pose[2]), math.sin(pose[2])
        probe = np.array([[pose[0] + forward * c, pose[1] + forward * s, pose[2] + turn]])
        return bool(self.footprint.clearance(costmap, probe, 0.1)[0] <= 0.0)

    def _abort(self, error: BasePlannerError) -> StepOutput:
        self.state = "aborted"
        self._command = (0.0, 0.0)
        return StepOutput(0.0, 0.0, "aborted", error=error)


def _simulate_approach(
    approach: FinalApproach, start: Pose2, dt: float, limit_s: float
) -> NDArray[np.float64] | None:
    """The poses (N, 3) ``approach`` drives a kinematic unicycle through from ``start``
    (map) at control period ``dt`` s until it is done; None if not done within
    ``limit_s`` sim s. ``approach`` is consumed (its latches move)."""
    x, y, yaw = start
    poses = [(x, y, yaw)]
    for _ in range(max(1, int(limit_s / dt))):
        v, w = approach.step((x, y, yaw))
        if approach.phase == "done":
            return np.asarray(poses, dtype=np.float64)
        # exact unicycle arc over one period (the commands are small and slow here)
        if abs(w) > 1e-9:
            x += v / w * (math.sin(yaw + w * dt) - math.sin(yaw))
            y -= v / w * (math.cos(yaw + w * dt) - math.cos(yaw))
        else:
            x += v * dt * math.cos(yaw)
            y += v * dt * math.sin(yaw)
        yaw = wrap_angle(yaw + w * dt)
        poses.append((x, y, yaw))
    return None


def _direct_path(start: Pose2, goal: Pose2) -> PlannedPath:
    """A two-pose "plan" for a direct final approach (the progress checker and the
    recoveries measure against it)."""
    poses = np.array([[start[0], start[1], goal[2]], [goal[0], goal[1], goal[2]]])
    length = math.hypot(goal[0] - start[0], goal[1] - start[1])
    return PlannedPath(poses=poses, cost=length, length=length)


def _until_cusp(path: NDArray[np.float64], max_turn: float = 0.5 * math.pi) -> NDArray[np.float64]:
    """``path`` (N, 2) up to where it turns back by more than ``max_turn`` rad from its
    first direction (a U-turn onto a lead-in): DWA scores progress toward the local path's
    end, and past a hairpin that end lies behind the robot, so it would not move."""
    if len(path) < 3:
        return path
    d = np.diff(path, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    turned = np.abs((heading - heading[0] + math.pi) % (2 * math.pi) - math.pi)
    back = np.nonzero(turned > max_turn)[0]
    return path if len(back) == 0 else path[: max(2, int(back[0]) + 1)]


def _resample(xy: NDArray[np.float64], spacing: float, final_yaw: float) -> NDArray[np.float64]:
    """Poses (N, 3) every ≤ ``spacing`` m along polyline ``xy``; yaw along the segments,
    the goal yaw at the end."""
    out = [xy[0]]
    for a, b in itertools.pairwise(xy):
        length = float(np.hypot(*(b - a)))
        n = max(1, math.ceil(length / spacing))
        t = (np.arange(1, n + 1) / n)[:, None]
        out.extend(a[None, :] + t * (b - a)[None, :])
    pts = np.asarray(out)
    if len(pts) == 1:
        return np.array([[pts[0, 0], pts[0, 1], final_yaw]])
    d = np.diff(pts, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    yaw = np.concatenate([yaw, [final_yaw]])
    keep = np.concatenate([[True], np.hypot(d[:, 0], d[:, 1]) > 1e-9])
    return np.column_stack([pts, yaw])[keep]
