"""``amber service base_planner``: the base planner node (wiring only).

Subscribes ``localization/pose`` (the localised base pose in ``map``), ``sim/scan``
(local costmap) and ``sim/clock``; with ``--live-map`` it plans on the growing SLAM map
``mapping/map`` and follows ``mapping/pose`` instead (exploration); serves ``base_planner/srv/plan`` and the
``base_planner/srv/navigate`` action; publishes ``base_planner/path`` and, while a goal
runs, ``sim/cmd/base_velocity`` at ``--rate`` Hz of sim time. Every goal ends — success,
abort, cancel or preemption — with a zero velocity command.
"""

from __future__ import annotations

import argparse
import math
import threading
from collections.abc import Callable, Sequence
from pathlib import Path as FsPath

import msgspec
import numpy as np

from amber.common.bus import (
    ActionServer,
    GoalHandle,
    Latest,
    QueryServer,
    publisher_for,
    subscribe,
)
from amber.common.clock import Rate, SimClock
from amber.common.errors import ConfigError, TimeoutExpired
from amber.common.geometry import SE2
from amber.common.messages.actions import Progress
from amber.common.messages.base_planner import (
    FollowGoal,
    FollowResult,
    NavigateFeedback,
    NavigateGoal,
    NavigateResult,
    PlanRequest,
)
from amber.common.messages.core import (
    LaserScan,
    OccupancyGrid,
    Odometry,
    Path,
    Pose,
    PoseWithCovariance,
    Twist,
)
from amber.common.node import NodeContext, run_node, wait_for_stop
from amber.common.params import add_params_args, params_from_args
from amber.common.topics import topic
from amber.services.base_planner.errors import BasePlannerError, Canceled, NoMap, NoPose
from amber.services.base_planner.follow import PathFollower
from amber.services.base_planner.grid import GridMap, load_map_yaml
from amber.services.base_planner.navigator import (
    GLOBAL_PLANNERS,
    LOCAL_CONTROLLERS,
    Navigator,
    PlannedPath,
)
from amber.services.base_planner.params import BasePlannerParams
from amber.services.base_planner.posefusion import forward_pose, odometry_history

SERVICE = "base_planner"


def add_args(parser: argparse.ArgumentParser) -> None:
    """Node options."""
    parser.add_argument(
        "--map", default="maps/default_room.yaml", help="map_server YAML of the static map"
    )
    parser.add_argument(
        "--live-map",
        action="store_true",
        help="plan on mapping/map (replaced as it grows) and follow mapping/pose; --map unused",
    )
    add_params_args(parser, SERVICE)
    parser.add_argument("--rate", type=float, help="control rate, Hz of sim time (params: rate)")
    parser.add_argument(
        "--feedback-period", type=float, help="feedback period, sim s (params: feedback_period)"
    )
    parser.add_argument(
        "--pose-timeout",
        type=float,
        help="stop the base when the localised pose is older than this, sim s "
        "(params: navigator.pose_timeout)",
    )
    parser.add_argument(
        "--global-planner",
        choices=GLOBAL_PLANNERS.names(),
        help="global planner plugin (params: navigator.global_planner)",
    )
    parser.add_argument(
        "--controller",
        choices=LOCAL_CONTROLLERS.names(),
        help="local controller plugin (params: navigator.controller)",
    )


def load_params(args: argparse.Namespace) -> BasePlannerParams:
    """The params file with ``--set`` and the flags on top.

    Raises:
        ConfigError: naming the file and the key.
    """
    return params_from_args(
        args,
        SERVICE,
        BasePlannerParams,
        {
            "rate": args.rate,
            "feedback_period": args.feedback_period,
            "navigator.pose_timeout": args.pose_timeout,
            "navigator.global_planner": args.global_planner,
            "navigator.controller": args.controller,
        },
    )


def path_message(path: PlannedPath, stamp: float) -> Path:
    """``nav_msgs/Path`` in ``map`` of a planned path."""
    return Path(
        stamp=stamp,
        frame_id="map",
        poses=[SE2(float(x), float(y), float(t)).to_pose() for x, y, t in path.poses],
    )


def _check_frame(frame_id: str) -> None:
    if frame_id not in ("", "map"):
        raise BasePlannerError(
            f"poses must be in frame 'map', got {frame_id!r}", code="invalid_frame"
        )


class BasePlannerNode:
    """State shared by the query, action and subscription handlers."""

    def __init__(self, ctx: NodeContext) -> None:
        args = ctx.args
        map_path = FsPath(args.map)
        self.live_map = bool(args.live_map)
        if not self.live_map and not map_path.is_file():
            raise ConfigError(f"map file {map_path} not found")
        params = load_params(args)
        self.ctx = ctx
        self.params = params
        self._navigator: Navigator | None = (
            None if self.live_map else Navigator(load_map_yaml(map_path), params.navigator)
        )
        self.lock = threading.Lock()
        keys = ctx.keys
        self.clock, self._clock_sub = SimClock.attach(ctx.session, keys)
        self.pose: Latest[PoseWithCovariance] = Latest()
        pose_key = keys.mapping_pose if self.live_map else keys.localization_pose
        self._pose_sub = subscribe(ctx.session, pose_key, PoseWithCovariance, self.pose)
        self.live: Latest[OccupancyGrid] = Latest()
        self._map_sub = (
            subscribe(ctx.session, keys.mapping_map, OccupancyGrid, self.live)
            if self.live_map
            else None
        )
        self._map_applied = 0
        self.odometry = odometry_history()
        self._odom_sub = subscribe(ctx.session, keys.sim_odom, Odometry, self._on_odometry)
        self.scan: Latest[LaserScan] = Latest()
        self._scan_sub = subscribe(ctx.session, keys.sim_scan, LaserScan, self.scan)
        self.cmd = publisher_for(ctx.session, keys.robot, topic("sim/cmd/base_velocity"))
        self.path_pub = publisher_for(ctx.session, keys.robot, topic("base_planner/path"))
        self.rate_hz = params.rate
        self.feedback_period = params.feedback_period
        self.control_meter = ctx.health.meter("control")
        self.plan_server = QueryServer(
            ctx.session, keys.base_planner_srv_plan, PlanRequest, self.on_plan
        )
        self.action = ActionServer(
            ctx.session,
            keys.base_planner_navigate,
            NavigateGoal,
            NavigateFeedback,
            self.execute,
            self.validate,
        )
        self.follow_action = ActionServer(
            ctx.session,
            keys.base_planner_follow,
            FollowGoal,
            Progress,
            self.execute_follow,
            self.validate_follow,
        )
        self._scans_used = 0

    @property
    def navigator(self) -> Navigator:
        """The navigator; in live-map mode brought up to the latest SLAM map first.

        Raises:
            NoMap: live-map mode and no map has arrived yet.
        """
        if self.live_map and self.live.count != self._map_applied:
            message = self.live.get()
            if message is not None:
                grid = GridMap.from_message(message)
                with self.lock:
                    if self._navigator is None:
                        self._navigator = Navigator(grid, self.params.navigator)
                    else:
                        self._navigator.set_map(grid)
                    self._map_applied = self.live.count
        if self._navigator is None:
            raise NoMap("no SLAM map received yet on mapping/map")
        return self._navigator

    def _on_odometry(self, message: Odometry) -> None:
        self.odometry.add(message.stamp, SE2.from_pose(message.pose.pose))

    def control_pose(self) -> tuple[tuple[float, float, float] | None, float]:
        """(pose, stamp): the latest localised pose brought forward with odometry.

        The stamp stays that of the localised pose, so the staleness rule still
        measures the age of the localisation, not of the odometry.
        """
        message = self.pose.get()
        if message is None:
            return None, -math.inf
        pose, _ = forward_pose(SE2.from_pose(message.pose.pose), message.stamp, self.odometry)
        return pose.as_tuple(), message.stamp

    # --------------------------------------------------------------- plan
    def current_pose(self) -> tuple[float, float, float]:
        """The current pose; raises :class:`NoPose` if none or stale (sim time)."""
        pose, stamp = self.control_pose()
        if pose is None:
            raise NoPose("no localised pose received yet")
        if self.clock.started and self.clock.now() - stamp > self.params.navigator.pose_timeout:
            raise NoPose(f"localised pose is {self.clock.now() - stamp:.2f} sim s old")
        return pose

    def on_plan(self, request: PlanRequest) -> Path:
        """The ``plan`` queryable."""
        _check_frame(request.frame_id)
        start = (
            self.current_pose()
            if request.start is None
            else SE2.from_pose(request.start).as_tuple()
        )
        goal = SE2.from_pose(request.goal).as_tuple()
        path = self.navigator.plan(start, goal)
        message = path_message(path, max(self.clock.now(), 0.0))
        self.path_pub.put(message)
        return message

    # -------------------------------------------------------------- navigate
    def validate(self, goal: NavigateGoal) -> None:
        """Reject at once: bad frame, no pose, goal off map / in obstacle / unreachable."""
        _check_frame(goal.frame_id)
        self.navigator.plan(self.current_pose(), SE2.from_pose(goal.goal).as_tuple())

    def stop_base(self) -> None:
        """Publish a zero velocity command."""
        self.cmd.put(
            Twist(
                stamp=max(self.clock.now(), 0.0), frame_id="base_link", linear_x=0.0, angular_z=0.0
            )
        )

    def execute(
        self, handle: GoalHandle, publish_feedback: Callable[[msgspec.Struct], None]
    ) -> NavigateResult:
        """Run one navigate goal to its end (the action server's worker thread)."""
        goal: NavigateGoal = handle.goal
        target = SE2.from_pose(goal.goal).as_tuple()
        nav = self.navigator
        try:
            with self.lock:
                path = nav.start(
                    target,
                    goal.xy_tolerance,
                    goal.yaw_tolerance,
                    self.current_pose(),
                    self.clock.now(),
                    goal.timeout,
                )
            self.path_pub.put(path_message(path, max(self.clock.now(), 0.0)))
            rate = Rate(self.clock, self.rate_hz)
            next_feedback = -math.inf
            last_scan = -1
            while True:
                if handle.cancel_requested.is_set() or self.ctx.stop.is_set():
                    raise Canceled("goal canceled")
                try:
                    now = rate.sleep(wall_timeout=2.0)
                except TimeoutExpired:
                    now = self.clock.now()  # sim stalled: the stale-pose rule stops the base
                pose, stamp = self.control_pose()
                nav = self.navigator  # a grown SLAM map is applied between steps
                with self.lock:
                    if self.scan.count != last_scan and pose is not None:
                        scan = self.scan.get()
                        last_scan = self.scan.count
                        if scan is not None:
                            nav.update_scan(scan, pose)
                    out = nav.step(now, pose, stamp)
                self.cmd.put(
                    Twist(
                        stamp=max(now, 0.0),
                        frame_id="base_link",
                        linear_x=out.linear,
                        angular_z=out.angular,
                    )
                )
                self.control_meter.tick()
                self.ctx.health.sim_time = now
                if now >= next_feedback or out.state in ("succeeded", "aborted"):
                    next_feedback = now + self.feedback_period
                    publish_feedback(
                        NavigateFeedback(
                            goal_id=handle.goal_id,
                            stamp=max(now, 0.0),
                            state=out.state,
                            distance_remaining=max(0.0, out.distance_remaining),
                            pose=SE2(*pose).to_pose() if pose is not None else Pose(),
                            linear=out.linear,
                            angular=out.angular,
                            recoveries=nav.recoveries,
                        )
                    )
                if out.state == "aborted":
                    assert out.error is not None
                    raise out.error
                if out.state == "succeeded" and pose is not None:
                    assert nav.approach is not None
                    dist, yaw_err = nav.approach.errors(pose)
                    return NavigateResult(
                        stamp=max(now, 0.0),
                        final_pose=SE2(*pose).to_pose(),
                        position_error=dist,
                        yaw_error=yaw_err,
                        duration=max(0.0, now - nav.start_time),
                        distance_travelled=nav.travelled,
                        recoveries=nav.recoveries,
                        final_reversals=nav.approach.reversals,
                    )
        except BasePlannerError as exc:
            self.ctx.health.error(f"{exc.code}: {exc.message}")
            raise
        finally:
            with self.lock:
                nav.cancel()
            self.stop_base()

    # -------------------------------------------------------------- follow
    def validate_follow(self, goal: FollowGoal) -> None:
        """Reject at once: bad frame, degenerate path or speed, no pose."""
        _check_frame(goal.frame_id)
        try:
            PathFollower(self._follow_points(goal), goal.speed, self.params.follow)
        except ValueError as exc:
            raise BasePlannerError(str(exc), code="invalid_request") from exc
        self.current_pose()

    @staticmethod
    def _follow_points(goal: FollowGoal) -> np.ndarray:
        return np.array([[p.position.x, p.position.y] for p in goal.path], dtype=np.float64)

    def execute_follow(
        self, handle: GoalHandle, publish_feedback: Callable[[msgspec.Struct], None]
    ) -> FollowResult:
        """Run one follow goal to the path's end (the action server's worker thread)."""
        goal: FollowGoal = handle.goal
        config = self.params.follow
        follower = PathFollower(self._follow_points(goal), goal.speed, config)
        started = self.clock.now()
        timeout = goal.timeout or follower.length / abs(goal.speed) * 5.0 + 30.0
        rate = Rate(self.clock, config.rate_hz)
        laterals: list[float] = []
        next_feedback = -math.inf
        previous = started
        try:
            while True:
                if handle.cancel_requested.is_set() or self.ctx.stop.is_set():
                    raise Canceled("goal canceled")
                try:
                    now = rate.sleep(wall_timeout=2.0)
                except TimeoutExpired:
                    now = self.clock.now()
                if now - started > timeout:
                    raise BasePlannerError(
                        f"path not followed to its end within {timeout:.1f} sim s", code="timeout"
                    )
                try:
                    pose = self.current_pose()
                except NoPose:
                    # Stale localisation: stop and wait for it (as navigate does); the
                    # follower ramps up again from rest.
                    self.stop_base()
                    follower.hold()
                    previous = now
                    continue
                out = follower.step(pose, max(now - previous, 1e-3))
                previous = now
                if out.done:
                    break
                if (
                    abs(out.lateral_error) > config.max_lateral_error
                    or abs(out.heading_error) > config.max_heading_error
                ):
                    raise BasePlannerError(
                        f"off the path: lateral {out.lateral_error:+.3f} m, heading "
                        f"{out.heading_error:+.3f} rad",
                        code="off_path",
                    )
                if out.progress > 0.5:
                    laterals.append(abs(out.lateral_error))
                self.cmd.put(
                    Twist(
                        stamp=max(now, 0.0),
                        frame_id="base_link",
                        linear_x=out.linear,
                        angular_z=out.angular,
                    )
                )
                self.control_meter.tick()
                if now >= next_feedback:
                    next_feedback = now + self.feedback_period
                    publish_feedback(
                        Progress(
                            goal_id=handle.goal_id,
                            stamp=max(now, 0.0),
                            fraction=float(np.clip(out.progress / follower.length, 0.0, 1.0)),
                            detail="follow",
                            values={"lateral_error": out.lateral_error, "linear": out.linear},
                        )
                    )
        except BasePlannerError as exc:
            self.ctx.health.error(f"{exc.code}: {exc.message}")
            raise
        finally:
            self.stop_base()
        final = self.current_pose()
        return FollowResult(
            stamp=max(now, 0.0),
            final_pose=SE2(*final).to_pose(),
            duration=max(0.0, now - started),
            max_lateral_error=max(laterals) if laterals else 0.0,
            p95_lateral_error=float(np.percentile(laterals, 95)) if laterals else 0.0,
        )


def body(ctx: NodeContext) -> None:
    """Wire the node and wait for the stop signal."""
    node = BasePlannerNode(ctx)
    source = "mapping/map (live)" if node.live_map else ctx.args.map
    ctx.log.info("base planner ready: map %s, %.0f Hz", source, node.rate_hz)
    ctx.health.state = "ok"
    wait_for_stop(ctx.stop)
    ctx.health.state = "stopping"
    for action in (node.action, node.follow_action):
        current = action.current
        if current is not None:
            current.cancel_requested.set()
            current.done.wait(2.0)
    node.stop_base()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``amber service base_planner``."""
    return run_node(SERVICE, argv, body, add_args=add_args, description=__doc__ or "")
