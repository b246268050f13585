"""``amber service mapping``: online SLAM and (optionally) frontier exploration on the bus.

Subscribes ``sim/scan`` and ``sim/odom`` only (never ``sim/ground_truth`` or a world
file); publishes ``mapping/pose`` (``PoseWithCovariance`` in ``map``, one per processed
scan) and ``mapping/map`` (``OccupancyGrid``, every ``publish_period_s`` sim s); serves
``mapping/srv/map``, ``mapping/srv/save`` and ``mapping/srv/state``.

``map`` is defined by the start pose given with ``--initial-pose`` (the operator's
statement of where the robot stands, as for AMCL); the grid is aligned to it.

With ``--explore`` the node also runs the frontier explorer: it sends goals to the base
planner's ``navigate`` action (the base planner must plan on ``mapping/map`` and follow
``mapping/pose``) until no reachable goal expects new area, then reports ``done``.

Zenoh callbacks only buffer; a worker thread runs the SLAM, another the explorer.
"""

from __future__ import annotations

import argparse
import math
import statistics
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import msgspec
import numpy as np

from amber.common.bus import ActionClient, QueryServer, publisher_for, subscribe
from amber.common.clock import SimClock
from amber.common.errors import AmberError, ConfigError, TimeoutExpired
from amber.common.geometry import SE2
from amber.common.mailbox import LatestSlot
from amber.common.messages.base_planner import NavigateGoal, NavigateResult
from amber.common.messages.core import (
    LaserScan,
    OccupancyGrid,
    Odometry,
    PoseWithCovariance,
    PoseWithCovarianceBody,
)
from amber.common.messages.mapping import MappingState, SaveMapReply, SaveMapRequest
from amber.common.node import NodeContext, run_node
from amber.common.occupancy import OccupancyMap, save_map
from amber.common.params import add_params_args, params_from_args
from amber.common.topics import topic
from amber.services.mapping.config import MappingConfig
from amber.services.mapping.frontiers import ExploreGoal, Explorer, explored_area_m2
from amber.services.mapping.odometry import OdometryFrames
from amber.services.mapping.slam import Scan, Slam

SERVICE = "mapping"
ODOM_WAIT_S = 0.25
"""Wall seconds a scan waits for the odometry at its stamp before it is dropped."""

ODOM_KEEP_S = 5.0
"""Odometry history kept for pairing scans with poses, sim s."""


def _add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--initial-pose",
        nargs=3,
        type=float,
        default=(0.0, 0.0, 0.0),
        metavar=("X", "Y", "YAW"),
        help="start pose of the base in map (m, m, rad); defines the map frame",
    )
    add_params_args(parser, SERVICE)
    parser.add_argument(
        "--scan-period",
        type=float,
        default=None,
        metavar="S",
        help="process at most one scan per S sim s (overrides the params' scan_period_s)",
    )
    parser.add_argument(
        "--explore",
        action="store_true",
        help="explore by frontiers through the base planner's navigate action",
    )


def pose_message(stamp: float, pose: SE2, cov: np.ndarray) -> PoseWithCovariance:
    """``PoseWithCovariance`` in ``map`` with the (x, y, yaw) block of ``cov``."""
    full = np.zeros((6, 6))
    idx = [0, 1, 5]
    for a in range(3):
        for b in range(3):
            full[idx[a], idx[b]] = cov[a, b]
    return PoseWithCovariance(
        stamp=stamp,
        frame_id="map",
        pose=PoseWithCovarianceBody(
            pose=pose.to_pose(), covariance=[float(v) for v in full.ravel()]
        ),
    )


class MappingNode:
    """State shared by the SLAM worker, the explorer and the queryables."""

    def __init__(self, ctx: NodeContext) -> None:
        args = ctx.args
        if not all(math.isfinite(v) for v in args.initial_pose):
            raise ConfigError("--initial-pose must be finite")
        self.ctx = ctx
        config: MappingConfig = params_from_args(args, SERVICE, MappingConfig)
        if args.scan_period is not None:
            if not (math.isfinite(args.scan_period) and args.scan_period >= 0.0):
                raise ConfigError("--scan-period must be a finite number ≥ 0")
            config = msgspec.structs.replace(config, scan_period_s=args.scan_period)
        self.config = config
        self.slam = Slam(SE2(*args.initial_pose), self.config)
        self.lock = threading.Lock()
        # Wheel odometry (odom frame), interpolated at each scan's stamp, with its epochs.
        self.odom = OdometryFrames(keep_s=ODOM_KEEP_S)
        self.odom_arrived = threading.Condition()
        self.slot = LatestSlot[LaserScan]()
        self.map: OccupancyMap | None = None
        self.map_message: OccupancyGrid | None = None
        self.map_ready = threading.Condition()
        self.state = MappingState(exploration="waiting" if args.explore else "off")
        keys = ctx.keys
        self.clock, self._clock_sub = SimClock.attach(ctx.session, keys)
        self.pose_pub = publisher_for(ctx.session, keys.robot, topic("mapping/pose"))
        self.map_pub = publisher_for(ctx.session, keys.robot, topic("mapping/map"))
        self.scan_meter = ctx.health.meter("scan_in")
        self.pose_meter = ctx.health.meter("pose_out")
        self.subscribers = [
            subscribe(ctx.session, keys.sim_odom, Odometry, self.on_odom),
            subscribe(ctx.session, keys.sim_scan, LaserScan, self.on_scan),
        ]
        self.servers = [
            QueryServer(ctx.session, keys.mapping_srv_map, None, self.on_map),
            QueryServer(ctx.session, keys.mapping_srv_save, SaveMapRequest, self.on_save),
            QueryServer(ctx.session, keys.mapping_srv_state, None, self.on_state),
        ]

    # ------------------------------------------------------------ callbacks
    def on_odom(self, message: Odometry) -> None:
        if self.odom.add(message.stamp, message.epoch, SE2.from_pose(message.pose.pose)):
            self.ctx.log.warning(
                "odometry epoch changed to %d: the driver restarted; re-anchoring the SLAM",
                message.epoch,
            )
        with self.odom_arrived:
            self.odom_arrived.notify_all()

    def on_scan(self, message: LaserScan) -> None:
        self.scan_meter.tick()
        self.slot.put(message)

    def on_map(self, _request: None) -> OccupancyGrid:
        message = self.map_message
        if message is None:
            raise AmberError("no map yet: no scan processed", code="no_map")
        return message

    def on_state(self, _request: None) -> MappingState:
        return self._state_snapshot()

    def on_save(self, request: SaveMapRequest) -> SaveMapReply:
        path = Path(request.path)
        if path.suffix not in (".yaml", ".yml"):
            raise AmberError(f"save path must end in .yaml, got {path}", code="invalid_path")
        with self.lock:
            if self.slam.graph is None:
                raise AmberError("no map yet: no scan processed", code="no_map")
            self.slam.rebuild_grid()
            grid = self.slam.occupancy_map()
            stats = self.slam.stats
            keyframes, loops = stats.keyframes, stats.loop_closures
        path.parent.mkdir(parents=True, exist_ok=True)
        image = save_map(grid, path, image_format=request.image_format)
        free, occupied, _ = grid.counts()
        self.ctx.log.info("saved %s (%dx%d cells)", path, grid.width, grid.height)
        return SaveMapReply(
            yaml_path=str(path),
            image_path=str(image),
            width=grid.width,
            height=grid.height,
            resolution=grid.resolution,
            free_cells=free,
            occupied_cells=occupied,
            keyframes=keyframes,
            loop_closures=loops,
        )

    def _state_snapshot(self) -> MappingState:
        stats = self.slam.stats
        recent = stats.update_ms[-2000:]
        s = self.state
        return MappingState(
            stamp=max(0.0, s.stamp),
            scans=stats.scans,
            keyframes=stats.keyframes,
            loop_closures=stats.loop_closures,
            failed_matches=stats.failed_matches,
            update_ms_median=float(statistics.median(recent)) if recent else 0.0,
            exploration=s.exploration,
            goals_reached=s.goals_reached,
            goals_failed=s.goals_failed,
            explored_area_m2=s.explored_area_m2,
            exploration_sim_s=s.exploration_sim_s,
            detail=s.detail,
            frontier=s.frontier,
        )

    # ------------------------------------------------------------ SLAM worker
    def slam_worker(self) -> None:
        ctx = self.ctx
        next_map = -math.inf
        last_stamp = -math.inf
        restarts_seen = 0
        while not ctx.stop.is_set():
            message = self.slot.get(timeout=0.2)
            if message is None:
                continue
            stamp = message.stamp
            # (a stamp that goes back is a sim reset: process it)
            if last_stamp < stamp < last_stamp + self.config.scan_period_s:
                continue
            last_stamp = stamp

            def caught_up(stamp: float = stamp) -> bool:
                return self.odom.newest_stamp >= stamp or ctx.stop.is_set()

            with self.odom_arrived:
                self.odom_arrived.wait_for(caught_up, timeout=ODOM_WAIT_S)
            odom, restarts = self.odom.at(stamp)
            if odom is None:
                ctx.health.error("no odometry at the scan's stamp: scan dropped")
                continue
            scan = Scan(
                stamp,
                np.asarray(message.ranges, dtype=np.float64),
                message.angle_min,
                message.angle_increment,
                message.range_min,
                message.range_max,
            )
            try:
                with self.lock:
                    if restarts != restarts_seen:
                        restarts_seen = restarts
                        self.slam.restart_odometry()
                    update = self.slam.process(scan, odom)
                    publish_map = (
                        stamp >= next_map or stamp < next_map - 2 * self.config.publish_period_s
                    )
                    grid = self.slam.occupancy_map() if publish_map else None
            except Exception as exc:  # keep the service alive; report the bug
                ctx.log.exception("SLAM update failed")
                ctx.health.error(f"internal_error: {exc}")
                continue
            self.pose_pub.put(pose_message(stamp, update.pose, update.covariance))
            self.pose_meter.tick()
            ctx.health.sim_time = stamp
            self.state.stamp = stamp
            if grid is not None:
                next_map = stamp + self.config.publish_period_s
                message_out = grid.to_message(stamp=stamp)
                self.map_pub.put(message_out)
                with self.map_ready:
                    self.map, self.map_message = grid, message_out
                    self.state.explored_area_m2 = explored_area_m2(grid)
                    self.map_ready.notify_all()
            if ctx.health.state != "ok":
                ctx.health.state = "ok"

    # ------------------------------------------------------------ explorer
    def _wait_map_after(self, stamp: float, wall_timeout: float) -> OccupancyMap | None:
        """The first map published at or after sim ``stamp``."""
        deadline = time.monotonic() + wall_timeout
        with self.map_ready:
            while not self.ctx.stop.is_set():
                m = self.map_message
                if m is not None and m.stamp >= stamp:
                    return self.map
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.map_ready.wait(min(left, 0.5))
        return None

    def explore_worker(self) -> None:
        ctx = self.ctx
        cfg = self.config.explore
        explorer = Explorer(cfg)
        client = ActionClient(ctx.session, ctx.keys.base_planner_navigate, NavigateResult)
        began: float | None = None
        planner_alive = ctx.keys.alive("base_planner")
        deadline = time.monotonic() + cfg.planner_wait_s
        while not ctx.stop.is_set() and not list(
            ctx.session.liveliness().get(planner_alive, timeout=2.0)
        ):
            if time.monotonic() > deadline:
                self.state.exploration = "failed"
                self.state.detail = "the base planner did not come up"
                return
            ctx.stop.wait(0.5)
        try:
            while not ctx.stop.is_set():
                grid = self._wait_map_after(max(0.0, self.clock.now()), wall_timeout=30.0)
                if grid is None:
                    continue
                with self.lock:
                    robot = self.slam.pose
                goal = explorer.next_goal(grid, robot)
                if goal is None:
                    done = explorer.failures_in_row < cfg.max_goal_failures
                    self.state.exploration = "done" if done else "failed"
                    self.state.detail = (
                        "no reachable goal expects new area"
                        if done
                        else f"{explorer.failures_in_row} goals failed in a row"
                    )
                    self.state.explored_area_m2 = explored_area_m2(grid)
                    ctx.log.info(
                        "exploration %s: %s; %.1f m² known free",
                        self.state.exploration,
                        self.state.detail,
                        self.state.explored_area_m2,
                    )
                    break
                if began is None:
                    began = self.clock.now()
                self.state.exploration = "exploring"
                ok = self._navigate(client, goal)
                explorer.report(goal, ok, grid)
                if ok:
                    self.state.goals_reached += 1
                else:
                    self.state.goals_failed += 1
                self.state.exploration_sim_s = max(0.0, self.clock.now() - began)
                try:
                    self.clock.sleep(cfg.settle_s, wall_timeout=30.0)
                except TimeoutExpired:
                    continue
        except Exception as exc:  # report, keep SLAM running
            ctx.log.exception("exploration failed")
            self.state.exploration = "failed"
            self.state.detail = f"internal_error: {exc}"
        if began is not None:
            self.state.exploration_sim_s = max(0.0, self.clock.now() - began)

    def _navigate(self, client: ActionClient[NavigateResult], goal: ExploreGoal) -> bool:
        ctx = self.ctx
        cfg = self.config.explore
        g = goal.pose
        self.state.frontier = f"({goal.frontier.centroid[0]:.2f}, {goal.frontier.centroid[1]:.2f})"
        ctx.log.info(
            "goal (%.2f, %.2f, %.2f) expecting %.2f m² of unknown around %s",
            g.x,
            g.y,
            g.yaw,
            len(goal.frontier.cells) * self.config.grid.resolution_m**2,
            self.state.frontier,
        )
        request = NavigateGoal(
            frame_id="map",
            goal=g.to_pose(),
            xy_tolerance=cfg.xy_tolerance_m,
            yaw_tolerance=cfg.yaw_tolerance_rad,
            timeout=cfg.goal_timeout_s,
        )
        try:
            goal_id = client.send(request)
            rtf = max(self.clock.real_time_factor, 0.05)
            status = client.wait(goal_id, timeout=cfg.goal_timeout_s / rtf + 60.0)
        except AmberError as exc:
            ctx.log.warning("goal failed: %s: %s", exc.code, exc.message)
            return False
        if status.state != "succeeded":
            ctx.log.warning("goal %s: %s %s", status.state, status.error_code, status.error_message)
            return False
        return True


def _body(ctx: NodeContext) -> None:
    node = MappingNode(ctx)
    ctx.log.info(
        "mapping: start pose (%.3f, %.3f, %.3f), %.3f m cells%s",
        *ctx.args.initial_pose,
        node.config.grid.resolution_m,
        ", exploring" if ctx.args.explore else "",
    )
    threads = [threading.Thread(target=node.slam_worker, name="mapping-slam", daemon=True)]
    if ctx.args.explore:
        threads.append(
            threading.Thread(target=node.explore_worker, name="mapping-explore", daemon=True)
        )
    for thread in threads:
        thread.start()
    # ready to serve: the queryables exist; "degraded" until the first scan is mapped
    ctx.health.state = "degraded"
    ctx.health.error("waiting for the first scan")
    try:
        while not ctx.stop.wait(0.5):
            if ctx.health.state == "ok" and ctx.health.last_error == "waiting for the first scan":
                ctx.health.last_error = ""
    finally:
        node.slot.close()
        for thread in threads:
            thread.join(timeout=2.0)
        for subscriber in node.subscribers:
            subscriber.undeclare()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the mapping node; returns the exit code."""
    return run_node(SERVICE, argv, _body, add_args=_add_args, description=__doc__ or "")


if __name__ == "__main__":
    raise SystemExit(main())
