"""Sim actuation: base velocity (odometry, watchdog), arm trajectories, arm kinematics."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from amber.common.geometry import quaternion_to_yaw
from amber.common.messages.core import JointTrajectory, JointTrajectoryPoint
from amber.common.robot import (
    ARM_HOME,
    ARM_JOINTS,
    ARM_VELOCITY_LIMIT,
    BASE,
    arm_base_transform,
    detector_in_tool0,
    ur5_urdf_path,
)
from amber.common.world import World
from amber.services.sim.core import WATCHDOG_BRAKE_FACTOR, SimConfig, Simulation
from amber.services.sim.errors import TrajectoryError

from .conftest import room_world


def pose_of(sim: Simulation, which: str) -> tuple[float, float, float]:
    message = sim.odometry() if which == "odom" else sim.ground_truth()
    pose = message.pose.pose
    return pose.position.x, pose.position.y, quaternion_to_yaw(pose.orientation)


def drive(sim: Simulation, commands: list[tuple[float, float, float]]) -> None:
    """Run (linear m/s, angular rad/s, duration s) commands, re-sent at 20 Hz like a planner."""
    for linear, angular, duration in commands:
        end = sim.time + duration
        while sim.time < end - 1e-9:
            sim.set_base_velocity(linear, angular)
            sim.advance(0.05)


PATH = [(0.4, 0.0, 3.0), (0.0, 0.8, 2.0), (0.3, -0.4, 4.0), (-0.2, 0.0, 2.0), (0.0, 0.0, 1.5)]


def test_odometry_integrates_commanded_wheel_motion_without_noise() -> None:
    sim = Simulation(room_world(), SimConfig().noiseless())
    sim.teleport_base(1.5, 1.5, 0.3)
    drive(sim, PATH)
    ox, oy, oyaw = pose_of(sim, "odom")
    tx, ty, tyaw = pose_of(sim, "truth")
    travelled = sim.odometry_integrator.distance_travelled
    assert travelled > 2.0  # it really moved
    assert math.hypot(ox - tx, oy - ty) < 0.01 * travelled
    assert abs(math.remainder(oyaw - tyaw, 2 * math.pi)) < 0.01


def test_odometry_drifts_with_noise_and_is_seeded() -> None:
    def run(seed: int) -> tuple[float, float, float]:
        sim = Simulation(room_world(), SimConfig(seed=seed))
        sim.teleport_base(1.5, 1.5, 0.3)
        drive(sim, PATH)
        o, t = pose_of(sim, "odom"), pose_of(sim, "truth")
        return o[0] - t[0], o[1] - t[1], math.remainder(o[2] - t[2], 2 * math.pi)

    first, again, other = run(1), run(1), run(2)
    assert first == again  # same seed, same drift
    assert first != other
    errors = [run(seed) for seed in range(3, 9)]
    assert max(math.hypot(e[0], e[1]) for e in errors) > 0.01  # it drifts (cm over a few m)


def test_commanded_velocity_is_reached_within_acceleration_limits() -> None:
    sim = Simulation(room_world(), SimConfig().noiseless())
    sim.set_base_velocity(0.5, 0.0)
    sim.advance(0.2)
    speed_early = sim.ground_truth().twist.twist.linear.x
    assert speed_early <= BASE.max_linear_accel * 0.2 + 0.02  # ramped, not a jump
    drive(sim, [(0.5, 0.0, 1.0)])
    assert sim.ground_truth().twist.twist.linear.x == pytest.approx(0.5, abs=0.01)
    drive(sim, [(0.0, 1.0, 1.5)])
    twist = sim.ground_truth().twist.twist
    assert twist.angular.z == pytest.approx(1.0, abs=0.02) and abs(twist.linear.x) < 0.01


def test_watchdog_stops_the_base_after_half_a_second_of_silence() -> None:
    sim = Simulation(room_world(), SimConfig().noiseless())
    drive(sim, [(0.4, 0.0, 2.0)])
    last_command = sim.time - 0.05
    sim.advance(last_command + 0.45 - sim.time)
    assert sim.ground_truth().twist.twist.linear.x == pytest.approx(0.4, abs=0.01)
    assert not sim.watchdog_tripped
    brake_time = 0.4 / (BASE.max_linear_accel * WATCHDOG_BRAKE_FACTOR)
    sim.advance(last_command + 0.5 + brake_time + 0.05 - sim.time)
    assert sim.watchdog_tripped
    assert abs(sim.ground_truth().twist.twist.linear.x) < 0.005
    x = pose_of(sim, "truth")[0]
    sim.advance(1.0)
    assert pose_of(sim, "truth")[0] == pytest.approx(x, abs=1e-3)  # stays stopped


def minimum_jerk(
    start: np.ndarray, goal: np.ndarray, speed_fraction: float, n: int = 40
) -> JointTrajectory:
    """A minimum-jerk move whose peak joint speed is ``speed_fraction`` of the limit."""
    duration = float(np.max(np.abs(goal - start) / ARM_VELOCITY_LIMIT)) * 1.875 / speed_fraction
    t = np.linspace(0.0, duration, n)
    s = t / duration
    phase = 10 * s**3 - 15 * s**4 + 6 * s**5
    rate = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
    return JointTrajectory(
        joint_names=list(ARM_JOINTS),
        points=[
            JointTrajectoryPoint(
                positions=(start + p * (goal - start)).tolist(),
                velocities=(r * (goal - start)).tolist(),
                time_from_start=float(ti),
            )
            for p, r, ti in zip(phase, rate, t)
        ],
    )


GOAL = np.array([1.5, -1.0, 1.0, -1.5, -1.57, 1.0])


def test_arm_trajectory_is_followed_and_does_not_drag_the_base() -> None:
    sim = Simulation(room_world(), SimConfig().noiseless())
    sim.advance(0.3)
    base_before = pose_of(sim, "truth")
    trajectory = minimum_jerk(sim.arm_positions(), GOAL, speed_fraction=0.95)
    end = sim.execute_trajectory(trajectory)
    assert not sim.arm_idle
    worst = 0.0
    start = sim.time
    while not sim.arm_idle:
        sim.step()
        t_rel = sim.time - start
        # Reference: interpolate the message's own points.
        times = [p.time_from_start for p in trajectory.points]
        k = min(int(np.searchsorted(times, t_rel)), len(times) - 1)
        reference = np.array(trajectory.points[k].positions)
        worst = max(worst, float(np.max(np.abs(sim.arm_positions() - reference))))
    assert sim.time == pytest.approx(end, abs=2 * sim.config.timestep)
    sim.advance(0.3)
    np.testing.assert_allclose(sim.arm_positions(), GOAL, atol=1e-3)
    # Tracking within a few hundredths of a radian at 95 % of the speed limit (including
    # the sampling of the reference at the message's points).
    assert worst < 0.2
    base_after = pose_of(sim, "truth")
    assert math.hypot(base_after[0] - base_before[0], base_after[1] - base_before[1]) < 1e-3
    assert abs(base_after[2] - base_before[2]) < math.radians(0.1)
    names = sim.joint_states().name
    assert names[:6] == list(ARM_JOINTS)


def test_trajectory_faster_than_the_limits_is_rejected_and_nothing_moves() -> None:
    sim = Simulation(room_world(), SimConfig().noiseless())
    before = sim.arm_positions()
    too_fast = minimum_jerk(before, GOAL, speed_fraction=1.3)
    with pytest.raises(TrajectoryError) as info:
        sim.execute_trajectory(too_fast)
    assert info.value.code == "velocity_limit"
    sim.advance(0.5)
    np.testing.assert_allclose(sim.arm_positions(), before, atol=1e-3)
    assert sim.arm_idle


@pytest.mark.parametrize(
    ("change", "code"),
    [
        ("names", "unknown_joint"),
        ("limit", "joint_limit"),
        ("start", "start_mismatch"),
        ("velocity", "velocity_limit"),
    ],
)
def test_bad_trajectories_are_rejected_with_a_code(change: str, code: str) -> None:
    sim = Simulation(room_world(), SimConfig().noiseless())
    q = sim.arm_positions()
    points = [
        JointTrajectoryPoint(positions=q.tolist(), time_from_start=0.0),
        JointTrajectoryPoint(positions=(q + 0.1).tolist(), time_from_start=1.0),
    ]
    names = list(ARM_JOINTS)
    if change == "names":
        names[2] = "elbow"
    elif change == "limit":
        points[1].positions[2] = 3.5  # elbow range is ±π
    elif change == "start":
        points[0].positions[0] += 0.5
    elif change == "velocity":
        points[1].velocities = [5.0] * 6
    with pytest.raises(TrajectoryError) as info:
        sim.execute_trajectory(JointTrajectory(joint_names=names, points=points))
    assert info.value.code == code


def test_trajectory_in_another_joint_order_is_reordered() -> None:
    sim = Simulation(room_world(), SimConfig().noiseless())
    q = sim.arm_positions()
    goal = q + np.array([0.2, -0.1, 0.1, 0.0, 0.3, -0.2])
    order = list(reversed(range(6)))
    sim.execute_trajectory(
        JointTrajectory(
            joint_names=[ARM_JOINTS[i] for i in order],
            points=[
                JointTrajectoryPoint(positions=[float(goal[i]) for i in order], time_from_start=1.0)
            ],
        )
    )
    sim.advance(1.5)
    np.testing.assert_allclose(sim.arm_positions(), goal, atol=1e-3)


def test_mujoco_arm_kinematics_equals_pinocchio_on_the_urdf(default_room: World) -> None:
    sim = Simulation(default_room, SimConfig().noiseless())
    model = pin.buildModelFromUrdf(str(ur5_urdf_path()))
    data = model.createData()
    tool0 = model.getFrameId("tool0")
    assert [model.names[i] for i in range(1, model.njoints)] == list(ARM_JOINTS)
    rng = np.random.default_rng(11)
    low, high = sim.index.arm_range[:, 0], sim.index.arm_range[:, 1]
    worst_position = worst_rotation = 0.0
    for _ in range(100):
        q = rng.uniform(np.maximum(low, -math.pi), np.minimum(high, math.pi))
        sim.set_arm_configuration(q)
        base = sim.site_pose(sim.index.tool0_site)  # tool0 in map
        base_link = np.eye(4)
        x, y, yaw = sim.base_pose()
        base_link[:3, :3] = np.array(
            [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
        )
        base_link[:3, 3] = [x, y, float(sim.data.qpos[2])]
        mujoco_tool0 = np.linalg.inv(base_link) @ base
        pin.framesForwardKinematics(model, data, q)
        pinocchio_tool0 = arm_base_transform() @ data.oMf[tool0].homogeneous
        worst_position = max(
            worst_position, float(np.linalg.norm(mujoco_tool0[:3, 3] - pinocchio_tool0[:3, 3]))
        )
        worst_rotation = max(
            worst_rotation, float(np.abs(mujoco_tool0[:3, :3] - pinocchio_tool0[:3, :3]).max())
        )
        # The detector frame hangs off tool0 exactly as robot.detector_in_tool0 says.
        detector = np.linalg.inv(base_link) @ sim.detector_pose()
        np.testing.assert_allclose(detector, pinocchio_tool0 @ detector_in_tool0(), atol=1e-6)
    assert worst_position < 1e-3
    assert worst_rotation < 1e-3


def test_reset_returns_to_the_start(default_room: World) -> None:
    sim = Simulation(default_room, SimConfig())
    drive(sim, [(0.4, 0.5, 1.0)])
    sim.execute_trajectory(minimum_jerk(sim.arm_positions(), GOAL, 0.5))
    sim.advance(0.5)
    sim.reset()
    assert sim.time == 0.0
    assert pose_of(sim, "truth") == pytest.approx(default_room.start, abs=1e-9)
    assert pose_of(sim, "odom") == pytest.approx(default_room.start, abs=1e-9)
    np.testing.assert_allclose(sim.arm_positions(), ARM_HOME)
    assert sim.arm_idle


def test_driving_into_a_wall_stops_at_the_face_and_backs_off() -> None:
    sim = Simulation(room_world(), SimConfig().noiseless())
    sim.teleport_base(5.0, 2.5, 0.0)  # chassis front at 5.45 m, wall face at 6.0 m
    drive(sim, [(0.5, 0.0, 3.0)])
    x, _, yaw = sim.base_pose()
    assert x + BASE.length / 2 == pytest.approx(6.0, abs=0.005)  # touching, not through
    assert abs(yaw) < 0.01
    assert abs(sim.ground_truth().twist.twist.linear.x) < 0.01
    # The wheels slipped while pushing: odometry over-counts, as on a real robot.
    assert sim.odometry().pose.pose.position.x > x + 0.01
    # Reverse: the set-point ramps from +0.5 to −0.3 m/s at the acceleration limit (1 s),
    # and the limited wheel wind-up (0.3 rad) gives no lurch.
    drive(sim, [(-0.3, 0.0, 2.5)])
    assert sim.ground_truth().twist.twist.linear.x == pytest.approx(-0.3, abs=0.02)
    assert sim.base_pose()[0] < x - 0.2
