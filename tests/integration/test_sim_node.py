"""The sim as its own process on a real Zenoh session.

Rates are measured in sim time from message stamps; waits are on conditions (with wall
timeouts), never fixed sleeps.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh

from amber.common.bus import TypedPublisher, call, subscribe
from amber.common.errors import RemoteError
from amber.common.messages.core import (
    Ack,
    Clock,
    ControlReply,
    ControlRequest,
    JointState,
    JointTrajectory,
    JointTrajectoryPoint,
    LaserScan,
    Odometry,
    Twist,
)
from amber.common.robot import ARM_HOME, ARM_JOINTS, BASE

pytestmark = pytest.mark.integration

RTF = "4"  # faster than real time; every check is in sim time, so the factor does not matter


class Recorder:
    """Keeps every decoded message of one key (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.messages: list[Any] = []

    def __call__(self, message: Any) -> None:
        with self._lock:
            self.messages.append(message)

    def snapshot(self) -> list[Any]:
        with self._lock:
            return list(self.messages)

    def wait(self, predicate: Callable[[list[Any]], bool], timeout: float = 30.0) -> list[Any]:
        """Poll until ``predicate(messages)`` holds (wall ``timeout``)."""
        deadline = time.monotonic() + timeout
        while True:
            snapshot = self.snapshot()
            if predicate(snapshot):
                return snapshot
            if time.monotonic() > deadline:
                raise AssertionError(f"condition not met; {len(snapshot)} messages")
            time.sleep(0.02)  # polling interval, not a fixed wait for an effect


def start_sim(stack: Any, *args: str) -> Any:
    proc = stack.start("sim", "--rtf", RTF, "--seed", "3", *args)
    stack.wait_alive("sim", timeout=60)
    return proc


def measured_rate(stamps: list[float]) -> float:
    return (len(stamps) - 1) / (stamps[-1] - stamps[0])


def test_streams_arrive_at_configured_rates_and_plain_msgpack_reads_a_scan(stack: Any) -> None:
    recorders = {name: Recorder() for name in ("scan", "odom", "joint_states", "clock")}
    types = {"scan": LaserScan, "odom": Odometry, "joint_states": JointState, "clock": Clock}
    keys = {
        "scan": stack.keys.sim_scan,
        "odom": stack.keys.sim_odom,
        "joint_states": stack.keys.sim_joint_states,
        "clock": stack.keys.sim_clock,
    }
    subscribers = [subscribe(stack.session, keys[n], types[n], recorders[n]) for n in recorders]
    raw: list[bytes] = []
    raw_subscriber = stack.session.declare_subscriber(
        stack.keys.sim_scan, lambda sample: raw.append(bytes(sample.payload.to_bytes()))
    )
    start_sim(stack, "--lidar-hz", "25")
    # Collect at least 3 sim seconds of every stream.
    recorders["odom"].wait(lambda m: len(m) > 1 and m[-1].stamp - m[0].stamp >= 3.0, timeout=60)
    expected = {"scan": 25.0, "odom": 50.0, "joint_states": 50.0, "clock": 100.0}
    for name, rate in expected.items():
        stamps = [m.stamp for m in recorders[name].snapshot()]
        assert measured_rate(stamps) == pytest.approx(rate, rel=0.02), name
        gaps = np.diff(stamps)
        assert np.all(gaps < 1.5 / rate), f"{name} dropped messages: max gap {gaps.max():.3f} s"
    scan = recorders["scan"].snapshot()[-1]
    assert scan.frame_id == "lidar" and len(scan.ranges) == 1081
    joint_state = recorders["joint_states"].snapshot()[-1]
    assert joint_state.name[:6] == list(ARM_JOINTS)
    np.testing.assert_allclose(joint_state.position[:6], ARM_HOME, atol=0.01)

    # A plain msgpack client (no schema) reads a scan.
    decoded = msgpack.unpackb(raw[-1])
    assert decoded["frame_id"] == "lidar"
    assert len(decoded["ranges"]) == 1081
    assert decoded["angle_increment"] == pytest.approx(math.radians(0.25))
    finite = [r for r in decoded["ranges"] if math.isfinite(r)]
    assert finite and 0.1 < min(finite) < 30.0
    del subscribers, raw_subscriber


def test_velocity_command_moves_the_base_and_silence_stops_it(stack: Any) -> None:
    truth = Recorder()
    odometry = Recorder()
    subscribers = [
        subscribe(stack.session, stack.keys.sim_ground_truth, Odometry, truth),
        subscribe(stack.session, stack.keys.sim_odom, Odometry, odometry),
    ]
    start_sim(stack)
    first = truth.wait(lambda m: len(m) > 0)[0]
    x0 = first.pose.pose.position.x
    publisher = TypedPublisher(stack.session, stack.keys.sim_cmd_base_velocity, Twist)
    # Command 0.3 m/s (re-sent as a planner would) until the base has covered 0.3 m.
    deadline = time.monotonic() + 30.0
    while truth.snapshot()[-1].pose.pose.position.x - x0 < 0.3:
        publisher.put(Twist(linear_x=0.3, angular_z=0.0))
        assert time.monotonic() < deadline, "base did not move"
        time.sleep(0.02)  # command period (20 Hz wall), as a controller would
    publisher.put(Twist(linear_x=0.3, angular_z=0.0))
    silence_from = truth.snapshot()[-1].stamp  # sim time at (or just after) the last command
    moving = truth.snapshot()[-1].twist.twist.linear.x
    assert moving == pytest.approx(0.3, abs=0.02)
    assert (
        odometry.snapshot()[-1].pose.pose.position.x
        > odometry.snapshot()[0].pose.pose.position.x + 0.2
    )
    messages = truth.wait(lambda m: m[-1].stamp > silence_from + 2.0)
    after = [m for m in messages if m.stamp > silence_from]
    # The watchdog fires 0.5 sim s after the last command (not before), then brakes hard.
    still_moving = [m for m in after if m.stamp < silence_from + 0.45]
    assert all(m.twist.twist.linear.x > 0.25 for m in still_moving)
    at_rest = [m for m in after if abs(m.twist.twist.linear.x) < 0.005]
    stopped_at = at_rest[0].stamp
    brake = 0.3 / (BASE.max_linear_accel * 2.5)
    assert stopped_at - silence_from < 0.5 + brake + 0.1, (
        f"stopped {stopped_at - silence_from:.2f} s after"
    )
    # ... and it stays at rest.
    assert all(abs(m.twist.twist.linear.x) < 0.005 for m in after if m.stamp > stopped_at + 0.2)
    del subscribers


def test_arm_trajectory_is_acknowledged_and_executed(stack: Any) -> None:
    joints = Recorder()
    subscriber = subscribe(stack.session, stack.keys.sim_joint_states, JointState, joints)
    start_sim(stack)
    current = np.array(joints.wait(lambda m: len(m) > 0)[-1].position[:6])
    goal = current + np.array([0.4, 0.3, -0.3, 0.2, 0.5, -0.4])
    trajectory = JointTrajectory(
        joint_names=list(ARM_JOINTS),
        points=[
            JointTrajectoryPoint(
                positions=(current + f * (goal - current)).tolist(),
                time_from_start=float(0.5 + 1.5 * f),
            )
            for f in np.linspace(0.0, 1.0, 7)
        ],
    )
    reply = call(stack.session, stack.keys.sim_cmd_arm_trajectory, trajectory, Ack, timeout=10.0)
    assert reply.ok
    joints.wait(lambda m: np.max(np.abs(np.array(m[-1].position[:6]) - goal)) < 0.005, timeout=30)

    # Too fast: rejected with a code, and the arm stays where it is.
    too_fast = JointTrajectory(
        joint_names=list(ARM_JOINTS),
        points=[JointTrajectoryPoint(positions=(goal + 1.0).tolist(), time_from_start=0.1)],
    )
    with pytest.raises(RemoteError) as info:
        call(stack.session, stack.keys.sim_cmd_arm_trajectory, too_fast, Ack, timeout=10.0)
    assert info.value.code == "velocity_limit"

    # Published (not queried) trajectories are executed too.
    back = JointTrajectory(
        joint_names=list(ARM_JOINTS),
        points=[JointTrajectoryPoint(positions=current.tolist(), time_from_start=2.0)],
    )
    TypedPublisher(stack.session, stack.keys.sim_cmd_arm_trajectory, JointTrajectory).put(back)
    joints.wait(
        lambda m: np.max(np.abs(np.array(m[-1].position[:6]) - current)) < 0.005, timeout=30
    )
    del subscriber


def test_malformed_commands_are_rejected_logged_and_the_sim_keeps_running(stack: Any) -> None:
    clock = Recorder()
    subscriber = subscribe(stack.session, stack.keys.sim_clock, Clock, clock)
    proc = start_sim(stack)
    clock.wait(lambda m: len(m) > 0)
    garbage = [
        b"\xc1not msgpack",
        msgpack.packb({"version": 1, "linear_x": "fast"}),
        msgpack.packb({"version": 1, "linear_x": float("nan"), "angular_z": 0.0}),
        msgpack.packb({"version": 99}),
    ]
    keys = stack.keys
    for payload in garbage:
        stack.session.put(keys.sim_cmd_base_velocity, payload)
        stack.session.put(keys.sim_cmd_arm_trajectory, payload)
    # Queries get an error reply carrying the codec's code.
    for key in (keys.sim_cmd_arm_trajectory, keys.sim_srv_control):
        for payload in garbage:
            replies = list(
                stack.session.get(
                    key, payload=payload, consolidation=zenoh.ConsolidationMode.NONE, timeout=10.0
                )
            )
            assert len(replies) == 1 and replies[0].err is not None, key
            assert msgpack.unpackb(replies[0].err.payload.to_bytes())["code"] == "invalid_message"
    # A well-formed but impossible command is refused too (published: logged).
    stack.session.put(
        keys.sim_cmd_arm_trajectory,
        msgpack.packb({"version": 1, "joint_names": ["nope"], "points": [{"positions": [0.0]}]}),
    )

    def logged_everything() -> bool:
        log = proc.log()
        return (
            log.count(f"rejected malformed payload on {keys.sim_cmd_base_velocity}") >= len(garbage)
            and log.count(f"rejected malformed payload on {keys.sim_cmd_arm_trajectory}")
            >= 2 * len(garbage)
            and log.count(f"rejected malformed payload on {keys.sim_srv_control}") >= len(garbage)
            and "rejected arm trajectory (unknown_joint)" in log
        )

    deadline = time.monotonic() + 20.0
    while not logged_everything():
        assert time.monotonic() < deadline, proc.log()[-3000:]
        time.sleep(0.05)  # polling the log file
    # Still running: the clock advances and a valid control query is answered.
    before = clock.snapshot()[-1].stamp
    clock.wait(lambda m: m[-1].stamp > before + 0.5)
    status = call(
        stack.session, keys.sim_srv_control, ControlRequest(command="status"), ControlReply
    )
    assert status.stamp > before and not status.paused
    assert proc.alive()
    del subscriber


def test_pause_resume_rtf_and_reset(stack: Any) -> None:
    clock = Recorder()
    subscriber = subscribe(stack.session, stack.keys.sim_clock, Clock, clock)
    start_sim(stack)
    clock.wait(lambda m: len(m) > 0 and m[-1].stamp > 1.0)
    key = stack.keys.sim_srv_control
    paused = call(stack.session, key, ControlRequest(command="pause"), ControlReply)
    assert paused.paused
    frozen = clock.wait(lambda m: m[-1].paused)[-1].stamp
    # While paused the clock is re-published with paused set, and time stands still.
    count = len(clock.snapshot())
    clock.wait(lambda m: len(m) >= count + 3)
    assert all(m.stamp == pytest.approx(frozen, abs=1e-9) for m in clock.snapshot()[count:])
    resumed = call(stack.session, key, ControlRequest(command="resume"), ControlReply)
    assert not resumed.paused
    clock.wait(lambda m: m[-1].stamp > frozen + 0.5)
    fast = call(
        stack.session, key, ControlRequest(command="set_rtf", real_time_factor=0.0), ControlReply
    )
    assert fast.real_time_factor == 0.0
    clock.wait(lambda m: m[-1].real_time_factor == 0.0)
    with pytest.raises(RemoteError):
        call(stack.session, key, ControlRequest(command="set_rtf"), ControlReply)
    reset = call(stack.session, key, ControlRequest(command="reset"), ControlReply)
    assert reset.stamp < 0.1
    del subscriber
