"""``amber service localization``: map server + AMCL on the bus.

Subscribes ``sim/scan`` and ``sim/odom``; publishes ``localization/pose``
(``PoseWithCovariance`` in ``map``, stamped with the scan's stamp, one per processed
scan) and ``localization/particles`` (``PoseArray``, about 1 Hz of sim time); serves
``localization/srv/set_pose`` and ``localization/srv/map``.

Zenoh callbacks only buffer: odometry goes into the stamp buffer, scans into a
one-slot queue that a worker thread drains. If the worker falls behind, older scans are
dropped in favour of the newest one (a late pose is worth less than a fresh one); drops
are counted in the status rates.
"""

from __future__ import annotations

import argparse
import math
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from amber.common.bus import QueryServer, publisher_for, subscribe
from amber.common.errors import ConfigError
from amber.common.geometry import SE2, quaternion_to_yaw
from amber.common.mailbox import LatestSlot
from amber.common.messages.core import (
    LaserScan,
    OccupancyGrid,
    Odometry,
)
from amber.common.messages.localization import SetPoseReply, SetPoseRequest
from amber.common.node import NodeContext, run_node
from amber.common.occupancy import load_map
from amber.common.params import add_params_args, params_from_args
from amber.common.topics import topic
from amber.services.localization.errors import LocalizationError
from amber.services.localization.last_pose import StoredPose, load_pose, save_pose
from amber.services.localization.params import LocalizationParams
from amber.services.localization.service import (
    DEFAULT_INITIAL_STD,
    LocalizationCore,
    map_to_odom_message,
)

SERVICE = "localization"


def _add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--map", required=True, help="map_server YAML (e.g. maps/default_room.yaml)"
    )
    start = parser.add_mutually_exclusive_group()
    start.add_argument(
        "--initial-pose",
        nargs=3,
        type=float,
        metavar=("X", "Y", "YAW"),
        help="initial pose in map (m, m, rad)",
    )
    start.add_argument(
        "--global",
        dest="global_localization",
        action="store_true",
        help="start with global localisation",
    )
    add_params_args(parser, SERVICE)
    parser.add_argument("--seed", type=int, help="filter RNG seed (params: seed)")
    parser.add_argument(
        "--pose-file",
        type=Path,
        help="keep the last pose here and start from it if it exists (overrides "
        "--initial-pose: a restart resumes where the robot is)",
    )


def _body(ctx: NodeContext) -> None:
    args = ctx.args
    if not Path(args.map).is_file():
        raise ConfigError(f"map file not found: {args.map}")
    grid = load_map(args.map)
    params = params_from_args(args, SERVICE, LocalizationParams, {"seed": args.seed})
    core = LocalizationCore(grid, params.amcl, options=params.core, seed=params.seed)
    if args.initial_pose is not None and not all(math.isfinite(v) for v in args.initial_pose):
        raise ConfigError("--initial-pose must be finite")

    def start_from_arguments() -> None:
        if args.initial_pose is not None:
            x, y, yaw = args.initial_pose
            core.filter.set_pose(SE2(x, y, yaw), np.diag(np.square(DEFAULT_INITIAL_STD)))
        elif args.global_localization:
            core.filter.set_global()

    stored = load_pose(args.pose_file) if args.pose_file is not None else None
    if stored is not None:
        ctx.log.info(
            "starting from the stored pose (%.3f, %.3f, %.3f) of sim t=%.1f s",
            stored.x,
            stored.y,
            stored.yaw,
            stored.stamp,
        )
        core.filter.set_pose(
            SE2(stored.x, stored.y, stored.yaw), np.diag(np.square(DEFAULT_INITIAL_STD))
        )
    else:
        start_from_arguments()
    ctx.log.info(
        "map %s: %dx%d cells at %.3f m", args.map, grid.width, grid.height, grid.resolution
    )

    keys = ctx.keys
    pose_pub = publisher_for(ctx.session, keys.robot, topic("localization/pose"))
    particles_pub = publisher_for(ctx.session, keys.robot, topic("localization/particles"))
    map_to_odom_pub = publisher_for(ctx.session, keys.robot, topic("localization/map_to_odom"))
    map_message = grid.to_message()
    slot = LatestSlot[LaserScan]()
    odom_arrived = threading.Condition()
    scan_meter = ctx.health.meter("scan_in")
    pose_meter = ctx.health.meter("pose_out")
    drop_meter = ctx.health.meter("scan_dropped")

    def on_odom(message: Odometry) -> None:
        core.on_odometry(message)
        with odom_arrived:
            odom_arrived.notify_all()

    def on_scan(message: LaserScan) -> None:
        scan_meter.tick()
        slot.put(message)

    def on_set_pose(request: SetPoseRequest) -> SetPoseReply:
        reply = core.set_pose(request)
        ctx.log.info("set_pose: %s", reply.detail)
        ctx.health.last_error = ""
        return reply

    def on_map(_request: None) -> OccupancyGrid:
        return map_message

    def worker() -> None:
        nonlocal stored
        next_particles = -math.inf
        next_save = -math.inf
        while not ctx.stop.is_set():
            scan = slot.get(timeout=0.2)
            if scan is None:
                continue
            stamp = scan.stamp
            if stored is not None:
                # checked once, on the first scan
                if stamp < stored.stamp:
                    # the sim restarted since the pose was stored: the robot is back
                    # at its start, so the stored pose is wrong
                    ctx.log.warning(
                        "sim time %.1f s is before the stored pose's %.1f s: using the start pose",
                        stamp,
                        stored.stamp,
                    )
                    start_from_arguments()
                stored = None

            def odom_caught_up(stamp: float = stamp) -> bool:
                return core.odom_ready(stamp) or ctx.stop.is_set()

            with odom_arrived:
                odom_arrived.wait_for(odom_caught_up, timeout=params.odom_wait)
            try:
                pose = core.process_scan(scan)
            except LocalizationError as exc:
                ctx.health.error(f"{exc.code}: {exc.message}")
                continue
            except Exception as exc:  # keep the service alive; report the bug
                ctx.log.exception("scan update failed")
                ctx.health.error(f"internal_error: {exc}")
                continue
            ctx.health.sim_time = scan.stamp
            if pose is None:
                drop_meter.tick()
                continue
            pose_pub.put(pose)
            if core.map_to_odom is not None:
                map_to_odom_pub.put(map_to_odom_message(core.map_to_odom, scan.stamp))
            pose_meter.tick()
            if args.pose_file is not None and scan.stamp >= next_save:
                p = pose.pose.pose
                save_pose(
                    args.pose_file,
                    StoredPose(
                        p.position.x, p.position.y, quaternion_to_yaw(p.orientation), scan.stamp
                    ),
                )
                next_save = scan.stamp + params.pose_save_period
            ctx.health.state = "ok"
            if (
                scan.stamp >= next_particles
                or scan.stamp < next_particles - 2 * params.particles_period
            ):
                particles_pub.put(core.particles_message(scan.stamp))
                next_particles = scan.stamp + params.particles_period

    subscribers = [
        subscribe(ctx.session, keys.sim_odom, Odometry, on_odom),
        subscribe(ctx.session, keys.sim_scan, LaserScan, on_scan),
    ]
    servers = [
        QueryServer(ctx.session, keys.localization_srv_set_pose, SetPoseRequest, on_set_pose),
        QueryServer(ctx.session, keys.localization_srv_map, None, on_map),
    ]
    thread = threading.Thread(target=worker, name="localization-worker", daemon=True)
    thread.start()
    ctx.health.state = "ok" if core.filter.initialized else "degraded"
    if not core.filter.initialized:
        ctx.health.error("no initial pose: waiting for set_pose")
    try:
        while not ctx.stop.wait(0.5):
            pass
    finally:
        slot.close()
        thread.join(timeout=2.0)
        for subscriber in subscribers:
            subscriber.undeclare()
        del servers


def main(argv: Sequence[str] | None = None) -> int:
    """Run the localization node; returns the exit code."""
    return run_node(SERVICE, argv, _body, add_args=_add_args, description=__doc__ or "")


if __name__ == "__main__":
    raise SystemExit(main())
