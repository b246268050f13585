"""Sim + localization as separate processes over Zenoh: the pose follows ground truth."""

from __future__ import annotations

import bisect
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from amber.common.bus import TypedPublisher, call, subscribe
from amber.common.clock import Rate, SimClock
from amber.common.errors import RemoteError, ServiceUnavailable
from amber.common.geometry import SE2, quaternion_to_yaw, wrap_angle
from amber.common.messages.core import (
    Clock,
    OccupancyGrid,
    Odometry,
    PoseArray,
    PoseWithCovariance,
    TransformStamped,
    Twist,
)
from amber.common.messages.localization import SetPoseReply, SetPoseRequest
from amber.common.occupancy import load_map

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.integration

DRIVE_S = 15.0
"""Sim seconds of driving."""


class Recorder:
    """Thread-safe list of (stamp, pose) pairs from a subscription."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.stamps: list[float] = []
        self.poses: list[SE2] = []

    def add(self, stamp: float, pose: SE2) -> None:
        with self.lock:
            if self.stamps and stamp <= self.stamps[-1]:
                return
            self.stamps.append(stamp)
            self.poses.append(pose)

    def at(self, stamp: float, max_gap: float = 0.045) -> SE2 | None:
        """Pose interpolated at ``stamp``; None outside the record or where the bracketing
        samples are more than ``max_gap`` s apart (a publisher may drop samples under
        load, and interpolating a curve across a gap is not the truth)."""
        with self.lock:
            i = bisect.bisect_left(self.stamps, stamp)
            if i == 0 or i >= len(self.stamps):
                return self.poses[i] if i < len(self.stamps) and self.stamps[i] == stamp else None
            t0, t1 = self.stamps[i - 1], self.stamps[i]
            p0, p1 = self.poses[i - 1], self.poses[i]
        if t1 - t0 > max_gap:
            return None
        f = (stamp - t0) / (t1 - t0)
        return SE2(
            p0.x + f * (p1.x - p0.x),
            p0.y + f * (p1.y - p0.y),
            p0.yaw + f * wrap_angle(p1.yaw - p0.yaw),
        )


def _se2(message: PoseWithCovariance | Odometry) -> SE2:
    pose = message.pose.pose
    return SE2(pose.position.x, pose.position.y, quaternion_to_yaw(pose.orientation))


def _wait(predicate, timeout: float) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    event = threading.Event()
    while not predicate():
        if time.monotonic() > deadline:
            return False
        event.wait(0.05)  # polling interval for a condition, not a fixed delay
    return True


def test_pose_follows_ground_truth_while_driving(stack) -> None:  # type: ignore[no-untyped-def]
    keys = stack.keys
    truth, estimate, odometry = Recorder(), Recorder(), Recorder()
    particles: list[PoseArray] = []
    transforms: list[TransformStamped] = []
    clock = SimClock()
    subs = [
        subscribe(
            stack.session, keys.sim_ground_truth, Odometry, lambda m: truth.add(m.stamp, _se2(m))
        ),
        subscribe(
            stack.session,
            keys.localization_pose,
            PoseWithCovariance,
            lambda m: estimate.add(m.stamp, _se2(m)),
        ),
        subscribe(stack.session, keys.localization_particles, PoseArray, particles.append),
        subscribe(
            stack.session, keys.localization_map_to_odom, TransformStamped, transforms.append
        ),
        subscribe(stack.session, keys.sim_odom, Odometry, lambda m: odometry.add(m.stamp, _se2(m))),
        subscribe(stack.session, keys.sim_clock, Clock, clock.on_clock),
    ]
    stack.start("sim", "--world", "worlds/default_room.toml", "--rtf", "3")
    stack.start(
        "localization", "--map", "maps/default_room.yaml", "--initial-pose", "3.0", "2.5", "0.0"
    )
    stack.wait_alive("sim")
    stack.wait_alive("localization")
    assert _wait(lambda: len(estimate.stamps) > 5, 30.0), "no localization/pose"

    # Drive a circle (r = 0.5 m, centre (3, 3)) clear of the obstacles by at least 0.16 m
    # whatever the heading (the chassis' circumscribed radius is 0.555 m); commands at 10 Hz
    # of sim time. (The earlier r = 0.75 m circle came within the chassis' reach of the box:
    # a contact there slipped the wheels.)
    command = TypedPublisher(stack.session, keys.sim_cmd_base_velocity, Twist)
    rate = Rate(clock, 10.0)
    start = clock.now()
    while clock.now() < start + DRIVE_S:
        command.put(Twist(stamp=clock.now(), frame_id="base_link", linear_x=0.3, angular_z=0.6))
        rate.sleep(wall_timeout=10.0)
    end = clock.now()
    command.put(Twist(stamp=end, frame_id="base_link", linear_x=0.0, angular_z=0.0))
    assert _wait(lambda: estimate.stamps and estimate.stamps[-1] >= end, 10.0), (
        f"last pose at {estimate.stamps[-1] if estimate.stamps else None}, drive ended at {end:.2f}, "
        f"sim now {clock.now():.2f}, {len(estimate.stamps)} poses"
    )
    for sub in subs:
        sub.undeclare()

    with estimate.lock:
        samples = [
            (t, p) for t, p in zip(estimate.stamps, estimate.poses) if start + 1.0 <= t <= end
        ]
    # Rate in sim time: the contract is >= 10 Hz. Every 20 Hz scan yields a pose unless the
    # worker falls behind (at 3x real time on a loaded 2-core machine it may drop some).
    assert len(samples) >= 10 * (end - start - 1.0), f"only {len(samples)} poses"
    errors = []
    for stamp, pose in samples:
        true_pose = truth.at(stamp)
        if true_pose is not None:
            errors.append((pose.distance(true_pose), abs(wrap_angle(pose.yaw - true_pose.yaw))))
    assert len(errors) > 0.8 * len(samples)
    error = np.array(errors)
    travelled = sum(a.distance(b) for a, b in zip(truth.poses, truth.poses[1:]))
    assert travelled > 0.5 * 0.3 * DRIVE_S, f"base moved only {travelled:.2f} m"
    worst = int(np.argmax(error[:, 0]))
    assert error[:, 0].max() < 0.05, (
        f"max position error {error[:, 0].max():.3f} m at sim {samples[worst][0]:.2f} s: "
        f"{np.round(error[max(0, worst - 5) : worst + 5, 0], 3).tolist()} at stamps "
        f"{[round(t, 3) for t, _ in samples[max(0, worst - 5) : worst + 5]]}; truth stamps "
        f"near: {[round(t, 3) for t in truth.stamps if abs(t - samples[worst][0]) < 0.3]}"
    )
    assert math.degrees(error[:, 1].max()) < 1.0, (
        f"max yaw error {math.degrees(error[:, 1].max()):.2f} deg"
    )
    assert particles and all(p.frame_id == "map" and p.poses for p in particles)
    # map → odom (REP-105) with each pose: chained with the odometry at the pose's stamp it
    # gives the published map pose
    assert len(transforms) >= len(samples)
    chained = 0
    for tf in transforms[-20:]:
        assert (tf.frame_id, tf.child_frame_id) == ("map", "odom")
        # the same linear interpolation of odometry as the filter's, whatever the gap
        odom_pose = odometry.at(tf.stamp, max_gap=1.0)
        map_pose = estimate.at(tf.stamp, max_gap=1.0)  # at its own stamp: exact
        if odom_pose is None or map_pose is None:
            continue
        t = tf.transform
        map_to_odom = SE2(t.translation.x, t.translation.y, quaternion_to_yaw(t.rotation))
        # within what 0.06 s of allowed odometry lag at 0.3 m/s can move the base
        assert (map_to_odom * odom_pose).distance(map_pose) < 0.02
        chained += 1
    assert chained >= 10


def test_set_pose_and_map_queries(stack) -> None:  # type: ignore[no-untyped-def]
    keys = stack.keys
    stack.start("localization", "--map", "maps/default_room.yaml")
    stack.wait_alive("localization")
    # The liveliness token is declared by the node shell just before the service body
    # declares its queryables: retry until the map query is served.
    grids: list[OccupancyGrid] = []

    def map_served() -> bool:
        try:
            grids.append(
                call(stack.session, keys.localization_srv_map, None, OccupancyGrid, timeout=5.0)
            )
        except ServiceUnavailable:
            return False
        return True

    assert _wait(map_served, 30.0), "localization/srv/map never answered"
    grid = grids[0]
    expected = load_map(ROOT / "maps" / "default_room.yaml")
    assert (grid.info.width, grid.info.height) == (expected.width, expected.height)
    assert grid.data == expected.data.tobytes()

    bad_covariance = [0.0] * 36
    bad_covariance[0], bad_covariance[7], bad_covariance[35] = 0.1, -0.1, 0.1
    with pytest.raises(RemoteError) as info:
        call(
            stack.session,
            keys.localization_srv_set_pose,
            SetPoseRequest(pose=SE2(3.0, 2.5, 0.0).to_pose(), covariance=bad_covariance),
            SetPoseReply,
        )
    assert info.value.code == "invalid_pose" and "positive semi-definite" in info.value.message
    with pytest.raises(RemoteError) as info:
        call(
            stack.session,
            keys.localization_srv_set_pose,
            SetPoseRequest(pose=SE2(50.0, 2.5, 0.0).to_pose()),
            SetPoseReply,
        )
    assert info.value.code == "invalid_pose" and "outside the map" in info.value.message
    with pytest.raises(RemoteError) as info:
        call(
            stack.session,
            keys.localization_srv_set_pose,
            SetPoseRequest(frame_id="odom", pose=SE2(3.0, 2.5, 0.0).to_pose()),
            SetPoseReply,
        )
    assert info.value.code == "invalid_pose" and "'map'" in info.value.message
    # A malformed payload (NaN where a finite number is required) is rejected by the codec.
    import msgpack

    nan_request = msgpack.packb(
        {
            "version": 1,
            "pose": {
                "position": {"x": float("nan"), "y": 0.0, "z": 0.0},
                "orientation": {"x": 0, "y": 0, "z": 0, "w": 1},
            },
        }
    )
    replies = list(
        stack.session.get(keys.localization_srv_set_pose, payload=nan_request, timeout=5.0)
    )
    assert replies and replies[0].err is not None
    assert b"invalid_message" in bytes(replies[0].err.payload.to_bytes())

    ok = call(
        stack.session,
        keys.localization_srv_set_pose,
        SetPoseRequest(pose=SE2(3.0, 2.5, 0.0).to_pose()),
        SetPoseReply,
    )
    assert ok.mode == "pose" and ok.particles > 0
    glob = call(
        stack.session, keys.localization_srv_set_pose, SetPoseRequest(global_=True), SetPoseReply
    )
    assert glob.mode == "global" and glob.particles > ok.particles
