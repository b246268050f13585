"""``amber service sim``: the MuJoCo simulation on the bus.

Publishes (rates in sim time, from :class:`~amber.services.sim.core.SimConfig`):
``sim/clock`` (100 Hz), ``sim/scan`` (``--lidar-hz``, default 20), ``sim/odom`` (50),
``sim/joint_states`` (50), ``sim/ground_truth`` (50), ``sim/radiation`` (10, dwell 0.1 s:
sum consecutive readings' counts for longer dwells), ``sim/points`` and ``sim/points_mast``
(2, one per depth camera of ``amber.common.robot.DEPTH_SENSORS``), ``sim/safety``
(10: protective stop and true-geometry clearance, evaluation only).

Subscribes ``sim/cmd/base_velocity`` (``Twist``; the base brakes to rest if none arrives
for 0.5 sim s) and ``sim/cmd/arm_trajectory`` (``JointTrajectory``, published: rejected
ones are logged). ``sim/cmd/arm_trajectory`` is also a queryable that replies ``Ack`` or an
error reply with the rejection code. ``sim/srv/control`` takes a ``ControlRequest``
(pause, resume, reset, set_rtf, status, unlock_protective_stop) and replies ``ControlReply``.

The sim thread is the node's main thread; Zenoh callbacks only store the latest command
(:class:`~amber.services.sim.runner.CommandInbox`), query workers wait for the sim thread.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from pathlib import Path
from typing import Any

import msgspec

from amber.common.bus import QueryServer, TypedPublisher, publisher_for, subscribe
from amber.common.clock import parse_real_time_factor
from amber.common.errors import ConfigError
from amber.common.messages.core import (
    Ack,
    ControlReply,
    ControlRequest,
    JointTrajectory,
    PaceHold,
    PoseWithCovariance,
    Twist,
)
from amber.common.node import NodeContext, run_node
from amber.common.params import add_params_args, params_from_args
from amber.common.topics import published_by
from amber.common.world import load_world
from amber.services.sim.adapt import AdaptiveRate, PaceHolds
from amber.services.sim.core import MAX_LIDAR_HZ, SimConfig, Simulation
from amber.services.sim.errors import SimError
from amber.services.sim.runner import CommandInbox, Pacer, SimRunner
from amber.services.sim.state_file import SAVE_PERIOD_S, SimState, load_state, save_state

log = logging.getLogger("amber.sim")

REPO_ROOT = Path(__file__).resolve().parents[5]
"""The checkout this service runs from, when it is installed editable from one."""

PAUSED_CLOCK_PERIOD_S = 0.1
"""While paused, the clock (with ``paused`` set) is republished every this many wall s."""


def resolve_world(path: Path) -> Path:
    """``path`` as given, else relative to the repository (``worlds/x.toml`` from anywhere)."""
    if path.exists() or path.is_absolute():
        return path
    candidate = REPO_ROOT / path
    return candidate if candidate.exists() else path


SERVICE = "sim"


def add_args(parser: argparse.ArgumentParser) -> None:
    """The sim's own flags."""
    parser.add_argument(
        "--world", type=Path, default=Path("worlds/default_room.toml"), help="world file"
    )
    add_params_args(parser, SERVICE)
    parser.add_argument(
        "--rtf",
        type=parse_real_time_factor,
        help="real-time factor: 1, N, 0 for as fast as possible, or max: adaptive, from "
        "adaptive.max_factor down to what the consumers keep up with (params: "
        "real_time_factor, adaptive)",
    )
    parser.add_argument("--seed", type=int, help="seed of every noise draw (params: seed)")
    parser.add_argument(
        "--lidar-hz", type=float, help=f"scan rate, Hz (≤ {MAX_LIDAR_HZ:g}; params: lidar_hz)"
    )
    parser.add_argument("--timestep", type=float, help="physics step, s (params: timestep)")
    parser.add_argument(
        "--noiseless", action="store_true", help="turn off lidar, odometry and depth noise (tests)"
    )
    parser.add_argument(
        "--state-file",
        type=Path,
        help="keep the robot's state (clock, base pose, arm joints) here and, if it exists, "
        "continue from it: a restarted sim finds the robot where it was",
    )


def config_from_args(args: argparse.Namespace) -> SimConfig:
    """The :class:`SimConfig` of the params file with the flags on top (``--rtf max``:
    adaptation on, starting at ``adaptive.max_factor``)."""
    rtf_max = args.rtf is not None and math.isinf(args.rtf)
    if args.rtf is not None and not rtf_max and not (math.isfinite(args.rtf) and args.rtf >= 0.0):
        raise ConfigError(f"--rtf must be >= 0, got {args.rtf}")
    config = params_from_args(
        args,
        SERVICE,
        SimConfig,
        {
            "timestep": args.timestep,
            "lidar_hz": args.lidar_hz,
            "real_time_factor": None if rtf_max else args.rtf,
            "seed": args.seed,
            "adaptive.enabled": True if rtf_max else None,
        },
    )
    if rtf_max:
        config = msgspec.structs.replace(config, real_time_factor=config.adaptive.max_factor)
    if args.noiseless:
        config = config.noiseless()
    return config.validate()


class SimNode:
    """The sim thread's loop plus the handlers the bus calls."""

    def __init__(self, ctx: NodeContext, sim: Simulation, state_file: Path | None = None) -> None:
        self.ctx = ctx
        self.sim = sim
        self.state_file = state_file
        keys = ctx.keys
        session = ctx.session
        # The sim's streams, named as SimRunner emits them (the keys' last part).
        self.publishers: dict[str, TypedPublisher[Any]] = {
            topic.short: publisher_for(session, keys.robot, topic) for topic in published_by("sim")
        }
        self.meters = {name: ctx.health.meter(name) for name in self.publishers}
        self.runner = SimRunner(sim, self.emit)
        self.pacer = Pacer(sim.config.real_time_factor)
        self.inbox = CommandInbox()
        self.trajectories_rejected = 0
        adaptive = sim.config.adaptive
        self.adapt = (
            AdaptiveRate(adaptive, sim.config.real_time_factor or adaptive.max_factor)
            if adaptive.enabled
            else None
        )
        if self.adapt is not None:
            self.runner.real_time_factor = self.adapt.factor
            self.pacer.set_rate(self.adapt.factor, sim.time)
        self.holds = PaceHolds(sim.config.pace_hold)
        self._next_hold_poll = -math.inf
        self._subscribers = [
            subscribe(session, keys.sim_cmd_base_velocity, Twist, self.on_twist),
            subscribe(session, keys.sim_cmd_pace, PaceHold, self.on_pace),
            subscribe(
                session, keys.sim_cmd_arm_trajectory, JointTrajectory, self.inbox.post_trajectory
            ),
        ]
        if self.adapt is not None:
            # Localisation's pose carries the stamp of the scan it came from: its lag.
            self._subscribers.append(
                subscribe(
                    session,
                    keys.localization_pose,
                    PoseWithCovariance,
                    self.on_pose,
                )
            )
        self._servers = [
            QueryServer(
                session, keys.sim_cmd_arm_trajectory, JointTrajectory, self.on_trajectory_query
            ),
            QueryServer(session, keys.sim_srv_control, ControlRequest, self.on_control),
            QueryServer(session, keys.sim_srv_unlock_protective_stop, None, self.on_unlock),
        ]

    # ------------------------------------------------------------ publishing
    def emit(self, name: str, message: msgspec.Struct) -> None:
        """Publish one produced message and count it."""
        self.publishers[name].put(message)
        self.meters[name].tick()
        if name == "clock":
            self.ctx.health.sim_time = self.sim.time

    # -------------------------------------------------------------- handlers
    def on_twist(self, twist: Twist) -> None:
        """Bus callback: hand the command to the sim thread; its stamp is the base
        planner's lag while the base is driven."""
        self.inbox.post_twist(twist)
        if self.adapt is not None:
            moving = twist.linear_x != 0.0 or twist.angular_z != 0.0
            self.adapt.observe("base_command", twist.stamp, time.monotonic(), active=moving)

    def on_pace(self, hold: PaceHold) -> None:
        """Bus callback: a service holds the sim at its hold factor, renews, or releases."""
        self.holds.hold(hold.source, hold.holding, hold.lease_s, time.monotonic())

    def on_pose(self, pose: PoseWithCovariance) -> None:
        """Bus callback: localisation's lag behind the scans."""
        assert self.adapt is not None
        self.adapt.observe("localization", pose.stamp, time.monotonic())

    def on_trajectory_query(self, trajectory: JointTrajectory) -> Ack:
        """Query worker: execute on the sim thread, reply Ack or raise the rejection."""
        end_time = self.inbox.call(lambda: self.sim.execute_trajectory(trajectory))
        return Ack(ok=True, detail=f"executing until t={end_time:.3f} s")

    def on_control(self, request: ControlRequest) -> ControlReply:
        """Query worker: apply a control request on the sim thread."""
        return self.inbox.call(lambda: self._control(request))

    def on_unlock(self, _request: None) -> ControlReply:
        """Query worker: ``sim/srv/unlock_protective_stop``."""
        return self.inbox.call(
            lambda: self._control(ControlRequest(command="unlock_protective_stop"))
        )

    def _control(self, request: ControlRequest) -> ControlReply:
        runner = self.runner
        if request.command == "pause":
            runner.paused = True
        elif request.command == "resume":
            runner.paused = False
            self.pacer.reanchor(self.sim.time)
        elif request.command == "reset":
            runner.reset()
            if self.adapt is not None:
                self.adapt.reset()
            self.pacer.reanchor(self.sim.time)
            log.info("reset to t=0")
        elif request.command == "unlock_protective_stop":
            if self.sim.protective_stop:
                log.info("protective stop unlocked: %s", self.sim.safety.state.fault)
            self.sim.unlock_protective_stop()
        elif request.command == "set_rtf":
            if request.real_time_factor is None:
                raise SimError("set_rtf needs real_time_factor", code="invalid_request")
            runner.real_time_factor = request.real_time_factor
            if self.adapt is not None:
                self.adapt.factor = request.real_time_factor
            self.pacer.set_rate(request.real_time_factor, self.sim.time)
            log.info("real-time factor set to %g", request.real_time_factor)
        return ControlReply(
            stamp=self.sim.time,
            paused=runner.paused,
            real_time_factor=runner.real_time_factor,
            protective_stop=self.sim.protective_stop,
        )

    def _drain(self) -> None:
        twist, trajectory, calls = self.inbox.take()
        if twist is not None:
            self.sim.set_base_velocity(twist.linear_x, twist.angular_z)
        if trajectory is not None:
            try:
                self.sim.execute_trajectory(trajectory)
            except SimError as exc:
                self.trajectories_rejected += 1
                log.warning("rejected arm trajectory (%s): %s", exc.code, exc.message)
                self.ctx.health.error(f"arm trajectory rejected: {exc.code}: {exc.message}")
        for function, future in calls:
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(function())
            except Exception as exc:  # the waiting query worker re-raises it
                future.set_exception(exc)

    # ----------------------------------------------------------------- state
    def restore(self) -> bool:
        """Continue from the state file if it holds a valid state; True if it did."""
        if self.state_file is None:
            return False
        state = load_state(self.state_file)
        if state is None:
            return False
        stamp = state.stamp + SAVE_PERIOD_S  # never before a stamp already published
        x, y, yaw = state.base
        self.runner.restore(stamp, (x, y, yaw), state.arm)
        log.info(
            "restarted from the stored state of t=%.2f s: clock at %.2f s, base (%.3f, %.3f, "
            "%.3f), arm %s; odometry epoch %d",
            state.stamp,
            stamp,
            x,
            y,
            yaw,
            [round(q, 3) for q in state.arm],
            self.sim.odometry_epoch,
        )
        return True

    def _save_state(self, path: Path) -> None:
        x, y, yaw = self.sim.base_pose()
        state = SimState(
            stamp=self.sim.time, base=[x, y, yaw], arm=self.sim.arm_positions().tolist()
        )
        try:
            save_state(path, state)
        except OSError as exc:  # a full or read-only disk must not stop the robot's driver
            self.ctx.health.error(f"cannot store the sim state in {path}: {exc}")

    # ------------------------------------------------------------------ loop
    def run(self) -> None:
        """The sim loop until ``ctx.stop``."""
        stop = self.ctx.stop
        runner = self.runner
        inbox = self.inbox
        self.ctx.health.state = "ok"
        log.info(
            "sim running: world %s, rtf %g, lidar %g Hz, timestep %g s",
            self.sim.world.name,
            runner.real_time_factor,
            self.sim.config.lidar_hz,
            self.sim.config.timestep,
        )
        self.pacer.reanchor(self.sim.time)
        last_paused_clock = 0.0
        next_save = -math.inf
        while not stop.is_set():
            if self.state_file is not None and self.sim.time >= next_save:
                self._save_state(self.state_file)
                next_save = self.sim.time + SAVE_PERIOD_S
            if inbox.pending:
                self._drain()
            if runner.paused:
                now = time.monotonic()
                if now - last_paused_clock >= PAUSED_CLOCK_PERIOD_S:
                    self.emit("clock", runner.clock_message())
                    last_paused_clock = now
                stop.wait(0.005)
                continue
            runner.step()
            now = time.monotonic()
            if now >= self._next_hold_poll:
                self._next_hold_poll = now + self.holds.config.poll_wall_s
                self._apply_holds(now)
            # A hold's pace says nothing about the consumers' lag at the factor it caps.
            if self.adapt is not None and runner.held_factor is None:
                self._adapt()
            self.pacer.wait(self.sim.time, stop)

    def _apply_holds(self, wall: float) -> None:
        base = self.runner.real_time_factor
        paced = self.holds.cap(base, wall)
        held = None if paced == base else paced
        if held != self.runner.held_factor:
            log.debug("pace %s: %g sim s per wall s", "held" if held else "released", paced)
        self.runner.held_factor = held
        if paced != self.pacer.real_time_factor:
            self.pacer.set_rate(paced, self.sim.time)

    def _adapt(self) -> None:
        assert self.adapt is not None
        new = self.adapt.update(self.sim.time, time.monotonic())
        if new is not None:
            self.runner.real_time_factor = new
            self.pacer.set_rate(new, self.sim.time)
            log.debug("real-time factor adapted to %.2f", new)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``amber service sim``."""

    def body(ctx: NodeContext) -> None:
        config = config_from_args(ctx.args)
        world = load_world(resolve_world(ctx.args.world))
        sim = Simulation(world, config)
        node = SimNode(ctx, sim, ctx.args.state_file)
        node.restore()
        node.run()

    return run_node(SERVICE, argv, body, add_args=add_args, description=__doc__ or "")


if __name__ == "__main__":
    raise SystemExit(main())
