"""``amber service scan_mission``: the mission sequencer on the bus.

Serves ``scan_mission/srv/{start,status,cancel,resume,list}``, publishes
``scan_mission/state`` (on every change and at 1 Hz) and ``scan_mission/measurements``
(each stored row). The runner's interfaces are adapters over the other services:

* base: ``base_planner/srv/navigate`` action;
* arm: ``arm_planner/srv/move`` action (Cartesian / RRT-Connect to a detector pose; IK
  re-seeding asks ``arm_planner/srv/ik`` for the k-th solution branch and moves there);
* sensors: ``sim/scan``, ``localization/pose`` (history, interpolated at a stamp),
  ``sim/joint_states``, ``sim/radiation`` (consecutive readings summed over the dwell);
* clock: ``sim/clock``;
* map: ``localization/srv/map``.

``sim/ground_truth`` is recorded next to each station's localised pose for the report's
evaluation only; the pipeline never uses it.
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import math
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zenoh

from amber.common.bus import (
    ActionClient,
    Latest,
    QueryServer,
    call,
    publisher_for,
    subscribe,
)
from amber.common.clock import SimClock
from amber.common.errors import AmberError, RemoteError, ServiceUnavailable, TimeoutExpired
from amber.common.geometry import SE2, matrix_to_pose, se2_to_matrix3d
from amber.common.history import StampedHistory, interpolate_array, interpolate_se2
from amber.common.messages.actions import ActionStatus
from amber.common.messages.arm_planner import (
    IkReply,
    IkRequest,
    MoveGoal,
    MoveResult,
    PlanRequest,
    ServoGoal,
    ServoResult,
)
from amber.common.messages.base_planner import (
    FollowGoal,
    FollowResult,
    NavigateGoal,
    NavigateResult,
)
from amber.common.messages.core import (
    ControlReply,
    JointState,
    LaserScan,
    OccupancyGrid,
    Odometry,
    PoseWithCovariance,
    RadiationReading,
    SafetyStatus,
)
from amber.common.messages.mission import (
    ListRequest,
    MissionProgress,
    MissionRef,
    StartRequest,
)
from amber.common.node import NodeContext, run_node
from amber.common.pace import PaceHolder
from amber.common.params import add_params_args, params_from_args
from amber.common.robot import ARM_HOME, ARM_JOINTS
from amber.common.topics import topic
from amber.services.scan_mission.errors import DependencyUnavailable, MissionError, MoveFailed
from amber.services.scan_mission.estimate import (
    SOURCE_ESTIMATORS,
    Estimate,
    Readings,
    SourceEstimator,
)
from amber.services.scan_mission.kinematics import DetectorKinematics
from amber.services.scan_mission.params import ScanMissionParams
from amber.services.scan_mission.runner import MissionRunner, MoveTiming, NextMove, Tolerances
from amber.services.scan_mission.scan_points import Wall
from amber.services.scan_mission.service import MissionService, ServiceConfig
from amber.services.scan_mission.stations import GridMap
from amber.services.scan_mission.store import ResultsStore

FloatArray = np.ndarray

SERVICE = "scan_mission"

#: Sim seconds a stream may lag the clock before it counts as unavailable.
STALE_S = 2.0
#: Wall seconds to wait for a sim-time condition before declaring a dependency absent.
WALL_WAIT_S = 20.0


POSE_HISTORY = 2000
"""Localised poses kept for interpolating at reading stamps (10 min at 3 Hz)."""
STAMP_TOLERANCE_S = 1e-9
"""A stamp this far past the newest pose still reads the newest (float rounding)."""


def pose_history() -> StampedHistory[SE2]:
    """Recent localised poses by stamp (sim s → ``SE2`` in ``map``)."""
    return StampedHistory(interpolate_se2, capacity=POSE_HISTORY)


def pose_at(
    history: StampedHistory[SE2], stamp: float, *, wall_timeout: float = WALL_WAIT_S
) -> SE2:
    """Pose at ``stamp``: waits for a pose at or after it, then interpolates (a stamp
    before the oldest pose reads the oldest).

    Raises:
        DependencyUnavailable: if no pose reaches ``stamp`` in ``wall_timeout``.
    """
    if history.wait_for(stamp - STAMP_TOLERANCE_S, wall_timeout):
        pose = history.at(stamp, before=math.inf, after=STAMP_TOLERANCE_S)
        if pose is not None:
            return pose
    newest = history.newest()
    last = f"{newest[0]:.2f}" if newest is not None else "none"
    raise DependencyUnavailable(f"no localised pose at {stamp:.2f} s (latest: {last})")


class RadiationIntegrator:
    """Sums consecutive detector readings into one reading over a requested dwell."""

    def __init__(self) -> None:
        self._readings: deque[RadiationReading] = deque(maxlen=10_000)
        self._cond = threading.Condition()

    def add(self, reading: RadiationReading) -> None:
        """Feed a ``sim/radiation`` reading."""
        with self._cond:
            if self._readings and reading.stamp < self._readings[-1].stamp:
                self._readings.clear()
            self._readings.append(reading)
            self._cond.notify_all()

    def between(self, start: float, end: float, *, wall_timeout: float) -> list[RadiationReading]:
        """The readings whose integration window lies inside ``[start, end]`` (sim s).

        Waits (up to ``wall_timeout``) until a reading ending at or after ``end`` arrived,
        so none inside the interval is still on its way.

        Raises:
            DependencyUnavailable: if the readings stopped before ``end``.
        """
        with self._cond:
            if not self._cond.wait_for(
                lambda: bool(self._readings) and self._readings[-1].stamp >= end - 1e-6,
                wall_timeout,
            ):
                raise DependencyUnavailable("radiation readings stopped")
            return [
                r
                for r in self._readings
                if r.stamp - r.dwell_s >= start - 1e-6 and r.stamp <= end + 1e-6
            ]

    def integrate(self, start: float, dwell_s: float, *, wall_timeout: float) -> RadiationReading:
        """One reading from the readings that started at or after ``start`` (sim s).

        Counts add up (Poisson sums stay Poisson); the dose rate is the dwell-weighted mean.

        Raises:
            DependencyUnavailable: if the dwell is not covered within ``wall_timeout``.
        """

        def window() -> list[RadiationReading]:
            return [r for r in self._readings if r.stamp - r.dwell_s >= start - 1e-6]

        with self._cond:
            if not self._cond.wait_for(
                lambda: sum(r.dwell_s for r in window()) >= dwell_s - 1e-9, wall_timeout
            ):
                raise DependencyUnavailable("radiation readings stopped")
            chosen: list[RadiationReading] = []
            total = 0.0
            for r in window():
                chosen.append(r)
                total += r.dwell_s
                if total >= dwell_s - 1e-9:
                    break
        dose = sum(r.dose_rate_usv_h * r.dwell_s for r in chosen) / total
        return RadiationReading(
            stamp=chosen[-1].stamp,
            frame_id=chosen[-1].frame_id,
            dose_rate_usv_h=dose,
            counts=sum(r.counts for r in chosen),
            dwell_s=total,
        )


#: Joint states kept for the sweep readings' windows (50 Hz: four sim minutes).
JOINT_HISTORY = 12_000


def joint_history() -> StampedHistory[np.ndarray]:
    """Recent measured UR5 joint positions (``ARM_JOINTS`` order) by stamp, interpolated."""
    return StampedHistory(interpolate_array, capacity=JOINT_HISTORY)


def joints_at(
    history: StampedHistory[np.ndarray], stamp: float, *, wall_timeout: float = WALL_WAIT_S
) -> JointState:
    """Measured arm joints at ``stamp``: waits for a state at or after it, then interpolates.

    Raises:
        DependencyUnavailable: if none reaches ``stamp`` in ``wall_timeout`` or ``stamp`` is
            older than the history.
    """
    if history.wait_for(stamp - STAMP_TOLERANCE_S, wall_timeout):
        q = history.at(stamp, before=0.05, after=STAMP_TOLERANCE_S)
        if q is not None:
            return JointState(stamp=stamp, name=list(ARM_JOINTS), position=[float(v) for v in q])
    raise DependencyUnavailable(f"no joint state at {stamp:.2f} s")


class SafetyTracker:
    """The sim's ``sim/safety`` over one mission, for the report's evaluation block only
    (true-geometry figures: the pipeline never reads them).

    :meth:`begin` takes the counters as a baseline when a mission (or its resume) starts;
    :meth:`evaluation` gives the contacts and stops since then and the smallest arm
    clearance of every ``SafetyStatus`` window since then.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._latest: SafetyStatus | None = None
        self._baseline: SafetyStatus | None = None
        self._min_clearance = math.inf
        self._seen = 0

    def __call__(self, status: SafetyStatus) -> None:
        with self._lock:
            self._latest = status
            if self._baseline is not None:
                self._min_clearance = min(self._min_clearance, status.window_min_arm_clearance_m)
                self._seen += 1

    @property
    def latest(self) -> SafetyStatus | None:
        """The newest status."""
        with self._lock:
            return self._latest

    def begin(self) -> None:
        """Start tracking a mission from now."""
        with self._lock:
            self._baseline = self._latest or SafetyStatus()
            self._min_clearance = math.inf
            self._seen = 0

    def evaluation(self) -> dict[str, object] | None:
        """``arm_contacts``, ``protective_stops``, ``chassis_contacts`` since :meth:`begin`
        and ``min_arm_clearance_m``; None if the sim published no safety status."""
        with self._lock:
            if self._baseline is None or self._latest is None or self._seen == 0:
                return None
            base, now = self._baseline, self._latest
            return {
                "arm_contacts": now.arm_contacts - base.arm_contacts,
                "protective_stops": now.protective_stops - base.protective_stops,
                "chassis_contacts": now.chassis_contacts - base.chassis_contacts,
                "min_arm_clearance_m": self._min_clearance,
                "safety_statuses": self._seen,
            }


class DriveTruth:
    """The TRUE detector positions while driving, for the evaluation block only (the sim's
    ground-truth base pose times the measured joints' forward kinematics; nothing on the
    mission's path reads them). :meth:`add_pass` samples a pass every ``period`` sim s."""

    def __init__(self, kinematics: DetectorKinematics, period: float = 0.1) -> None:
        self._lock = threading.Lock()
        self.kinematics = kinematics
        self.period = period
        self.truth = pose_history()
        self.positions: list[list[float]] = []

    def on_truth(self, message: Odometry) -> None:
        """``sim/ground_truth`` callback."""
        self.truth.add(message.stamp, SE2.from_pose(message.pose.pose))

    def add_pass(self, start: float, end: float, joints: StampedHistory[np.ndarray]) -> None:
        """Sample the detector's true position over ``[start, end]`` sim s."""
        out = []
        for t in np.arange(start, end, self.period):
            base = self.truth.at(float(t), before=0.05, after=0.05)
            q = joints.at(float(t), before=0.05, after=0.05)
            if base is None or q is None:
                continue
            state = JointState(stamp=float(t), name=list(ARM_JOINTS), position=list(q))
            world = se2_to_matrix3d(base) @ self.kinematics.detector_in_base(state)
            out.append([round(float(v), 4) for v in world[:3, 3]])
        with self._lock:
            self.positions.extend(out)

    def evaluation(self) -> dict[str, object]:
        """``drive_detector_true``: the sampled positions (m, ``map``), if any."""
        with self._lock:
            return {"drive_detector_true": list(self.positions)} if self.positions else {}

    def begin(self) -> None:
        """Start a mission (or its resume)."""
        with self._lock:
            self.positions = []


class BusSensors:
    """:class:`~amber.services.scan_mission.runner.Sensors` over the bus."""

    def __init__(self, ctx: NodeContext, clock: SimClock) -> None:
        self.clock = clock
        self.poses = pose_history()
        self.radiation = RadiationIntegrator()
        self.scan: Latest[LaserScan] = Latest()
        self.joints: Latest[JointState] = Latest()
        self.joint_history = joint_history()
        self.truth: Latest[Odometry] = Latest()
        self.safety = SafetyTracker()
        self._subs = [
            subscribe(ctx.session, ctx.keys.localization_pose, PoseWithCovariance, self._on_pose),
            subscribe(ctx.session, ctx.keys.sim_scan, LaserScan, self.scan),
            subscribe(ctx.session, ctx.keys.sim_joint_states, JointState, self._on_joints),
            subscribe(ctx.session, ctx.keys.sim_radiation, RadiationReading, self.radiation.add),
            subscribe(ctx.session, ctx.keys.sim_ground_truth, Odometry, self.truth),
            subscribe(ctx.session, ctx.keys.sim_safety, SafetyStatus, self.safety),
        ]

    def _on_pose(self, message: PoseWithCovariance) -> None:
        self.poses.add(message.stamp, SE2.from_pose(message.pose.pose))

    def _on_joints(self, message: JointState) -> None:
        self.joints(message)
        index = {n: i for i, n in enumerate(message.name)}
        if all(j in index for j in ARM_JOINTS):
            q = np.array([message.position[index[j]] for j in ARM_JOINTS], dtype=np.float64)
            self.joint_history.add(message.stamp, q)

    def _now(self) -> float:
        if not self.clock.started:
            raise DependencyUnavailable("no sim clock")
        return self.clock.now()

    def latest_scan(self) -> LaserScan | None:
        # A scan taken after the call: the base has stopped, so it sees the station's walls.
        since = self._now()
        try:
            return self.scan.wait(lambda s: s.stamp >= since, timeout=WALL_WAIT_S)
        except ServiceUnavailable as exc:
            raise DependencyUnavailable("no recent lidar scan") from exc

    def pose_at(self, stamp: float) -> SE2:
        return pose_at(self.poses, stamp)

    def joint_states(self) -> JointState:
        joints = self.joints.get()
        if joints is None or joints.stamp < self._now() - STALE_S:
            raise DependencyUnavailable("no recent joint states")
        return joints

    def integrate_radiation(self, dwell_s: float) -> RadiationReading:
        start = self._now()
        # At a real-time factor ≥ 1 the dwell takes at most dwell_s wall seconds.
        return self.radiation.integrate(start, dwell_s, wall_timeout=WALL_WAIT_S + dwell_s * 2)

    def readings_between(self, start: float, end: float) -> list[RadiationReading]:
        return self.radiation.between(start, end, wall_timeout=WALL_WAIT_S)

    def joints_at(self, stamp: float) -> JointState:
        return joints_at(self.joint_history, stamp)

    def true_pose(self) -> SE2 | None:
        truth = self.truth.get()
        return SE2.from_pose(truth.pose.pose) if truth is not None else None


class OperatorLink:
    """Whether an operator console is connected, from its liveliness tokens.

    With ``required`` (``--require-operator``), the robot moves only while at least one
    console (``amber mission start|resume --wait``) holds its token: a lost link (cut,
    unplugged laptop, crashed console) shows as the token vanishing after the lease. The
    base and arm adapters then cancel the running move (the base planner and the sim
    stop the robot) and raise ``DependencyUnavailable``, so the runner pauses and retries
    the move once a console is back. Without ``required`` this is inert.
    """

    def __init__(self, ctx: NodeContext | None, required: bool) -> None:
        self.required = required and ctx is not None
        self._consoles: set[str] = set()
        self._lock = threading.Lock()
        self._subscriber = (
            ctx.session.liveliness().declare_subscriber(
                ctx.keys.operator_consoles, self._on_token, history=True
            )
            if ctx is not None and required
            else None
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._consoles.add(str(sample.key_expr))
            else:
                self._consoles.discard(str(sample.key_expr))

    def present(self) -> bool:
        """True if no console is required or one is connected."""
        with self._lock:
            return not self.required or bool(self._consoles)

    def check(self) -> None:
        """Raise ``DependencyUnavailable`` while a required console is missing."""
        if not self.present():
            raise DependencyUnavailable("no operator console connected: the robot waits, stopped")

    def lost(self) -> str | None:
        """Why a running move must stop now (the console went away), or None."""
        return None if self.present() else "operator console lost: move canceled, robot stopped"


class DriverLink:
    """Whether the sim (the robot's driver) runs, from its liveliness token.

    A driver that dies (crash, kill -9) takes the move in flight with it; it comes back
    (the supervisor restarts it, continuing where the robot is) with no memory of that
    move. So while its token is gone the base and arm adapters cancel the running move
    and raise ``DependencyUnavailable``: the runner pauses and retries the move once the
    driver is back. Inert without a bus (``ctx`` None).
    """

    def __init__(self, ctx: NodeContext | None) -> None:
        self.required = ctx is not None
        self._tokens: set[str] = set()
        self._lock = threading.Lock()
        self._subscriber = (
            ctx.session.liveliness().declare_subscriber(
                ctx.keys.alive("sim"), self._on_token, history=True
            )
            if ctx is not None
            else None
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._tokens.add(str(sample.key_expr))
            else:
                self._tokens.discard(str(sample.key_expr))

    def present(self) -> bool:
        """True if the driver's token is seen (or nothing is watched)."""
        with self._lock:
            return not self.required or bool(self._tokens)

    def check(self) -> None:
        """Raise ``DependencyUnavailable`` while the driver is down."""
        if not self.present():
            raise DependencyUnavailable("sim (the robot's driver) is not running: the robot waits")

    def lost(self) -> str | None:
        """Why a running move must stop now (the driver went down), or None."""
        return None if self.present() else "sim (the robot's driver) went down: move canceled"


class MoveGuards:
    """Every link a move needs (the operator's console, the driver): a move starts only
    while all are there and is canceled when one goes."""

    def __init__(self, *links: OperatorLink | DriverLink) -> None:
        self.links = links

    @property
    def required(self) -> bool:
        """True if any link is watched."""
        return any(link.required for link in self.links)

    def present(self) -> bool:
        """True while every link is there."""
        return all(link.present() for link in self.links)

    def check(self) -> None:
        """Raise ``DependencyUnavailable`` for the first link that is missing."""
        for link in self.links:
            link.check()

    def lost(self) -> str | None:
        """Why a running move must stop now, or None."""
        return next((why for link in self.links if (why := link.lost()) is not None), None)


#: Wall seconds between link checks (operator console, driver) while a move runs.
OPERATOR_POLL_S = 0.5
#: Wall seconds between checks of the arm's protective stop while an arm move or a drive
#: runs (at a real-time factor of 40 the operator link's 0.5 s poll is 20 sim s).
HALT_POLL_S = 0.1

Guard = MoveGuards | OperatorLink | DriverLink


def wait_goal(
    client: ActionClient[Any],
    goal_id: str,
    timeout: float,
    guard: Guard,
    halted: Callable[[], str | None] | None = None,
) -> ActionStatus:
    """Wait for a goal to end; cancel it and raise ``DependencyUnavailable`` if a link
    the move needs (``guard``: the operator console, the driver) goes away meanwhile.

    ``halted``: the arm controller's latched protective stop (its fault), if any. A halted
    arm cannot finish the move, so the goal is canceled at once (and waited for, so that
    nothing of it reaches the arm after the stop is unlocked) and ``MoveFailed`` raised
    with code ``protective_stop``, instead of waiting for the arm planner's arrival check
    to time out after the trajectory's end."""
    if not guard.required and halted is None:
        return client.wait(goal_id, timeout=timeout)
    poll = OPERATOR_POLL_S if halted is None else HALT_POLL_S
    deadline = time.monotonic() + timeout
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise ServiceUnavailable(f"goal {goal_id} did not finish within {timeout:.0f} s")
        status = client.status(goal_id, wait_s=min(poll, remaining))
        if status.state not in ("accepted", "executing"):
            return status
        why = guard.lost() if guard.required else None
        if why is not None:
            with contextlib.suppress(AmberError):
                client.cancel(goal_id)
            raise DependencyUnavailable(why)
        fault = halted() if halted is not None else None
        if fault is not None:
            with contextlib.suppress(AmberError):
                client.cancel(goal_id)
                client.wait(goal_id, timeout=max(1.0, deadline - time.monotonic()))
            raise MoveFailed(f"protective stop: {fault}", code="protective_stop")


#: The action server's code for a goal id it does not know: the server restarted (kill -9,
#: crash) while the goal ran. A pause and a retry of the move, never a failed point.
GOAL_LOST = "unknown_goal"


class BusBase:
    """:class:`~amber.services.scan_mission.runner.BaseMover` over the navigate action.

    With ``safety`` (the sim's ``sim/safety``, the arm controller's state) a protective
    stop that fires while the base drives cancels the drive at once: the arm touched
    something, and driving on would push it further in (the runner then stops the
    mission).
    """

    def __init__(
        self,
        ctx: NodeContext,
        wall_timeout: float,
        guard: Guard,
        safety: SafetyTracker | None = None,
    ) -> None:
        self.client = ActionClient(ctx.session, ctx.keys.base_planner_navigate, NavigateResult)
        self.wall_timeout = wall_timeout
        self.guard = guard
        self.safety = safety

    def _halt(self) -> Callable[[], str | None] | None:
        """A check for a protective stop newer than the drive's start, or None."""
        tracker = self.safety
        if tracker is None:
            return None
        latest = tracker.latest
        before = latest.protective_stops if latest is not None else 0

        def stop() -> str | None:
            status = tracker.latest
            if status is None or not status.protective_stop or status.protective_stops <= before:
                return None
            return status.fault or "protective stop"

        return stop

    def navigate(self, pose: SE2, tolerances: Tolerances) -> None:
        goal = NavigateGoal(
            goal=pose.to_pose(), xy_tolerance=tolerances.xy, yaw_tolerance=tolerances.yaw
        )
        self.guard.check()
        halt = self._halt()
        try:
            goal_id = self.client.send(goal)
            status = wait_goal(self.client, goal_id, self.wall_timeout, self.guard, halt)
        except ServiceUnavailable as exc:
            raise DependencyUnavailable(f"base planner: {exc.message}") from exc
        except RemoteError as exc:
            if exc.code == GOAL_LOST:
                raise DependencyUnavailable(
                    f"base planner restarted and lost the goal: {exc.message}"
                ) from exc
            raise MoveFailed(
                f"navigate rejected: {exc.code}: {exc.message}", code=exc.code
            ) from exc
        if status.state != "succeeded":
            # The code lets the runner pause on a stale localisation instead of giving the
            # station up (BASE_DEPENDENCY_CODES).
            raise MoveFailed(
                f"navigate {status.state}: {status.error_code} {status.error_message}".strip(),
                code=status.error_code or "move_failed",
            )


class BusArm:
    """:class:`~amber.services.scan_mission.runner.ArmMover` over the arm planner."""

    halted: Callable[[], str | None] | None = None
    """The arm's latched protective stop (the mission's :class:`BusSafety`), if set."""
    _then: tuple[PlanRequest, ...] = ()
    _resumable: tuple[bool, ...] = ()

    def __init__(self, ctx: NodeContext, wall_timeout: float, guard: Guard) -> None:
        self.ctx = ctx
        self.client = ActionClient(ctx.session, ctx.keys.arm_planner_move, MoveResult)
        self.wall_timeout = wall_timeout
        self.guard = guard

    def hint(self, then: NextMove | None, resumable: Sequence[bool] = ()) -> None:
        """What the next move is followed by (:class:`~.runner.NextMove`), and for a sweep
        which poses the runner resumes at after a cut: sent with the next move as its
        ``then`` and ``resumable``, so the arm planner plans that ahead."""
        self._then = () if then is None else (_next_request(then),)
        self._resumable = tuple(bool(x) for x in resumable)

    def _move(self, goal: MoveGoal) -> MoveTiming:
        goal = msgspec.structs.replace(goal, then=list(self._then), resumable=list(self._resumable))
        self._then, self._resumable = (), ()
        self.guard.check()
        try:
            goal_id = self.client.send(goal)
            status = wait_goal(
                self.client, goal_id, self.wall_timeout, self.guard, halted=self.halted
            )
        except ServiceUnavailable as exc:
            raise DependencyUnavailable(f"arm planner: {exc.message}") from exc
        except RemoteError as exc:
            if exc.code == GOAL_LOST:
                raise DependencyUnavailable(
                    f"arm planner restarted and lost the goal: {exc.message}"
                ) from exc
            raise MoveFailed(f"{exc.code}: {exc.message}", code=exc.code) from exc
        if status.state != "succeeded":
            raise MoveFailed(
                f"{status.error_code or status.state}: {status.error_message}".strip(),
                code=status.error_code or "move_failed",
            )
        try:
            result = self.client.result(status)
        except (RemoteError, msgspec.DecodeError, msgspec.ValidationError):
            # A result we cannot read changes nothing about the move: only its timing is lost.
            return MoveTiming(0.0, 0.0, 0.0)
        return MoveTiming(
            result.started,
            result.duration_s,
            result.stamp,
            result.poses_reached,
            result.stop_reason,
        )

    def move_to(
        self, tool_pose: FloatArray, *, planner: str = "rrt_connect", ik_seed: int = 0
    ) -> MoveTiming:
        pose = matrix_to_pose(np.asarray(tool_pose, dtype=np.float64))
        if planner == "cartesian" or ik_seed == 0:
            return self._move(
                MoveGoal(frame_id="base_link", goal_pose=pose, planner=planner, mode="5dof")  # type: ignore[arg-type]
            )
        # Re-seeding: take the ik_seed-th IK branch (ranked by distance from the current
        # joints) and plan to it in joint space.
        try:
            reply = call(
                self.ctx.session,
                self.ctx.keys.arm_planner_srv_ik,
                IkRequest(pose=pose, mode="5dof", max_solutions=8),
                IkReply,
                # A planning query: its wall time is CPU time (the collision world's refresh
                # and the IK restarts), so it gets a move's guard, not a round trip's 5 s; a
                # starved planner that misses 5 s would be asked again while still busy.
                timeout=self.wall_timeout,
            )
        except ServiceUnavailable as exc:
            raise DependencyUnavailable(f"arm planner IK: {exc.message}") from exc
        except RemoteError as exc:
            raise MoveFailed(f"IK: {exc.code}: {exc.message}", code=exc.code) from exc
        if len(reply.solutions) <= ik_seed:
            raise MoveFailed(
                f"IK: only {len(reply.solutions)} solution branch(es), none left to re-seed from"
            )
        joints = dict(zip(reply.joint_names, reply.solutions[ik_seed].positions, strict=True))
        return self._move(
            MoveGoal(
                frame_id="base_link",
                goal_joints=[joints[j] for j in ARM_JOINTS],
                planner="rrt_connect",
            )
        )

    def sweep(self, tool_poses: Sequence[FloatArray], *, speed: float) -> MoveTiming:
        if not len(tool_poses):
            raise MoveFailed("a sweep needs at least one pose")
        return self._move(MoveGoal(**_sweep_fields(tool_poses, speed)))

    def stow(self) -> MoveTiming:
        return self._move(MoveGoal(**_STOW_FIELDS))

    def retreat(self) -> MoveTiming:
        return self._move(MoveGoal(planner="retreat"))


_STOW_FIELDS: dict[str, Any] = {
    "goal_joints": [float(v) for v in ARM_HOME],
    "planner": "rrt_connect",
}
"""The stow's goal (a move goal and the plan request of a hint alike)."""


def _sweep_fields(tool_poses: Sequence[FloatArray], speed: float) -> dict[str, Any]:
    """A sweep's goal fields (a move goal and the plan request of a hint alike): straight
    lines through ``tool_poses`` (4×4 in ``base_link``) at the tool speed ``speed``."""
    poses = [matrix_to_pose(np.asarray(p, dtype=np.float64)) for p in tool_poses]
    return {
        "frame_id": "base_link",
        "goal_pose": poses[-1],
        "via_poses": poses[:-1],
        "planner": "cartesian",
        "mode": "5dof",
        "tool_speed": speed,
        "allow_partial": True,
    }


def _next_request(move: NextMove) -> PlanRequest:
    """The plan request of a hinted next move: the goal the runner will send for it."""
    if move.kind == "stow":
        return PlanRequest(**_STOW_FIELDS)
    return PlanRequest(**_sweep_fields(move.poses, move.speed))


class BusDriver:
    """:class:`~amber.services.scan_mission.runner.Driver`: the base planner's ``follow``
    and the arm planner's ``servo`` goals, started together and waited for together."""

    def __init__(
        self,
        ctx: NodeContext,
        clock: SimClock,
        wall_timeout: float,
        guard: Guard,
        truth: tuple[DriveTruth, StampedHistory[np.ndarray]] | None = None,
    ) -> None:
        self.truth = truth
        self.follow = ActionClient(ctx.session, ctx.keys.base_planner_follow, FollowResult)
        self.servo = ActionClient(ctx.session, ctx.keys.arm_planner_servo, ServoResult)
        self.clock = clock
        self.wall_timeout = wall_timeout
        self.guard = guard

    def drive(
        self,
        base_path: Sequence[SE2],
        speed: float,
        tool_path: Sequence[FloatArray],
        start_time: float,
        anchor: tuple[float, float, float],
    ) -> tuple[float, float]:
        self.guard.check()
        length = float(
            np.linalg.norm(
                np.array([base_path[-1].x - base_path[0].x, base_path[-1].y - base_path[0].y])
            )
        )
        servo_goal = ServoGoal(
            frame_id="map",
            poses=[matrix_to_pose(p) for p in tool_path],
            speed=abs(speed),
            hold_s=0.2,
            settle_s=max(0.0, start_time - self.clock.now()) + 0.5,
            max_error=0.2,  # a gross failure only: readings carry their measured paths
            anchor=list(anchor),
            timeout=length / max(abs(speed), 1e-3) * 5.0 + 60.0,
        )
        try:
            servo_id = self.servo.send(servo_goal)
        except ServiceUnavailable as exc:
            raise DependencyUnavailable(f"arm planner: {exc.message}") from exc
        except RemoteError as exc:
            raise MoveFailed(f"servo rejected: {exc.code}: {exc.message}", code=exc.code) from exc
        clock = self.clock
        with contextlib.suppress(AmberError):  # a stalled clock: the follow goal will say
            clock.sleep_until(start_time, wall_timeout=60.0)
        follow_goal = FollowGoal(path=[p.to_pose() for p in base_path], speed=speed)
        try:
            follow_id = self.follow.send(follow_goal)
            follow = wait_goal(self.follow, follow_id, self.wall_timeout, self.guard)
        except (ServiceUnavailable, RemoteError) as exc:
            with contextlib.suppress(AmberError):
                self.servo.cancel(servo_id)
            if isinstance(exc, ServiceUnavailable):
                raise DependencyUnavailable(f"base planner: {exc.message}") from exc
            raise MoveFailed(f"follow rejected: {exc.code}: {exc.message}", code=exc.code) from exc
        try:
            servo = wait_goal(self.servo, servo_id, self.wall_timeout, self.guard)
        except ServiceUnavailable as exc:
            raise DependencyUnavailable(f"arm planner: {exc.message}") from exc
        if follow.state != "succeeded":
            raise MoveFailed(
                f"follow {follow.state}: {follow.error_code} {follow.error_message}".strip(),
                code=follow.error_code or "move_failed",
            )
        if servo.state != "succeeded":
            raise MoveFailed(
                f"servo {servo.state}: {servo.error_code} {servo.error_message}".strip(),
                code=servo.error_code or "move_failed",
            )
        try:
            result = self.servo.result(servo)
            span = (result.started, result.stamp)
        except (RemoteError, msgspec.DecodeError, msgspec.ValidationError):
            span = (start_time, clock.now())
        if self.truth is not None:  # evaluation only
            tracker, joints = self.truth
            tracker.add_pass(*span, joints)
        return span


class BusSafety:
    """:class:`~amber.services.scan_mission.runner.ArmSafety` over ``sim/safety`` and
    ``sim/srv/unlock_protective_stop`` (the UR dashboard's "unlock protective stop")."""

    def __init__(self, ctx: NodeContext, tracker: SafetyTracker) -> None:
        self.ctx = ctx
        self.tracker = tracker
        self._handled = -1

    def protective_stop(self) -> str | None:
        status = self.tracker.latest
        if status is None or not status.protective_stop:
            return None
        if status.protective_stops <= self._handled:
            return None  # this stop was unlocked already; the status is older than that
        return status.fault or "protective stop"

    def unlock(self) -> None:
        status = self.tracker.latest
        try:
            call(
                self.ctx.session,
                self.ctx.keys.sim_srv_unlock_protective_stop,
                None,
                ControlReply,
                timeout=5.0,
            )
        except ServiceUnavailable as exc:
            raise DependencyUnavailable(f"sim unlock: {exc.message}") from exc
        except RemoteError as exc:
            raise MoveFailed(f"unlock: {exc.code}: {exc.message}", code=exc.code) from exc
        if status is not None:
            self._handled = status.protective_stops


class PacedEstimator:
    """A :class:`SourceEstimator` that holds the sim's pace while it fits: the robot
    stands waiting for the estimate (the follow-up scans are planned from it), and on
    a robot that wait is the fit's wall time, not ``rtf`` times as much."""

    def __init__(self, inner: SourceEstimator, pace: PaceHolder) -> None:
        self.inner = inner
        self.pace = pace

    def estimate(
        self, readings: Readings, walls: Sequence[Wall], start: Estimate | None = None
    ) -> Estimate:
        """The inner estimator's fit, under a pace hold."""
        with self.pace.hold():
            return self.inner.estimate(readings, walls, start)


def add_args(parser: argparse.ArgumentParser) -> None:
    """The node's own flags."""
    add_params_args(parser, SERVICE)
    parser.add_argument(
        "--results-dir", default="results", help="store and report folders (default: results)"
    )
    parser.add_argument(
        "--move-timeout",
        type=float,
        help="wall s to wait for one base/arm move (params: move_timeout)",
    )
    parser.add_argument(
        "--pause-timeout",
        type=float,
        help="s a dependency may be away before the mission fails (params: runner.pause_timeout_s)",
    )
    parser.add_argument(
        "--require-operator",
        action="store_true",
        help="move only while an operator console (amber mission ... --wait) is connected",
    )
    parser.add_argument(
        "--wall-attenuation",
        type=float,
        help="linear attenuation of the wall material, 1/m, if known (else fitted per source; "
        "params: estimator.attenuation_per_m)",
    )
    parser.add_argument(
        "--source-estimator",
        choices=SOURCE_ESTIMATORS.names(),
        help="source estimator plugin (params: source_estimator)",
    )


def body(ctx: NodeContext) -> None:
    """Wire the service to the bus and serve until stopped."""
    # `kill -USR1 <pid>` prints every thread's stack to the log (diagnosing a stuck query).
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    args = ctx.args
    params = params_from_args(
        args,
        SERVICE,
        ScanMissionParams,
        {
            "move_timeout": args.move_timeout,
            "runner.pause_timeout_s": args.pause_timeout,
            "estimator.attenuation_per_m": args.wall_attenuation,
            "source_estimator": args.source_estimator,
        },
    )
    clock, clock_sub = SimClock.attach(ctx.session, ctx.keys)
    sensors = BusSensors(ctx, clock)
    guards = MoveGuards(OperatorLink(ctx, args.require_operator), DriverLink(ctx))
    base = BusBase(ctx, params.move_timeout, guards, sensors.safety)
    arm = BusArm(ctx, params.move_timeout, guards)
    kinematics = DetectorKinematics()
    drive_truth = DriveTruth(kinematics)
    truth_sub = subscribe(ctx.session, ctx.keys.sim_ground_truth, Odometry, drive_truth.on_truth)
    driver = BusDriver(
        ctx, clock, params.move_timeout, guards, (drive_truth, sensors.joint_history)
    )
    state_pub = publisher_for(ctx.session, ctx.keys.robot, topic("scan_mission/state"))
    measurement_pub = publisher_for(ctx.session, ctx.keys.robot, topic("scan_mission/measurements"))
    runner_config = params.runner
    pace_pub = publisher_for(ctx.session, ctx.keys.robot, topic("sim/cmd/pace"))
    estimator = PacedEstimator(
        SOURCE_ESTIMATORS.create(params.source_estimator, params.estimator),
        PaceHolder(pace_pub.put, "scan_mission", clock.now),
    )

    def get_map() -> GridMap:
        try:
            grid = call(
                ctx.session, ctx.keys.localization_srv_map, None, OccupancyGrid, timeout=15.0
            )
        except (ServiceUnavailable, RemoteError) as exc:
            raise MissionError(
                f"no map from the localisation: {exc.message}", code="dependency_unavailable"
            ) from exc
        return GridMap.from_message(grid)

    def get_pose() -> SE2:
        try:
            return sensors.pose_at(clock.now())
        except (DependencyUnavailable, TimeoutExpired) as exc:
            raise MissionError(f"no localised pose: {exc}", code="dependency_unavailable") from exc

    logged_state: dict[str, str] = {}

    def on_progress(progress: MissionProgress) -> None:
        service.note_progress(progress)
        state_pub.put(progress)
        # Each state change in the log too: the bus loses what is published while a
        # router or link is down, the log does not.
        if logged_state.get(progress.mission_id) != progress.state:
            logged_state[progress.mission_id] = progress.state
            ctx.log.info("mission %s %s: %s", progress.mission_id, progress.state, progress.detail)

    def make_runner(store: ResultsStore, mission_id: str) -> MissionRunner:
        sensors.safety.begin()
        drive_truth.begin()
        safety = BusSafety(ctx, sensors.safety)
        arm.halted = safety.protective_stop
        return MissionRunner(
            store,
            mission_id,
            base=base,
            arm=arm,
            sensors=sensors,
            kinematics=kinematics,
            clock=clock,
            config=runner_config,
            on_progress=on_progress,
            on_measurement=measurement_pub.put,
            true_pose=sensors.true_pose,
            safety=safety,
            driver=driver,
            estimator=estimator,
        )

    service = MissionService(
        ServiceConfig(
            results_dir=Path(args.results_dir),
            station=params.station,
            estimator=estimator,
            evaluation=lambda _store, _mission, _estimate: {
                **(sensors.safety.evaluation() or {}),
                **drive_truth.evaluation(),
            },
        ),
        get_map=get_map,
        get_pose=get_pose,
        make_runner=make_runner,
    )
    servers = [
        QueryServer(ctx.session, ctx.keys.scan_mission_srv_start, StartRequest, service.start),
        QueryServer(ctx.session, ctx.keys.scan_mission_srv_status, MissionRef, service.status),
        QueryServer(ctx.session, ctx.keys.scan_mission_srv_cancel, MissionRef, service.cancel),
        QueryServer(ctx.session, ctx.keys.scan_mission_srv_resume, MissionRef, service.resume),
        QueryServer(ctx.session, ctx.keys.scan_mission_srv_list, ListRequest, service.list),
    ]
    ctx.health.state = "ok"
    ctx.log.info("scan mission ready; results in %s", args.results_dir)
    try:
        while not ctx.stop.wait(1.0):
            with contextlib.suppress(MissionError):  # no mission stored yet
                state_pub.put(service.status(MissionRef()))
    finally:
        service.shutdown()
        del servers, clock_sub, truth_sub


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``amber service scan_mission``."""
    return run_node(
        "scan_mission", argv, body, add_args=add_args, description=__doc__.split("\n")[0]
    )
