"""The arm planner's library core: IK, planning, dense re-validation and timing, no bus.

:class:`ArmPlanner` owns the model, the collision model (fed with joint states and depth
clouds), the IK solver, the planners (by name) and the time parameterisation. Every path a
planner returns is re-validated densely: the timed samples that will actually be executed
are checked with no joint moving more than ``validation_resolution`` rad between checked
states (for the stop-at-waypoints profile those samples lie on the path's segments, so this
is the dense check of the path itself); a failure is a ``plan_failed`` error, never a
returned trajectory.

Thread safety: one lock serialises planning, IK and environment updates (the node serves
queries and the move action from several threads; Pinocchio/coal data are not shareable);
joint-state updates take only a small lock of their own.
"""

from __future__ import annotations

import importlib.util
import logging
import threading
import time
from dataclasses import dataclass, field

import msgspec
import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from amber.common.geometry import SE2, se2_to_matrix3d
from amber.common.params import require
from amber.common.registry import Registry
from amber.common.robot import ARM_JOINTS
from amber.services.arm_planner.collision import (
    ENVIRONMENT,
    CollisionModel,
    EnvironmentStats,
    depth_sensor_transform,
)
from amber.services.arm_planner.errors import (
    CollisionError,
    IkFailed,
    InvalidRequest,
    MissingExtra,
    PlanFailed,
)
from amber.services.arm_planner.ik import IkMode, IkSolution, LevenbergMarquardtIK
from amber.services.arm_planner.lookahead import LookaheadConfig
from amber.services.arm_planner.model import ArmModel, FloatArray
from amber.services.arm_planner.occupancy_world import OccupancyConfig, OccupancyWorld
from amber.services.arm_planner.planners import (
    AutoPlanner,
    CartesianPlanner,
    PathPlanner,
    PlannedPath,
    PlanningProblem,
    RrtConnectPlanner,
)
from amber.services.arm_planner.servo import ServoConfig
from amber.services.arm_planner.timing import (
    TimedTrajectory,
    TimeOptimalParameterization,
    TimeParameterization,
    ToppraParameterization,
    TrapezoidalParameterization,
    limit_ratio,
)

log = logging.getLogger(__name__)

PATH_PLANNERS: Registry[PathPlanner] = Registry("arm path planner")
"""Path planner slot: factories ``(ArmPlanner) -> PathPlanner``, built in this order (a
later one may compose earlier ones through ``ArmPlanner.planners``)."""
PATH_PLANNERS.register(
    "cartesian", lambda core: CartesianPlanner(core.arm, core.collision, core.ik)
)
PATH_PLANNERS.register(
    "rrt_connect",
    lambda core: RrtConnectPlanner(
        core.arm,
        core.collision,
        core.ik,
        check_budget=core.config.rrt_check_budget,
        seed=core.seed + 1,
        wall_limit_s=core.config.rrt_wall_limit_s,
    ),
)
PATH_PLANNERS.register(
    "auto",
    lambda core: AutoPlanner(
        core.planners["cartesian"],
        core.planners["rrt_connect"],
        cartesian_max_distance=core.config.cartesian_max_distance,
    ),
)

PLANNERS = PATH_PLANNERS.names()
"""Planner names accepted by :meth:`ArmPlanner.plan`."""

TOPPRA_EXTRA = "pip install 'amber-arm-planner[toppra]'"


def _toppra(
    velocity_limit: FloatArray, acceleration_limit: FloatArray, dt: float
) -> ToppraParameterization:
    if importlib.util.find_spec("toppra") is None:
        raise MissingExtra(
            "time parameterisation 'toppra' needs the optional toppra package, which is not "
            f"installed: {TOPPRA_EXTRA} (or choose 'topp', the built-in time-optimal one)"
        )
    return ToppraParameterization(velocity_limit, acceleration_limit, dt=dt)


TIME_PARAMETERIZATIONS: Registry[TimeParameterization] = Registry("time parameterisation")
"""Time parameterisation slot: factories ``(velocity_limit, acceleration_limit, dt=)``.
``trapezoidal`` stops at every waypoint (the profile Cartesian sweeps with a tool speed do
not use); the others are smooth."""
TIME_PARAMETERIZATIONS.register("topp", TimeOptimalParameterization)
TIME_PARAMETERIZATIONS.register("toppra", _toppra, note=f"optional extra: {TOPPRA_EXTRA}")
TIME_PARAMETERIZATIONS.register("trapezoidal", TrapezoidalParameterization)


class ArmPlannerConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Tunables (m, rad, s).

    Attributes:
        environment_padding: Margin kept from the environment and the floor, m.
        self_padding: Margin between robot bodies, m.
        voxel_size: Octree leaf size of the depth environment, m.
        robot_filter_margin: Depth points this close to the robot are the robot itself, m.
        validation_resolution: Joint step of the dense re-validation, rad.
        rrt_check_budget: Budget of one RRT-Connect attempt, in state validity checks
            (its first two tries get half each). Counted, not timed, so a plan does not
            depend on machine load or the sim's real-time factor; ≈ 0.8 CPU s on one core
            of the project's machine (≈ 26 000 checks per CPU s against a wall cloud).
        rrt_wall_limit_s: Wall seconds one RRT-Connect solve may take in any case (a
            backstop for waits in which no check is counted, e.g. OMPL waiting for a valid
            goal state; far above any real solve's ≈ 1 s).
        rrt_attempts: RRT-Connect solves tried before ``plan_failed``.
        cartesian_max_distance: ``auto`` tries a Cartesian line for tool goals this close, m.
        time_parameterization: Time parameterisation plugin (``TIME_PARAMETERIZATIONS``):
            ``topp`` (own time-optimal, default), ``toppra`` (the package, an optional
            extra) or ``trapezoidal`` (stop at every waypoint).
        sample_dt: Trajectory sample period, s.
        occupancy: The persistent occupancy octree (:mod:`.occupancy_world`).
        floor_margin: Depth points lower than this are the floor's: they clear the rays
            that reach them but are no obstacle (the floor is its own half-space), m.
        seed: Seed of the IK restarts and RRT-Connect sampling.
        servo: The detector servo (``srv/servo``, :mod:`.servo`).
        start_repair_radii: A start that collides with the environment only (a voxel the
            cameras added within ``environment_padding`` of the arm after the last plan
            ended there) is repaired, like MoveIt's ``FixStartStateCollision`` adapter:
            random states within each of these joint-space radii in turn (largest joint
            offset, rad) are tried, and the valid one closest to the start becomes the
            plan's start, reached by a short rest-to-rest move first. Empty: never repair
            (the plan fails with ``collision``). Self or floor contacts are never repaired.
        start_repair_samples: Random states tried per radius.
        stowed_arm_is_robot: The cells inside the stowed arm's bounding capsules (at
            ``arm.home``, plus ``robot_filter_margin``) are the robot's, like the chassis':
            the stow lies inside the chassis footprint above it, in the volume the robot
            drives with. The cameras never see those cells while the arm stands there (it
            hides them), so they are unknown but for the arm's own body marks, which a
            rebuild of the octree (keyframes dropped) forgets: every stow then ended "goal
            configuration is in collision" (whole-room l_room, station 35 of 44).
        lookahead: Planning the next move while the current one executes
            (:mod:`.lookahead`).
    """

    environment_padding: float = 0.02
    self_padding: float = 0.005
    voxel_size: float = 0.04
    robot_filter_margin: float = 0.05
    validation_resolution: float = 0.01
    rrt_check_budget: int = 20000
    rrt_wall_limit_s: float = 30.0
    rrt_attempts: int = 3
    cartesian_max_distance: float = 0.25
    time_parameterization: str = "topp"
    sample_dt: float = 0.02
    occupancy: OccupancyConfig = msgspec.field(default_factory=OccupancyConfig)
    floor_margin: float = 0.03
    seed: int = 0
    servo: ServoConfig = msgspec.field(default_factory=ServoConfig)
    start_repair_radii: tuple[float, ...] = (0.01, 0.02, 0.05)
    start_repair_samples: int = 64
    stowed_arm_is_robot: bool = True
    lookahead: LookaheadConfig = msgspec.field(default_factory=LookaheadConfig)

    def __post_init__(self) -> None:
        require(
            all(r > 0 for r in self.start_repair_radii)
            and list(self.start_repair_radii) == sorted(self.start_repair_radii),
            "start_repair_radii",
            "must be > 0 and increasing",
        )
        require(self.start_repair_samples >= 1, "start_repair_samples", "must be >= 1")
        for name in ("environment_padding", "self_padding", "robot_filter_margin"):
            require(getattr(self, name) >= 0, name, "must be >= 0")
        for name in ("voxel_size", "validation_resolution", "sample_dt"):
            require(getattr(self, name) > 0, name, "must be > 0")
        require(self.rrt_attempts >= 1, "rrt_attempts", "must be >= 1")
        require(self.rrt_check_budget >= 2, "rrt_check_budget", "must be >= 2")
        require(self.rrt_wall_limit_s > 0, "rrt_wall_limit_s", "must be > 0")
        require(
            self.time_parameterization in TIME_PARAMETERIZATIONS.names(),
            "time_parameterization",
            f"must be one of {TIME_PARAMETERIZATIONS.describe()}",
        )


@dataclass
class PlanResult:
    """A validated, timed plan.

    ``poses_reached``: for a Cartesian path through via poses, how many of the via poses
    and goal it reaches (all of them unless the plan was cut with ``allow_partial``).
    """

    path: PlannedPath
    trajectory: TimedTrajectory
    goal_q: FloatArray
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def poses_reached(self) -> int:
        """Via poses + goal the path reaches (1 for a path without via poses)."""
        return len(self.path.segment_ends) if self.path.segment_ends else 1


def _after_escape(escape: TimedTrajectory, main: TimedTrajectory) -> TimedTrajectory:
    """``escape`` then ``main`` as one trajectory (both start and end at rest, so the
    joint is continuous in position and velocity)."""
    offset = escape.times[-1]
    return TimedTrajectory(
        times=np.concatenate([escape.times, main.times[1:] + offset]),
        positions=np.vstack([escape.positions, main.positions[1:]]),
        velocities=np.vstack([escape.velocities, main.velocities[1:]]),
        accelerations=np.vstack([escape.accelerations, main.accelerations[1:]]),
        method=main.method,
    )


def _cut_at_last_pose(path: PlannedPath) -> PlannedPath:
    """``path`` up to the waypoint of the last via pose it reached."""
    end = path.segment_ends[-1] + 1
    return PlannedPath(
        waypoints=path.waypoints[:end].copy(),
        planner=path.planner,
        fraction=path.fraction,
        planning_time_s=path.planning_time_s,
        details={**path.details, "cut": 1.0},
        stop_reason=path.stop_reason,
        path_param=None if path.path_param is None else path.path_param[:end].copy(),
        segment_ends=list(path.segment_ends),
    )


class ArmPlanner:
    """IK, planning and timing for the mounted UR5 (see module docstring)."""

    def __init__(self, config: ArmPlannerConfig | None = None, *, seed: int | None = None) -> None:
        self.config = config or ArmPlannerConfig()
        c = self.config
        seed = c.seed if seed is None else seed
        self.arm = ArmModel.load()
        self.collision = CollisionModel(
            self.arm, environment_padding=c.environment_padding, self_padding=c.self_padding
        )
        self.ik = LevenbergMarquardtIK(self.arm, self.collision, seed_rng=seed)
        self.seed = seed
        self._repairs = 0
        self.planners: dict[str, PathPlanner] = {}
        for name in PATH_PLANNERS.names():
            self.planners[name] = PATH_PLANNERS.create(name, self)
        limits = (self.arm.velocity_limit, self.arm.acceleration_limit)
        self.trapezoidal = TrapezoidalParameterization(*limits, dt=c.sample_dt)
        self.smooth: TimeParameterization | None = (
            None
            if c.time_parameterization == "trapezoidal"
            else TIME_PARAMETERIZATIONS.create(c.time_parameterization, *limits, dt=c.sample_dt)
        )
        self.lock = threading.RLock()
        # Joint states arrive on a Zenoh callback thread, which must never wait for a plan:
        # they take only this small lock.
        self._joints_lock = threading.Lock()
        self.joint_positions: FloatArray | None = None
        self.joint_stamp = -1.0
        self.environment_stamp = -1.0
        self.world = OccupancyWorld(c.occupancy)
        self._body_samples = self._arm_body_samples(c.occupancy.resolution / 2.0)
        # The shoulder (pan axis at the lift joint's height), centre of the planning region.
        pin.forwardKinematics(self.arm.model, self.collision.data, self.arm.home)
        self._shoulder = np.array(self.collision.data.oMi[1].translation, dtype=np.float64)
        self._cells_key: tuple[int, tuple[float, ...]] | None = None
        self._cells_odom: tuple[float, ...] = ()

    # -- inputs -----------------------------------------------------------------------

    def update_joints(self, names: list[str], positions: list[float], stamp: float) -> None:
        """Feed a joint state (names may be in any order and include other joints)."""
        index = {n: i for i, n in enumerate(names)}
        if not all(j in index for j in ARM_JOINTS):
            return
        q = np.array([positions[index[j]] for j in ARM_JOINTS])
        with self._joints_lock:
            self.joint_positions = q
            self.joint_stamp = stamp

    def update_environment(
        self, points_sensor: FloatArray, stamp: float, q_at_capture: FloatArray | None = None
    ) -> EnvironmentStats:
        """Rebuild the environment from depth points ((N, 3) in ``depth_sensor``, m)."""
        transform = depth_sensor_transform()
        points = np.asarray(points_sensor, dtype=np.float64).reshape(-1, 3)
        points_base = points @ transform[:3, :3].T + transform[:3, 3]
        with self.lock:
            q = q_at_capture if q_at_capture is not None else self.current()
            stats = self.collision.set_environment(
                points_base,
                q,
                resolution=self.config.voxel_size,
                robot_margin=self.config.robot_filter_margin,
            )
            self.environment_stamp = stamp
        return stats

    # -- persistent world ---------------------------------------------------------------

    def add_cloud(
        self,
        points_sensor: FloatArray,
        sensor_in_base: FloatArray,
        odom_pose: SE2,
        stamp: float,
        q_at_capture: FloatArray | None = None,
    ) -> int:
        """Integrate a depth cloud ((N, 3) in the sensor frame at ``sensor_in_base``, m) taken
        with the base at ``odom_pose`` (``odom``) into the occupancy octree. Points on the
        robot (arm at ``q_at_capture``) are dropped; floor points clear their rays. Returns
        the number of points integrated."""
        points = np.asarray(points_sensor, dtype=np.float64).reshape(-1, 3)
        points = points[np.all(np.isfinite(points), axis=1)]
        points_base = points @ sensor_in_base[:3, :3].T + sensor_in_base[:3, 3]
        with self.lock:
            q = q_at_capture if q_at_capture is not None else self.current()
            robot = self.collision.on_robot(points_base, q, self.config.robot_filter_margin)
            kept = points_base[~robot]
            self.world.add_cloud(kept, sensor_in_base[:3, 3].copy(), odom_pose, stamp)
            self.environment_stamp = max(self.environment_stamp, stamp)
        return len(kept)

    def set_map_from_odom(self, map_from_odom: SE2, base_odom: SE2 | None = None) -> None:
        """The localisation's ``map → odom``: re-anchors the ``odom``-frame octree in ``map``
        and moves the keyframes taken before the odometry drifted (beyond the occupancy
        config's ``reanchor_*`` tolerance) back to their ``map`` poses, so what was seen
        stays where it is relative to the base (:meth:`OccupancyWorld.set_map_from_odom`)."""
        with self.lock:
            self.world.set_map_from_odom(map_from_odom, base_odom)

    def refresh_world(
        self, odom_pose: SE2, q: FloatArray | None = None, *, clear_body: bool = True
    ) -> None:
        """Make the collision environment the octree's cells to avoid around the arm, with
        the base at ``odom_pose`` and the arm at ``q`` (default: current joints).

        The never-observed voxels the arm's own body (its bounding capsules) fills at ``q``
        are marked free first (nothing else can be there), so the space it has occupied is
        never unknown again and the arm can start from where it stands. Voxels the sensors
        observed keep their state, and no cell near the arm is dropped
        from the collision world: a wall voxel next to the detector is a wall (dropping
        those let each plan move the arm into the hole it left, millimetres at a time).
        Only cells in the bodies fixed to the base (chassis, pedestal) are the robot's.
        ``clear_body`` False skips the marking (the servo's periodic refresh while driving).
        """
        with self.lock:
            q = self.current() if q is None else np.asarray(q, dtype=np.float64)
            world = self.world
            if clear_body:
                world.mark_unknown_free(self._body_points(q, odom_pose))
            key = (world.version, tuple(np.round(odom_pose.as_tuple(), 4)))
            self._cells_odom = tuple(float(v) for v in key[1])
            if key == self._cells_key:
                return
            cells = world.collision_cells(odom_pose, self._shoulder, self._robots_own)
            base_from_odom = np.asarray(
                np.linalg.inv(se2_to_matrix3d(cells.base_in_odom)), dtype=np.float64
            )
            self.collision.set_environment_cells(
                cells.centres_odom, base_from_odom, cells.resolution
            )
            self._cells_key = key

    def world_key(self) -> tuple[int, tuple[float, ...]]:
        """What the collision environment's obstacles depend on: the octree's obstacle
        version and the base's ``odom`` pose (rounded to 0.1 mm / 0.1 mrad) of the last
        :meth:`refresh_world`. A path checked at one key is collision-free at any later
        refresh with the same key (only never-observed voxels were freed since)."""
        with self.lock:
            return self.world.obstacle_version, self._cells_odom

    def _arm_body_samples(self, spacing: float) -> list[tuple[int, FloatArray]]:
        """Points filling each link's bounding capsule, in its joint frame (for clearing)."""
        out = []
        for capsule in self.collision.capsules:
            a, b, r = capsule.a, capsule.b, capsule.radius
            lo = np.minimum(a, b) - r
            hi = np.maximum(a, b) + r
            axes = [np.arange(lo[i], hi[i] + spacing, spacing) for i in range(3)]
            grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
            ab = b - a
            t = np.clip((grid - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
            inside = np.linalg.norm(grid - (a + t[:, None] * ab), axis=1) <= r
            out.append((capsule.joint, grid[inside]))
        return out

    def _body_points(self, q: FloatArray, base: SE2) -> FloatArray:
        """The arm body's sample points at ``q`` in the frame ``base`` (the base's pose) is in."""
        data = self.collision.data
        pin.forwardKinematics(self.arm.model, data, q)
        parts = []
        for joint, local in self._body_samples:
            placement = data.oMi[joint]
            parts.append(local @ placement.rotation.T + placement.translation)
        if not parts:
            return np.zeros((0, 3))
        points = np.vstack(parts)
        c, s = np.cos(base.yaw), np.sin(base.yaw)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return np.asarray(points @ rotation.T + np.array([base.x, base.y, 0.0]))

    def current(self) -> FloatArray:
        """Latest joint positions (home before the first joint state), rad."""
        with self._joints_lock:
            q = self.joint_positions
        return q.copy() if q is not None else self.arm.home.copy()

    # -- work -------------------------------------------------------------------------

    def solve_ik(
        self,
        target: FloatArray,
        seed: FloatArray | None = None,
        *,
        mode: IkMode = "5dof",
        max_solutions: int = 4,
        max_attempts: int = 24,
    ) -> list[IkSolution]:
        """Collision-free IK solutions for ``target`` (4×4 in ``base_link``) ranked by distance
        from ``seed`` (default: current joints).

        Raises:
            IkFailed: if none was found.
        """
        with self.lock:
            seed_q = self.current() if seed is None else np.asarray(seed, dtype=np.float64)
            solutions = self.ik.solve(
                target, seed_q, mode=mode, max_solutions=max_solutions, max_attempts=max_attempts
            )
        if not solutions:
            raise IkFailed(
                f"no collision-free IK solution ({mode}) after {max_attempts} attempts: "
                f"{self.ik.failure_summary()}"
            )
        return solutions

    def plan(
        self,
        *,
        goal_q: FloatArray | None = None,
        goal_pose: FloatArray | None = None,
        start: FloatArray | None = None,
        planner: str = "auto",
        mode: IkMode = "5dof",
        via_poses: list[FloatArray] | None = None,
        tool_speed: float = 0.0,
        allow_partial: bool = False,
    ) -> PlanResult:
        """Plan, re-validate densely and time a motion from ``start`` (default: current).

        Args:
            via_poses: Detector poses (4×4, ``base_link``) a Cartesian path passes through
                before ``goal_pose`` (``planner`` must be ``cartesian``).
            tool_speed: Cruise speed of the detector along a Cartesian path, m/s (0: time
                optimal). The path is timed by the tool's path length, so the detector
                moves at this constant speed wherever the UR5 limits allow (it slows only
                to start, stop and turn).
            allow_partial: A Cartesian path through via poses that stops early (IK branch
                ends, collision) is cut at the last pose it reached and returned instead of
                failing (``PlanResult.poses_reached`` says how far); a path that reaches
                none still fails.

        Raises:
            InvalidRequest, CollisionError, IkFailed, PlanFailed (see :mod:`.planners`).
        """
        if via_poses and planner != "cartesian":
            raise InvalidRequest("via poses need the cartesian planner")
        if tool_speed < 0.0 or not np.isfinite(tool_speed):
            raise InvalidRequest(f"tool speed must be ≥ 0, got {tool_speed}")
        if tool_speed > 0.0 and planner != "cartesian":
            raise InvalidRequest("a tool speed needs the cartesian planner")
        if tool_speed > 0.0 and not isinstance(self.smooth, TimeOptimalParameterization):
            raise InvalidRequest("a tool speed needs the 'topp' time parameterisation")
        if planner not in self.planners:
            raise InvalidRequest(f"unknown planner {planner!r}; known: {', '.join(PLANNERS)}")
        if (goal_q is None) == (goal_pose is None):
            raise InvalidRequest("give exactly one of goal joints or goal pose")
        if goal_q is not None and np.asarray(goal_q).shape != (6,):
            raise InvalidRequest(f"goal joints must have 6 values, got {np.asarray(goal_q).size}")
        with self.lock:
            start_q = self.current() if start is None else np.asarray(start, dtype=np.float64)
            if start_q.shape != (6,):
                raise InvalidRequest(f"start must have 6 values, got {start_q.size}")
            if not self.arm.within_limits(start_q):
                raise CollisionError("start configuration is outside the joint limits")
            began = time.perf_counter()
            escape_from: FloatArray | None = None
            if not self.collision.is_valid(start_q):
                escape_from, start_q = start_q, self._repaired_start(start_q)
            problem = PlanningProblem(
                start=start_q,
                goal_q=None if goal_q is None else np.asarray(goal_q, dtype=np.float64),
                goal_pose=goal_pose,
                mode=mode,
                via_poses=list(via_poses or []),
            )
            path, trajectory, timings = self._plan_validated(
                self.planners[planner], problem, planner, tool_speed, allow_partial
            )
            if escape_from is not None:
                trajectory = _after_escape(
                    self.trapezoidal.parameterize(np.vstack([escape_from, start_q])), trajectory
                )
                path.details["start_repair_rad"] = float(np.max(np.abs(start_q - escape_from)))
            timings["total_s"] = time.perf_counter() - began
        return PlanResult(
            path=path, trajectory=trajectory, goal_q=path.waypoints[-1].copy(), timings=timings
        )

    def _robots_own(self, points_base: FloatArray) -> NDArray[np.bool_]:
        """Mask of ``points_base`` ((N, 3), ``base_link``) that are the robot's own space:
        the bodies fixed to the base and, with ``stowed_arm_is_robot``, the stowed arm."""
        margin = self.config.robot_filter_margin
        if self.config.stowed_arm_is_robot:
            return self.collision.on_robot(points_base, self.arm.home, margin)
        return self.collision.on_fixed_bodies(points_base, margin)

    def _repaired_start(self, start: FloatArray) -> FloatArray:
        """The valid state nearest ``start`` among random ones within the repair radii.

        Only a start whose contacts are all with the environment is repaired: the arm
        stands where the last validated plan left it, and a voxel seen since then lies
        within the padding of it (the true clearance is still positive, else a protective
        stop would have latched). The short move to the repaired state is the only motion
        not checked against the collision world; it is at most the radius that found it.

        Raises:
            CollisionError: self or floor contacts, or no valid state within the radii.
        """
        contacts = self.collision.contacts(start)
        if not self.config.start_repair_radii or any(ENVIRONMENT not in pair for pair in contacts):
            raise CollisionError(f"start configuration is in collision: {contacts}")
        rng = np.random.default_rng([self.seed, self._repairs])
        self._repairs += 1
        for radius in self.config.start_repair_radii:
            offsets = rng.uniform(-radius, radius, size=(self.config.start_repair_samples, 6))
            # Nearest first: the first valid candidate is the closest of this radius.
            for offset in offsets[np.argsort(np.max(np.abs(offsets), axis=1))]:
                candidate = start + offset
                if self.arm.within_limits(candidate) and self.collision.is_valid(candidate):
                    log.info(
                        "start in collision with the environment (%s): repaired by %.3f rad",
                        contacts,
                        float(np.max(np.abs(offset))),
                    )
                    return np.asarray(candidate, dtype=np.float64)
        raise CollisionError(
            f"start configuration is in collision: {contacts} (no valid state within "
            f"{self.config.start_repair_radii[-1]} rad)"
        )

    def _plan_validated(
        self,
        planner: PathPlanner,
        problem: PlanningProblem,
        name: str,
        tool_speed: float = 0.0,
        allow_partial: bool = False,
    ) -> tuple[PlannedPath, TimedTrajectory, dict[str, float]]:
        """Plan, time, and densely re-validate what will be executed; replan (RRT) on failure."""
        attempts = self.config.rrt_attempts if name != "cartesian" else 1
        last_error = "no attempt"
        timings = {"plan_s": 0.0, "timing_s": 0.0}
        for _ in range(attempts):
            t0 = time.perf_counter()
            path = planner.plan(problem)
            t1 = time.perf_counter()
            timings["plan_s"] += t1 - t0
            if path.fraction < 1.0 and allow_partial and path.segment_ends:
                path = _cut_at_last_pose(path)
            elif path.fraction < 1.0:
                raise PlanFailed(
                    f"cartesian path achieved only {path.fraction:.0%} of the line"
                    + (f" ({path.stop_reason})" if path.stop_reason else "")
                )
            if tool_speed > 0.0:
                trajectory = self._timed_at_speed(path, tool_speed)
            else:
                trajectory = self._timed(path.waypoints)
            timings["timing_s"] += time.perf_counter() - t1
            if trajectory is not None:
                return path, trajectory, timings
            # A contact between the planner's coarser checks: plan again (RRT draws a new tree).
            last_error = f"{path.planner} path failed dense re-validation"
        raise PlanFailed(last_error)

    def _timed_at_speed(self, path: PlannedPath, tool_speed: float) -> TimedTrajectory | None:
        """The Cartesian path timed for a constant tool speed, densely validated, or None.

        No stop-at-waypoints fallback: stopping every 2 cm is no constant-speed sweep, so a
        timing that fails validation fails the plan (the caller then splits the motion).
        """
        assert isinstance(self.smooth, TimeOptimalParameterization)
        limits = (self.arm.velocity_limit, self.arm.acceleration_limit)
        try:
            trajectory = self.smooth.parameterize(
                path.waypoints, path_param=path.path_param, max_path_speed=tool_speed
            )
        except (RuntimeError, ValueError):
            return None
        if limit_ratio(trajectory, *limits) > 1.0 + 1e-9:
            return None
        resolution = self.config.validation_resolution
        if self.collision.first_invalid(trajectory.positions, resolution) is not None:
            return None
        return trajectory

    def _timed(self, waypoints: FloatArray) -> TimedTrajectory | None:
        """The timed trajectory, densely validated, or None if the path itself is invalid.

        Validation runs on the samples that will be executed, interpolated so no joint moves
        more than ``validation_resolution`` between checked states. The time-optimal samples
        (a spline that cuts corners by a few mrad) are used if they pass and respect the limits;
        otherwise the stop-at-waypoints profile, whose samples lie on the path's segments and
        include every waypoint, so checking them is the dense check of the path itself.
        """
        limits = (self.arm.velocity_limit, self.arm.acceleration_limit)
        resolution = self.config.validation_resolution
        if self.smooth is not None:
            try:
                trajectory: TimedTrajectory | None = self.smooth.parameterize(waypoints)
            except Exception:  # the spline was declared infeasible: use the exact profile
                trajectory = None
            if (
                trajectory is not None
                and limit_ratio(trajectory, *limits) <= 1.0 + 1e-9
                and self.collision.first_invalid(trajectory.positions, resolution) is None
            ):
                return trajectory
        exact = self.trapezoidal.parameterize(waypoints)
        if self.collision.first_invalid(exact.positions, resolution) is not None:
            return None
        return exact
