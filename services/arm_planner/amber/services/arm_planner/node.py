"""``amber service arm_planner``: the arm planner on the bus.

Subscribes ``sim/joint_states`` and ``sim/points``; serves ``arm_planner/srv/ik``,
``arm_planner/srv/plan`` and the ``arm_planner/srv/move`` action. The move action plans from
the measured joints, sends the trajectory to ``sim/cmd/arm_trajectory`` (a query, so the
sim's rejection comes back as an error), and confirms arrival from joint states within the
goal's tolerance, with deadlines in sim time.

Also subscribes ``sim/odom``, ``localization/pose`` and every depth camera's cloud
(``sim/points``, ``sim/points_mast``). The collision world is a persistent ``map``-frame
occupancy octree (:mod:`.occupancy_world`): each camera's newest cloud is integrated
lazily, in the request that needs it (never in a Zenoh callback), at the base's ``odom``
pose and with the joint state nearest the cloud's stamp (so the arm is filtered out where it
was when the cloud was taken); ``map → odom`` from the localisation re-anchors it.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import msgspec
import numpy as np

from amber.common.bus import (
    ActionServer,
    GoalHandle,
    Latest,
    QueryServer,
    call,
    publisher_for,
    subscribe,
)
from amber.common.clock import Rate, SimClock
from amber.common.errors import AmberError, RemoteError, ServiceUnavailable, TimeoutExpired
from amber.common.geometry import SE2, matrix_to_pose, pose_to_matrix
from amber.common.history import StampedHistory
from amber.common.messages.actions import Progress
from amber.common.messages.arm_planner import (
    IkReply,
    IkRequest,
    IkSolutionMsg,
    MoveGoal,
    MoveResult,
    PlanReply,
    PlanRequest,
    ServoGoal,
    ServoResult,
)
from amber.common.messages.core import (
    Ack,
    JointState,
    JointTrajectory,
    JointTrajectoryPoint,
    Odometry,
    PointCloud,
    Pose,
    PoseWithCovariance,
)
from amber.common.node import NodeContext, run_node
from amber.common.pace import PaceHolder
from amber.common.params import add_params_args, params_from_args
from amber.common.robot import ARM_JOINTS, DEPTH_SENSORS, depth_sensor_transform
from amber.common.topics import topic
from amber.services.arm_planner.core import (
    TIME_PARAMETERIZATIONS,
    ArmPlanner,
    ArmPlannerConfig,
    PlanResult,
)
from amber.services.arm_planner.errors import ExecutionFailed, InvalidRequest, TrackingError
from amber.services.arm_planner.lookahead import (
    PlanCache,
    Prepared,
    bridge_start,
    goal_key,
    lead_s,
    successors,
)
from amber.services.arm_planner.servo import (
    ArmServo,
    relative_target,
    servo_trajectory,
)
from amber.services.arm_planner.servo_path import ServoPath
from amber.services.arm_planner.timing import TimedTrajectory, limit_ratio

SERVICE = "arm_planner"
ACCEPTED_FRAMES = ("", "base_link")


def trajectory_message(trajectory: TimedTrajectory, stamp: float = 0.0) -> JointTrajectory:
    """A ``JointTrajectory`` of the samples (``stamp`` 0: start on receipt)."""
    points = [
        JointTrajectoryPoint(
            positions=[float(x) for x in trajectory.positions[i]],
            velocities=[float(x) for x in trajectory.velocities[i]],
            accelerations=[float(x) for x in trajectory.accelerations[i]],
            time_from_start=float(trajectory.times[i]),
        )
        for i in range(len(trajectory.times))
    ]
    return JointTrajectory(
        stamp=stamp, frame_id="base_link", joint_names=list(ARM_JOINTS), points=points
    )


def arm_positions(message: JointState) -> np.ndarray:
    """The UR5's six joint positions of ``message`` in :data:`ARM_JOINTS` order, rad."""
    index = {name: i for i, name in enumerate(message.name)}
    return np.array([message.position[index[joint]] for joint in ARM_JOINTS])


def _pose_goal(frame_id: str, pose: Pose | None) -> np.ndarray | None:
    if pose is None:
        return None
    if frame_id not in ACCEPTED_FRAMES:
        raise InvalidRequest(f"poses must be in base_link, got frame {frame_id!r}")
    return pose_to_matrix(pose)


def _joints(values: list[float], what: str) -> np.ndarray | None:
    if not values:
        return None
    if len(values) != len(ARM_JOINTS):
        raise InvalidRequest(f"{what} needs {len(ARM_JOINTS)} joint values, got {len(values)}")
    return np.array(values, dtype=np.float64)


JOINT_HISTORY = 400
"""Joint states kept to find the arm's pose when a cloud was taken (8 s at 50 Hz)."""
RETREAT_MAX_OFF_PATH_RAD = 0.05
"""A retreat starts only this close (largest joint offset, rad) to the last path: the
arm halts within a few mrad of where the stop fired."""
RETREAT_MAX_BASE_MOTION_M = 0.01
"""A retreat runs only if the base moved at most this far (``odom``, m) since the last
trajectory was sent: the path was traversed where the base stood then."""
RETREAT_MAX_BASE_TURN_RAD = 0.01
"""Likewise for the base's heading, rad."""
ODOM_HISTORY = 1000
"""Odometry poses kept to find the base's pose when a cloud was taken (20 s at 50 Hz)."""


@dataclass
class _LookaheadJob:
    """The look-ahead of one executing move: refresh the world shortly before ``end``
    (sim s) and plan ``goals`` from ``end_q`` (the trajectory's planned final joints)."""

    generation: int
    end: float
    end_q: np.ndarray
    goals: list[msgspec.Struct]
    sent_sim: float
    sent_wall: float


class ArmPlannerNode:
    """Wiring between the bus and :class:`ArmPlanner`."""

    def __init__(self, ctx: NodeContext, planner: ArmPlanner) -> None:
        self.ctx = ctx
        self.planner = planner
        self.history: StampedHistory[np.ndarray] = StampedHistory(capacity=JOINT_HISTORY)
        self.odom: StampedHistory[SE2] = StampedHistory(capacity=ODOM_HISTORY)
        self.joint_states: Latest[JointState] = Latest()
        self._last_sent: TimedTrajectory | None = None
        self._last_sent_base: SE2 | None = None  # the base's odom pose when it was sent
        self.clouds: dict[str, Latest[PointCloud]] = {m.frame: Latest() for m in DEPTH_SENSORS}
        self._clouds_used = dict.fromkeys(self.clouds, 0)
        self._map_from_odom: SE2 | None = None
        self._map_from_odom_stamp = -1.0
        self._base_twist = (0.0, 0.0)
        self._map_lock = threading.Lock()
        self._odom_epoch: int | None = None
        # Sim time the current odometry epoch began (clouds older than it were placed in
        # the previous odom frame) and whether the octree still holds that frame.
        self._odom_epoch_start = -math.inf
        self._odom_frame_changed = False
        self.trajectory_pub = publisher_for(
            ctx.session, ctx.keys.robot, topic("sim/cmd/arm_trajectory")
        )
        self.pace_pub = publisher_for(ctx.session, ctx.keys.robot, topic("sim/cmd/pace"))
        # Look-ahead (:mod:`.lookahead`): the executing move's job, the move counter that
        # supersedes it, the world refreshed for the next request (base odom pose, sim s).
        self.cache = PlanCache(planner.config.lookahead)
        self._generation = 0
        self._job: _LookaheadJob | None = None
        self._job_cond = threading.Condition()
        self._prefetched: tuple[SE2, float] | None = None
        self._pending_key = b""  # the plan-shaping fields of the move waiting to be planned
        self._work_wall_s = 0.0  # wall s of the last refresh + plan (the look-ahead's lead)
        self.clock, self._clock_sub = SimClock.attach(ctx.session, ctx.keys)
        self.pace = PaceHolder(self.pace_pub.put, "arm_planner", self.clock.now)
        self._subs = [
            subscribe(ctx.session, ctx.keys.sim_joint_states, JointState, self._on_joints),
            subscribe(ctx.session, ctx.keys.sim_odom, Odometry, self._on_odom),
            subscribe(
                ctx.session, ctx.keys.localization_pose, PoseWithCovariance, self._on_localised
            ),
            *(
                subscribe(ctx.session, ctx.keys.sim_points_of(frame), PointCloud, self._on_points)
                for frame in self.clouds
            ),
        ]

    def _on_joints(self, message: JointState) -> None:
        self.ctx.health.meter("joint_states").tick()
        self.planner.update_joints(list(message.name), list(message.position), message.stamp)
        if set(ARM_JOINTS) <= set(message.name):
            self.history.add(message.stamp, arm_positions(message))
        self.joint_states(message)

    def _on_points(self, message: PointCloud) -> None:
        latest = self.clouds.get(message.frame_id)
        if latest is None:
            return
        self.ctx.health.meter("points").tick()
        latest(message)

    def _on_odom(self, message: Odometry) -> None:
        if self._odom_epoch is not None and message.epoch != self._odom_epoch:
            # The driver restarted and its odom frame with it: the old frame's poses, the
            # map → odom built on them and the octree (kept in odom) mean nothing in the
            # new one. The octree is cleared at the next refresh (this callback must not
            # wait for a plan holding the planner's lock).
            self.ctx.log.warning(
                "odometry epoch %d -> %d: the driver restarted; the collision world starts over",
                self._odom_epoch,
                message.epoch,
            )
            self.odom.clear()
            with self._map_lock:
                self._map_from_odom = None
            self._odom_epoch_start = message.stamp
            self._odom_frame_changed = True
        self._odom_epoch = message.epoch
        self.odom.add(message.stamp, SE2.from_pose(message.pose.pose))
        self._base_twist = (message.twist.twist.linear.x, message.twist.twist.angular.z)

    def _on_localised(self, message: PoseWithCovariance) -> None:
        if message.stamp < self._odom_epoch_start:
            return  # localised against the previous odom frame
        # map → odom = (map → base) ∘ (odom → base)⁻¹ at the localisation's stamp.
        odom = self.odom.nearest(message.stamp)
        if odom is not None:
            with self._map_lock:
                self._map_from_odom = SE2.from_pose(message.pose.pose) * odom.inverse()
                self._map_from_odom_stamp = message.stamp

    def base_in_map(self) -> tuple[SE2, float, float] | None:
        """The localised base pose brought forward with the newest odometry (the 50 Hz pose
        the servo compensates with): (pose, its stamp = the odometry's, the localisation's
        stamp), or None before the first localised pose."""
        with self._map_lock:
            correction, stamp = self._map_from_odom, self._map_from_odom_stamp
        newest = self.odom.newest()
        if correction is None or newest is None:
            return None
        return correction * newest[1], newest[0], stamp

    def refresh_environment(self, *, clear_body: bool = True, reuse: bool = False) -> None:
        """Integrate each camera's newest cloud (if new) and rebuild the collision cells.

        The localisation's newest ``map → odom`` re-anchors the ``odom``-frame octree in
        ``map`` first (no re-insertion: a correction costs nothing). ``clear_body``: see
        :meth:`ArmPlanner.refresh_world`. ``reuse``: if the look-ahead refreshed the world
        for this request (:meth:`_prefetch_fresh`), integrate no newer cloud (only the
        arm's own body is marked where it now stands).

        Holds the planner's lock throughout: a look-ahead refreshing meanwhile finishes
        first, and this one then sees what it did."""
        with self.planner.lock:
            if reuse and self._prefetch_fresh():
                newest = self.odom.newest()
                if newest is not None:
                    self.planner.refresh_world(newest[1], clear_body=clear_body)
                return
            if self._odom_frame_changed:
                self._odom_frame_changed = False
                with self.planner.lock:
                    self.planner.world.clear()
            with self._map_lock:
                correction = self._map_from_odom
            if correction is not None:
                base = self.odom.newest()
                self.planner.set_map_from_odom(correction, None if base is None else base[1])
            for frame, latest in self.clouds.items():
                count = latest.count
                cloud = latest.get()
                if cloud is None or count == self._clouds_used[frame]:
                    continue
                if cloud.stamp < self._odom_epoch_start:
                    self._clouds_used[frame] = count  # taken in the previous odom frame
                    continue
                odom = self.odom.nearest(cloud.stamp)
                if odom is None:
                    continue
                xyz = np.frombuffer(cloud.data, dtype="<f4").reshape(-1, 3).astype(np.float64)
                q = self.history.nearest(cloud.stamp)
                self.planner.add_cloud(xyz, depth_sensor_transform(frame), odom, cloud.stamp, q)
                self._clouds_used[frame] = count
            newest = self.odom.newest()
            if newest is not None:
                self.planner.refresh_world(newest[1], clear_body=clear_body)
                self.ctx.log.debug("occupancy: %s", self.planner.world.stats)

    # -- services ---------------------------------------------------------------------

    def on_ik(self, request: IkRequest) -> IkReply:
        """``srv/ik``."""
        target = _pose_goal(request.frame_id, request.pose)
        assert target is not None
        self.refresh_environment(reuse=True)
        seed = _joints(request.seed, "seed")
        solutions = self.planner.solve_ik(
            target, seed, mode=request.mode, max_solutions=request.max_solutions
        )
        return IkReply(
            joint_names=list(ARM_JOINTS),
            solutions=[
                IkSolutionMsg(
                    positions=[float(x) for x in s.q],
                    position_error=s.position_error,
                    angle_error=s.angle_error,
                    distance=s.distance,
                )
                for s in solutions
            ],
        )

    def _prefetch_fresh(self) -> bool:
        """Whether the look-ahead refreshed the world for the next request: since the last
        trajectory was sent, within ``max_world_age_s`` sim s, the base not moved since."""
        prefetched = self._prefetched
        newest = self.odom.newest()
        if prefetched is None or newest is None:
            return False
        pose, stamp = prefetched
        moved = pose.inverse() * newest[1]
        return (
            self.clock.now() - stamp <= self.planner.config.lookahead.max_world_age_s
            and math.hypot(moved.x, moved.y) <= RETREAT_MAX_BASE_MOTION_M
            and abs(moved.yaw) <= RETREAT_MAX_BASE_TURN_RAD
        )

    def _plan(
        self, request: PlanRequest | MoveGoal, start: np.ndarray | None, *, refresh: bool = True
    ) -> PlanResult:
        began = time.perf_counter()
        if refresh:
            self.refresh_environment()
        refreshed = time.perf_counter()
        via = [_pose_goal(request.frame_id, p) for p in request.via_poses]
        result = self.planner.plan(
            goal_q=_joints(request.goal_joints, "goal_joints"),
            goal_pose=_pose_goal(request.frame_id, request.goal_pose),
            start=start,
            planner=request.planner,
            mode=request.mode,
            via_poses=[v for v in via if v is not None],
            tool_speed=request.tool_speed,
            allow_partial=request.allow_partial,
        )
        result.timings["refresh_s"] = refreshed - began
        return result

    def _prepared_plan(self, goal: MoveGoal, start: np.ndarray, fresh: bool) -> PlanResult | None:
        """The look-ahead's plan for ``goal`` from the measured ``start``, bridged from
        there onto its planned start (:func:`.lookahead.bridge_start`), or None.

        In the world it was checked in (``fresh``: the look-ahead's, and
        :meth:`PlanCache.same_world`) only the bridge is checked; otherwise the world is
        refreshed as for any request and the whole trajectory checked in it."""
        prepared = self.cache.take(goal, start)
        newest = self.odom.newest()
        if prepared is None or newest is None:
            return None
        result = prepared.result
        assert isinstance(result, PlanResult)
        arm, cfg = self.planner.arm, self.planner.config
        trajectory, bridge = bridge_start(
            result.trajectory, start, cfg.sample_dt, arm.velocity_limit, arm.acceleration_limit
        )
        world = (self.planner.world.obstacle_version, newest[1].as_tuple())
        if fresh and self.cache.same_world(prepared.world, world):
            checked = trajectory.positions[: bridge + 1] if bridge else trajectory.positions[:1]
        else:
            self.refresh_environment(reuse=fresh)
            checked = trajectory.positions
            result.timings = {**result.timings, "rechecked": 1.0}
        if self.planner.collision.first_invalid(checked, cfg.validation_resolution) is not None:
            self.cache.last_miss = "the plan made ahead is in collision in the world now"
            return None
        result.trajectory = trajectory
        result.timings = {**result.timings, "prepared": 1.0}
        return result

    def _schedule_lookahead(
        self, goal: MoveGoal, result: PlanResult, generation: int, sent_at: float
    ) -> None:
        """Hand the executing move's successors (:func:`.lookahead.successors`) to the
        look-ahead worker."""
        if not self.planner.config.lookahead.enabled:
            return
        goals = successors(
            goal,
            cut=bool(result.path.details.get("cut")),
            reached=result.poses_reached,
            resumable=list(goal.resumable),
        )
        if not goals:
            return
        job = _LookaheadJob(
            generation=generation,
            end=sent_at + result.trajectory.duration,
            end_q=result.trajectory.positions[-1].copy(),
            goals=goals,
            sent_sim=sent_at,
            sent_wall=time.monotonic(),
        )
        with self._job_cond:
            self._job = job
            self._job_cond.notify_all()

    def _superseded(self, job: _LookaheadJob) -> bool:
        return job.generation != self._generation or self.ctx.stop.is_set()

    def lookahead_loop(self) -> None:
        """The look-ahead worker (a thread): for each executing move's job, wait until its
        trajectory is ``lead`` sim s from its end (:func:`.lookahead.lead_s`, the lead
        measured from this worker's last run and the real-time factor since the move was
        sent), refresh the world and plan the job's goals into the cache."""
        cfg = self.planner.config.lookahead
        while not self.ctx.stop.is_set():
            with self._job_cond:
                if self._job is None:
                    self._job_cond.wait(0.5)
                job = self._job
                self._job = None
            if job is None:
                continue
            while not self._superseded(job):
                now, wall = self.clock.now(), time.monotonic()
                rate = (now - job.sent_sim) / max(wall - job.sent_wall, 1e-3)
                if now >= job.end - lead_s(cfg, self._work_wall_s, rate):
                    break
                with self._job_cond:
                    self._job_cond.wait(0.02)
            if self._superseded(job):
                continue
            began = time.perf_counter()
            self.ctx.log.debug(
                "look-ahead: %d goal(s), %.2f sim s before the end",
                len(job.goals),
                job.end - self.clock.now(),
            )
            with self.planner.lock:
                if self._superseded(job):
                    continue
                self.refresh_environment()
                newest = self.odom.newest()
                if newest is not None:
                    self._prefetched = (newest[1], self.clock.now())
                for next_goal in job.goals:
                    # A request that came meanwhile waits for this lock: plan on only if
                    # it is for this goal (it then takes this plan instead of its own).
                    if self._superseded(job) and goal_key(next_goal) != self._pending_key:
                        break
                    try:
                        planned = self._plan(next_goal, job.end_q, refresh=False)  # type: ignore[arg-type]
                    except AmberError as exc:  # the request will plan (and fail) itself
                        self.ctx.log.debug("look-ahead: %s", exc)
                        continue
                    self.cache.add(
                        Prepared(goal_key(next_goal), job.end_q, self.planner.world_key(), planned)
                    )
            self._work_wall_s = time.perf_counter() - began

    def on_plan(self, request: PlanRequest) -> PlanReply:
        """``srv/plan``."""
        result = self._plan(request, _joints(request.start, "start"))
        return self._reply(result)

    @staticmethod
    def _reply(result: PlanResult) -> PlanReply:
        waypoints = result.path.waypoints
        return PlanReply(
            trajectory=trajectory_message(result.trajectory),
            planner=result.path.planner,
            fraction=result.path.fraction,
            path_length=result.path.length,
            straight_length=float(np.linalg.norm(waypoints[-1] - waypoints[0])),
            planning_time_s=result.timings["total_s"],
            duration_s=result.trajectory.duration,
        )

    def validate_move(self, goal: MoveGoal) -> None:
        """Reject malformed goals at once (before a goal id is handed out)."""
        if goal.planner == "retreat":
            if goal.goal_joints or goal.goal_pose is not None:
                raise InvalidRequest("a retreat takes no goal: it goes back along the last path")
            return
        if (not goal.goal_joints) == (goal.goal_pose is None):
            raise InvalidRequest("give exactly one of goal_joints or goal_pose")
        _joints(goal.goal_joints, "goal_joints")
        _pose_goal(goal.frame_id, goal.goal_pose)
        if (goal.via_poses or goal.tool_speed > 0.0) and goal.planner != "cartesian":
            raise InvalidRequest("via poses and a tool speed need the cartesian planner")

    def execute_move(
        self, handle: GoalHandle, feedback: Callable[[msgspec.Struct], None]
    ) -> MoveResult:
        """``srv/move``: plan from the measured joints, execute, confirm arrival."""
        goal: MoveGoal = handle.goal
        accepted_sim, accepted_wall = self.clock.now(), time.perf_counter()
        with self._job_cond:  # a look-ahead not yet started is for a move now replaced
            self._generation += 1
            generation = self._generation
            self._pending_key = goal_key(goal)
            self._job_cond.notify_all()
        # The mission stands waiting for this plan: hold the sim's pace while it is made.
        with self.pace.hold():
            trajectory, result, planner_name, lookahead = self._plan_and_send(handle, feedback)
        target = trajectory.positions[-1]
        self._prefetched = None  # the arm moves: the next request sees what it uncovers
        if result is not None:
            self._last_sent = trajectory
            newest = self.odom.newest()
            self._last_sent_base = newest[1] if newest is not None else None
        sent_at = self.clock.now()
        duration = trajectory.duration
        timings = result.timings if result is not None else {}
        self.ctx.log.info(
            "move %s (%d via)%s: %.2f sim s to send (wall %.3f s: refresh %.3f, plan %.3f, "
            "timing %.3f), %.2f s trajectory",
            planner_name,
            len(goal.via_poses),
            lookahead,
            sent_at - accepted_sim,
            time.perf_counter() - accepted_wall,
            timings.get("refresh_s", 0.0),
            timings.get("plan_s", 0.0),
            timings.get("timing_s", 0.0),
            duration,
        )
        if result is not None:
            self._schedule_lookahead(goal, result, generation, sent_at)
        state: dict[str, float] = {"error": float("inf"), "stamp": 0.0}

        def arrived() -> bool:
            if handle.cancel_requested.is_set():
                return True
            message = self.joint_states.get()
            if message is None or message.stamp < sent_at + duration:
                return False
            q = arm_positions(message)
            state["error"] = float(np.max(np.abs(q - target)))
            state["stamp"] = message.stamp
            return state["error"] <= goal.position_tolerance

        try:
            self.clock.wait_for(
                arrived,
                sim_timeout=duration + goal.settle_timeout_s,
                wall_timeout=max(60.0, 10 * duration),
            )
        except TimeoutExpired as exc:
            raise ExecutionFailed(
                f"arm did not arrive within {goal.position_tolerance} rad "
                f"(last error {state['error']:.4f} rad) by {goal.settle_timeout_s} s after the trajectory end"
            ) from exc
        if handle.cancel_requested.is_set():
            self._hold()
            raise AmberError("move canceled", code="canceled")
        message = self.joint_states.get()
        assert message is not None
        q = arm_positions(message)
        feedback(
            Progress(
                goal_id=handle.goal_id,
                stamp=max(0.0, message.stamp),
                fraction=1.0,
                detail="arrived",
            )
        )
        return MoveResult(
            positions=[float(x) for x in q],
            joint_error=state["error"],
            stamp=message.stamp,
            planner=planner_name,
            duration_s=duration,
            detector_pose=matrix_to_pose(self.planner.arm.frame_pose(q)),
            started=max(0.0, sent_at),
            poses_reached=result.poses_reached if result is not None else 0,
            stop_reason=(
                result.path.stop_reason[:4000]
                if result is not None and result.path.details.get("cut")
                else ""
            ),
            planned_ahead=bool(result is not None and result.timings.get("prepared")),
        )

    # -- servo ------------------------------------------------------------------------

    def _plan_and_send(
        self, handle: GoalHandle, feedback: Callable[[msgspec.Struct], None]
    ) -> tuple[TimedTrajectory, PlanResult | None, str, str]:
        """Plan ``handle``'s move from the measured joints and hand it to the sim: the
        trajectory, the plan (None for a retreat), the planner's name, the look-ahead note."""
        goal: MoveGoal = handle.goal
        try:
            self.joint_states.wait(timeout=10.0)
        except ServiceUnavailable as exc:
            raise ExecutionFailed("no joint states from the sim") from exc
        latest = self.joint_states.get()
        assert latest is not None
        start = arm_positions(latest)
        result: PlanResult | None = None
        lookahead = ""
        if goal.planner == "retreat":
            trajectory = self._retreat(start)
            planner_name = "retreat"
        else:
            began = time.perf_counter()
            refreshed = 0.0
            with self.planner.lock:  # after a look-ahead still at work (it may be this plan)
                fresh = self._prefetch_fresh()
                result = self._prepared_plan(goal, start, fresh)
                self.cache.clear()
                if result is None:
                    lookahead = f" (not planned ahead: {self.cache.last_miss})"
                    self.refresh_environment(reuse=True)
                    refreshed = time.perf_counter() - began
                    result = self._plan(goal, start, refresh=False)
                    self._work_wall_s = time.perf_counter() - began
                else:
                    rechecked = result.timings.get("rechecked")
                    lookahead = " planned ahead" + (", re-checked" if rechecked else "")
            result.timings["refresh_s"] = refreshed
            trajectory = result.trajectory
            planner_name = result.path.planner
        feedback(
            Progress(
                goal_id=handle.goal_id,
                stamp=max(0.0, self.clock.now()),
                fraction=0.0,
                detail=f"planned ({planner_name})",
            )
        )
        try:
            ack = call(
                self.ctx.session,
                self.ctx.keys.sim_cmd_arm_trajectory,
                trajectory_message(trajectory),
                Ack,
                timeout=5.0,
            )
        except RemoteError as exc:
            raise ExecutionFailed(
                f"sim rejected the trajectory: {exc.code}: {exc.message}"
            ) from exc
        except ServiceUnavailable as exc:
            raise ExecutionFailed("sim did not answer the trajectory command") from exc
        if not ack.ok:
            raise ExecutionFailed(f"sim refused the trajectory: {ack.detail}")
        return trajectory, result, planner_name, lookahead

    def validate_servo(self, goal: ServoGoal) -> None:
        """Reject a servo goal at once if it cannot run."""
        if goal.frame_id == "map" and self.base_in_map() is None:
            raise InvalidRequest("no localised pose yet: a map-frame servo target needs one")

    def execute_servo(
        self, handle: GoalHandle, feedback: Callable[[msgspec.Struct], None]
    ) -> ServoResult:
        """``srv/servo``: the detector follows the goal's moving target (:mod:`.servo`)."""
        goal: ServoGoal = handle.goal
        config = self.planner.config.servo
        try:
            self.joint_states.wait(timeout=10.0)
        except ServiceUnavailable as exc:
            raise ExecutionFailed("no joint states from the sim") from exc
        path = ServoPath([pose_to_matrix(p) for p in goal.poses], goal.speed)
        servo = ArmServo(self.planner.arm, self.planner.collision, config)
        self.refresh_environment()
        now = self.clock.now()
        started = goal.start_time if goal.start_time > now else now
        anchor = np.array(goal.anchor, dtype=np.float64) if len(goal.anchor) == 3 else None
        if anchor is not None and goal.frame_id != "map":
            raise InvalidRequest("an anchored servo target needs frame_id 'map'")
        end = np.inf if anchor is not None else started + path.duration + goal.hold_s
        rate = Rate(self.clock, config.rate_hz)
        halts: dict[str, int] = {}
        errors: list[float] = []
        steps = 0
        next_refresh = now + config.world_refresh_s
        next_feedback = now
        q = self.planner.current()
        try:
            while True:
                if handle.cancel_requested.is_set() or self.ctx.stop.is_set():
                    raise AmberError("servo canceled", code="canceled")
                try:
                    now = rate.sleep(wall_timeout=2.0)
                except TimeoutExpired:
                    now = self.clock.now()  # sim stalled: the stale rule halts the arm
                if now >= end:
                    break
                message = self.joint_states.get()
                assert message is not None
                q = arm_positions(message)
                target_pose, target_velocity = path.at(now - started)
                pose_stamp = now
                if goal.frame_id == "map":
                    located = self.base_in_map()
                    if located is None:
                        pose_stamp = -np.inf
                        target, twist = target_pose, np.zeros(6)
                    else:
                        base, pose_stamp, localised = located
                        if now - localised > config.correction_timeout_s:
                            pose_stamp = min(pose_stamp, localised)
                        linear, angular = self._base_twist
                        if anchor is not None:
                            point, velocity = _anchor_in_map(anchor, base, linear, angular)
                            target_pose, target_velocity, progress = path.nearest(point, velocity)
                            if (
                                progress >= path.length - config.anchor_end_tolerance
                                and end == np.inf
                            ):
                                end = now + goal.hold_s
                        target, twist = relative_target(
                            target_pose, target_velocity, base, linear, angular
                        )
                else:
                    target, twist = target_pose, target_velocity
                if goal.timeout > 0.0 and now - started > goal.timeout:
                    raise ExecutionFailed(f"servo goal not done within {goal.timeout:.1f} sim s")
                if now >= next_refresh:
                    # The cameras' new clouds and the cells around the arm at the base's
                    # new pose; no clearing of the arm's body (it would clear the wall's
                    # cells a few centimetres away).
                    self.refresh_environment(clear_body=False)
                    next_refresh = now + config.world_refresh_s
                with self.planner.lock:
                    command = servo.step(
                        q, target, twist, now=now, pose_stamp=pose_stamp, joint_stamp=message.stamp
                    )
                steps += 1
                if command.halted:
                    halts[command.status] = halts.get(command.status, 0) + 1
                elif now - started >= goal.settle_s:
                    errors.append(command.position_error)
                    if command.position_error > goal.max_error:
                        raise TrackingError(
                            f"tracking error {command.position_error:.3f} m exceeds "
                            f"{goal.max_error:.3f} m ({command.status})"
                        )
                self.trajectory_pub.put(servo_trajectory(q, command, config, self.planner.arm))
                if now >= next_feedback:
                    next_feedback = now + 0.5
                    feedback(
                        Progress(
                            goal_id=handle.goal_id,
                            stamp=max(0.0, now),
                            fraction=float(
                                np.clip((now - started) / max(end - started, 1e-9), 0, 1)
                            ),
                            detail=command.status,
                            values={
                                "position_error": float(np.nan_to_num(command.position_error)),
                                "manipulability": float(np.nan_to_num(command.manipulability)),
                                "scale": command.scale,
                            },
                        )
                    )
        finally:
            self._hold()
        return ServoResult(
            stamp=max(0.0, now),
            started=max(0.0, started),
            steps=steps,
            halts=halts,
            max_error=float(max(errors)) if errors else 0.0,
            p95_error=float(np.percentile(errors, 95)) if errors else 0.0,
            positions=[float(x) for x in q],
        )

    def _retreat(self, q_now: np.ndarray) -> TimedTrajectory:
        """Back along the last executed trajectory from where it got to, to its start.

        Not checked against the collision world: after a protective stop the arm stands
        where that world was wrong, and every state of this path was just traversed in the
        real world (to within the stop's few millimetres).
        """
        last = self._last_sent
        if last is None:
            raise ExecutionFailed("nothing to retreat along: no trajectory was executed yet")
        newest = self.odom.newest()
        then = self._last_sent_base
        if newest is not None and then is not None:
            # The path was traversed where the base stood then: after a drive (a stop that
            # fired while the base moved) it runs through space nobody checked, such as the
            # wall the base now stands beside.
            moved = then.inverse() * newest[1]
            shift, turn = math.hypot(moved.x, moved.y), abs(moved.yaw)
            if shift > RETREAT_MAX_BASE_MOTION_M or turn > RETREAT_MAX_BASE_TURN_RAD:
                self._last_sent = None
                raise ExecutionFailed(
                    f"the base moved {shift:.2f} m / {turn:.2f} rad since the last trajectory: "
                    "no retreat along it"
                )
        positions = np.asarray(last.positions, dtype=np.float64)
        offsets = np.max(np.abs(positions - q_now), axis=1)
        reached = int(np.argmin(offsets))
        if offsets[reached] > RETREAT_MAX_OFF_PATH_RAD:
            # Not where the last trajectory took it (someone else moved the arm): the path
            # says nothing about the space between here and there.
            raise ExecutionFailed(
                f"the arm is {offsets[reached]:.2f} rad off its last path: no retreat along it"
            )
        # The arm halted between two samples. If the nearest lies ahead of it (not yet
        # reached), going there first and then back reverses the path at a knot of the
        # spline the time parameterisation fits, which overshoots further ahead: into
        # what stopped the arm (3.8 mm deeper into the pane in the protective-stop test).
        if reached > 0:
            step = positions[reached] - positions[reached - 1]
            if float(np.dot(q_now - positions[reached], step)) < 0.0:
                reached -= 1
        # Every executed sample, reversed: a subsampled path would cut the chords of the
        # curve the arm actually traversed, through space nobody checked.
        back = positions[reached::-1]
        waypoints = np.vstack([q_now, back])
        keep = np.r_[True, np.max(np.abs(np.diff(waypoints, axis=0)), axis=1) > 1e-6]
        waypoints = waypoints[keep]
        if len(waypoints) < 2:
            waypoints = np.vstack([q_now, q_now + 1e-4])
        self._last_sent = None
        smooth = self.planner.smooth
        if smooth is not None:
            try:
                timed = smooth.parameterize(waypoints)
            except Exception:  # declared infeasible: the exact stop-at-waypoints profile
                timed = None
            if (
                timed is not None
                and limit_ratio(
                    timed, self.planner.arm.velocity_limit, self.planner.arm.acceleration_limit
                )
                <= 1.0 + 1e-9
            ):
                return timed
        return self.planner.trapezoidal.parameterize(waypoints)

    def _hold(self) -> None:
        """Stop the arm where it is (a one-point trajectory at the measured joints)."""
        message = self.joint_states.get()
        if message is None:
            return
        hold = JointTrajectory(
            joint_names=list(ARM_JOINTS),
            points=[
                JointTrajectoryPoint(
                    positions=[float(p) for p in arm_positions(message)],
                    time_from_start=0.0,
                )
            ],
        )
        try:
            call(self.ctx.session, self.ctx.keys.sim_cmd_arm_trajectory, hold, Ack, timeout=2.0)
        except AmberError as exc:
            self.ctx.log.warning("could not stop the arm: %s", exc)


def _anchor_in_map(
    anchor: np.ndarray, base: SE2, linear: float, angular: float
) -> tuple[np.ndarray, np.ndarray]:
    """A ``base_link`` point in ``map`` and its velocity (m, m/s) with the base moving at
    ``linear`` (along its heading) and ``angular`` (rad/s)."""
    c, s = np.cos(base.yaw), np.sin(base.yaw)
    r = np.array([c * anchor[0] - s * anchor[1], s * anchor[0] + c * anchor[1], 0.0])
    point = np.array([base.x, base.y, 0.0]) + r + np.array([0.0, 0.0, anchor[2]])
    velocity = np.array([c * linear, s * linear, 0.0]) + np.cross([0.0, 0.0, angular], r)
    return point, velocity


def add_args(parser: argparse.ArgumentParser) -> None:
    """Planner options."""
    add_params_args(parser, SERVICE)
    parser.add_argument(
        "--voxel-size",
        type=float,
        help="octree leaf size of the depth environment, m (params: voxel_size)",
    )
    parser.add_argument(
        "--time-parameterization",
        choices=TIME_PARAMETERIZATIONS.names(),
        help=f"time parameterisation plugin: {TIME_PARAMETERIZATIONS.describe()} "
        "(params: time_parameterization)",
    )
    parser.add_argument(
        "--rrt-check-budget",
        type=int,
        help="RRT-Connect budget per attempt, state validity checks (params: rrt_check_budget)",
    )
    parser.add_argument(
        "--unknown-space",
        choices=("occupied", "free"),
        help="never-observed space near the arm: an obstacle (default) or free "
        "(params: occupancy.unknown_is_occupied)",
    )


def body(ctx: NodeContext) -> None:
    """Build the planner, serve until stopped."""
    config = params_from_args(
        ctx.args,
        SERVICE,
        ArmPlannerConfig,
        {
            "voxel_size": ctx.args.voxel_size,
            "time_parameterization": ctx.args.time_parameterization,
            "rrt_check_budget": ctx.args.rrt_check_budget,
            "occupancy.resolution": ctx.args.voxel_size,
            "occupancy.unknown_is_occupied": None
            if ctx.args.unknown_space is None
            else ctx.args.unknown_space == "occupied",
        },
    )
    planner = ArmPlanner(config)
    if planner.smooth is not None:  # pay the imports now, not in the first request
        planner.smooth.parameterize(np.array([planner.arm.home, planner.arm.home + 0.1]))
    node = ArmPlannerNode(ctx, planner)
    worker = threading.Thread(target=node.lookahead_loop, name="lookahead", daemon=True)
    worker.start()
    keys = ctx.keys
    servers = [
        QueryServer(ctx.session, keys.arm_planner_srv_ik, IkRequest, node.on_ik),
        QueryServer(ctx.session, keys.arm_planner_srv_plan, PlanRequest, node.on_plan),
    ]
    action = ActionServer(
        ctx.session,
        keys.arm_planner_move,
        MoveGoal,
        Progress,
        node.execute_move,
        node.validate_move,
    )
    servo_action = ActionServer(
        ctx.session,
        keys.arm_planner_servo,
        ServoGoal,
        Progress,
        node.execute_servo,
        node.validate_servo,
    )
    ctx.health.state = "ok"
    ctx.log.info("arm planner ready")
    while not ctx.stop.wait(0.5):
        ctx.health.sim_time = max(0.0, node.clock.now())
    del servers, action, servo_action


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``amber service arm_planner``."""
    return run_node(SERVICE, argv, body, add_args=add_args, description=__doc__ or "")
