"""The AMBER simulation: MuJoCo physics of a world and the robot, sensors and actuation.

Library core, no bus: :class:`Simulation` steps the physics and produces every sensor
message of the sim (``amber.common.messages.core`` Structs); the node
(:mod:`amber.services.sim.node`) schedules and publishes them.

Frames: the MuJoCo world frame **is** ``map``. ``odom`` coincides with ``map`` after
:meth:`Simulation.reset` and :meth:`Simulation.teleport_base` (the odometry pose is set
to the true pose there) and drifts from it as the base drives. Sensor frames:
``lidar`` (:func:`~amber.common.robot.lidar_transform`), ``depth_sensor``
(:func:`~amber.common.robot.depth_sensor_transform`), ``detector`` (at
:func:`~amber.common.robot.detector_in_tool0` from the UR5 ``tool0``), all rigidly
attached as in :mod:`amber.common.robot`.

Time: ``Simulation.time`` is the simulation clock in s; every message is stamped with it.
"""

from __future__ import annotations

import math
import secrets
from collections.abc import Sequence

import msgspec
import mujoco
import numpy as np
from numpy.typing import NDArray

from amber.common.detector import DEFAULT_SENSITIVITY_CPS_PER_USV_H
from amber.common.geometry import wrap_angle, yaw_to_quaternion
from amber.common.messages.core import (
    JointState,
    JointTrajectory,
    LaserScan,
    Odometry,
    PointCloud,
    Pose,
    PoseWithCovarianceBody,
    Quaternion,
    RadiationReading,
    SafetyStatus,
    TwistVector,
    TwistWithCovarianceBody,
    Vector3,
)
from amber.common.robot import (
    ARM_ACCELERATION_LIMIT,
    ARM_HOME,
    ARM_JOINTS,
    ARM_VELOCITY_LIMIT,
    BASE,
    DEPTH_SENSORS,
    MOUNTS,
    DepthMount,
)
from amber.common.world import World
from amber.services.sim.adapt import AdaptiveRateConfig, PaceHoldConfig
from amber.services.sim.errors import SimConfigError, TrajectoryError
from amber.services.sim.model import FLOOR_GROUP, WHEEL_JOINTS, WORLD_GROUP, build_model
from amber.services.sim.odometry import OdometryNoise, WheelOdometry
from amber.services.sim.radiation import RadiationField, RealisticPhysics
from amber.services.sim.safety import ARM_LEVER_M, BASE_LEVER_M, SafetyConfig, SafetyMonitor
from amber.services.sim.trajectory import ArmTrajectory, SetpointTable, validate_trajectory

FloatArray = NDArray[np.float64]

WATCHDOG_BRAKE_FACTOR = 2.5
"""When the command watchdog fires the base brakes at this multiple of the ``BASE``
acceleration limits (2 m/s², 5 rad/s²: from full speed to rest in 0.3 s), like a drive
controller's loss-of-command stop; the wheels' friction (μ = 1) allows it."""

WHEEL_WINDUP_RAD = 0.3
"""Largest lead of a wheel's reference angle over the wheel, rad (anti-windup)."""

MAX_LIDAR_HZ = 40.0
"""Fastest lidar rate (the UTM-30LX spins at 40 Hz)."""


class SimConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Simulation parameters. Times in sim s, rates in Hz of sim time, lengths in m.

    Attributes:
        timestep: Physics step (semi-implicit Euler integrator), s. The default 5 ms makes
            every nominal rate (100, 50, 20, 10, 2 Hz; lidar up to 40 Hz) a whole number
            of steps, so stamps are exactly periodic.
        lidar_hz: Scan rate, Hz (≤ 40, the UTM-30LX's maximum).
        lidar_noise_std_m: Gaussian range noise, m (UTM-30LX: ±30 mm, σ ≈ 10 mm).
        lidar_beams: Beams per scan (270° at 0.25° → 1081).
        lidar_fov_rad: Field of view, centred on the lidar's +x, rad.
        lidar_range_min, lidar_range_max: Valid range, m; no return is ``+inf``.
        encoder_noise_std: Odometry: white multiplicative noise on each wheel increment,
            fraction of the increment (:mod:`~amber.services.sim.odometry`).
        slip_std: Odometry: per-wheel slip (Gauss–Markov), fraction of the travel.
        slip_time_constant_s: Odometry: correlation time of the slip, s.
        wheel_radius_error_std: Odometry: each wheel's radius error drawn per reset,
            fraction of the nominal radius.
        odometry_hz: Encoder sampling and odometry integration rate, Hz.
        joint_states_hz, ground_truth_hz, radiation_hz, depth_hz, clock_hz: Publish rates
            the node uses, Hz of sim time.
        depth_width, depth_height: Depth image size in rays (pinhole grid).
        depth_hfov, depth_vfov: Depth field of view, rad.
        depth_range_min, depth_range_max: Valid depth along the optical axis, m.
        depth_noise_std_m: Depth noise σ at 1 m, m; grows with depth² (stereo).
        detector_sensitivity_cps_per_usv_h: Counts per second per µSv/h.
        radiation_physics: Parameters of the realistic radiation model (build-up,
            crystal, angular efficiency, dead time); unused by a ``simple`` world.
        watchdog_timeout_s: The base stops if no velocity command for this long, sim s.
        real_time_factor: Pacing target of the node, sim s per wall s (0: as fast as
            possible).
        seed: Seed of every random draw (noise, counts).
        safety_hz: Publish rate of ``sim/safety``.
        safety: The safety controller (true-geometry clearance, protective stop).
        adaptive: The adaptive real-time factor: the node slows down when a consumer's
            stamps lag behind sim time (:mod:`~amber.services.sim.adapt`).
        pace_hold: Pace holds: while a service computes what the robot waits for, the
            node paces at no more than real time (:class:`~.adapt.PaceHoldConfig`).
    """

    timestep: float = 0.005
    lidar_hz: float = 20.0
    lidar_noise_std_m: float = 0.01
    lidar_beams: int = 1081
    lidar_fov_rad: float = 1.5 * math.pi
    lidar_range_min: float = 0.1
    lidar_range_max: float = 30.0
    encoder_noise_std: float = 0.01
    slip_std: float = 0.01
    slip_time_constant_s: float = 2.0
    wheel_radius_error_std: float = 0.003
    odometry_hz: float = 50.0
    joint_states_hz: float = 50.0
    ground_truth_hz: float = 50.0
    radiation_hz: float = 10.0
    depth_hz: float = 2.0
    clock_hz: float = 100.0
    depth_width: int = 64
    depth_height: int = 48
    depth_hfov: float = math.radians(70.0)
    depth_vfov: float = math.radians(55.0)
    depth_range_min: float = 0.2
    depth_range_max: float = 4.0
    depth_noise_std_m: float = 0.002
    detector_sensitivity_cps_per_usv_h: float = DEFAULT_SENSITIVITY_CPS_PER_USV_H
    radiation_physics: RealisticPhysics = msgspec.field(default_factory=RealisticPhysics)
    watchdog_timeout_s: float = 0.5
    real_time_factor: float = 1.0
    seed: int = 0
    safety_hz: float = 10.0
    safety: SafetyConfig = msgspec.field(default_factory=SafetyConfig)
    adaptive: AdaptiveRateConfig = msgspec.field(default_factory=AdaptiveRateConfig)
    pace_hold: PaceHoldConfig = msgspec.field(default_factory=PaceHoldConfig)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> SimConfig:
        """Return self, or raise :class:`SimConfigError` naming the bad field."""

        def fail(name: str, problem: str) -> SimConfigError:
            return SimConfigError(f"`{name}` {problem}")

        if not 0.0005 <= self.timestep <= 0.01:
            raise fail("timestep", f"must be in [0.0005, 0.01] s, got {self.timestep}")
        if not 0.0 < self.lidar_hz <= MAX_LIDAR_HZ:
            raise fail("lidar_hz", f"must be in (0, {MAX_LIDAR_HZ}], got {self.lidar_hz}")
        for name in (
            "odometry_hz",
            "joint_states_hz",
            "ground_truth_hz",
            "radiation_hz",
            "depth_hz",
            "clock_hz",
            "safety_hz",
        ):
            value = getattr(self, name)
            if not 0.0 < value <= 1.0 / self.timestep + 1e-9:
                raise fail(
                    name, f"must be in (0, {1.0 / self.timestep:g}] (the physics rate), got {value}"
                )
        for name in (
            "lidar_noise_std_m",
            "encoder_noise_std",
            "slip_std",
            "wheel_radius_error_std",
            "depth_noise_std_m",
            "real_time_factor",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise fail(name, f"must be finite and >= 0, got {value}")
        if self.lidar_beams < 2:
            raise fail("lidar_beams", "must be >= 2")
        if not 0.0 < self.lidar_range_min < self.lidar_range_max:
            raise fail("lidar_range_min", "must satisfy 0 < lidar_range_min < lidar_range_max")
        if not 0.0 < self.depth_range_min < self.depth_range_max:
            raise fail("depth_range_min", "must satisfy 0 < depth_range_min < depth_range_max")
        if self.depth_width < 1 or self.depth_height < 1:
            raise fail("depth_width", "depth image must have at least one ray")
        if self.slip_time_constant_s <= 0.0:
            raise fail("slip_time_constant_s", "must be > 0")
        if self.detector_sensitivity_cps_per_usv_h <= 0.0:
            raise fail("detector_sensitivity_cps_per_usv_h", "must be > 0")
        if self.watchdog_timeout_s <= 0.0:
            raise fail("watchdog_timeout_s", "must be > 0")
        return self

    def noiseless(self) -> SimConfig:
        """A copy with every noise term (lidar, odometry, depth) set to 0."""
        return msgspec.structs.replace(
            self,
            lidar_noise_std_m=0.0,
            encoder_noise_std=0.0,
            slip_std=0.0,
            wheel_radius_error_std=0.0,
            depth_noise_std_m=0.0,
        )

    @property
    def odometry_noise(self) -> OdometryNoise:
        """The odometry error model."""
        return OdometryNoise(
            encoder_noise_std=self.encoder_noise_std,
            slip_std=self.slip_std,
            slip_time_constant_s=self.slip_time_constant_s,
            wheel_radius_error_std=self.wheel_radius_error_std,
        )

    @property
    def lidar_angle_min(self) -> float:
        """Angle of the first beam, rad (CCW from the lidar's +x)."""
        return -self.lidar_fov_rad / 2.0

    @property
    def lidar_angle_increment(self) -> float:
        """Angle between beams, rad."""
        return self.lidar_fov_rad / (self.lidar_beams - 1)


class Simulation:
    """MuJoCo simulation of AMBER in a world.

    Args:
        world: The world (room, obstacles, sources, robot start).
        config: Parameters; validated here.

    Actuation: :meth:`set_base_velocity` (rate-limited to ``BASE`` accelerations, stopped
    by the watchdog after ``config.watchdog_timeout_s`` of silence) and
    :meth:`execute_trajectory` (validated against the UR5 limits, tracked by joint
    servos with velocity feed-forward and gravity/Coriolis compensation).
    """

    def __init__(self, world: World, config: SimConfig | None = None) -> None:
        self.world = world
        self.config = (config or SimConfig()).validate()
        self.model, self.index = build_model(world, self.config.timestep)
        self.data = mujoco.MjData(self.model)
        self.rng = np.random.default_rng(self.config.seed)
        self._lidar_groups = np.zeros(6, dtype=np.uint8)
        self._lidar_groups[WORLD_GROUP] = 1
        self._depth_groups = self._lidar_groups.copy()
        self._depth_groups[FLOOR_GROUP] = 1
        self.radiation_field = RadiationField(
            world,
            physics=self.config.radiation_physics,
            sensitivity=self.config.detector_sensitivity_cps_per_usv_h,
            detector_radius=MOUNTS.detector_radius,
        )
        idx = self.index
        # Arm and wheel addresses are contiguous in this model: slices are views (fast).
        self._arm_q = slice(int(idx.arm_qpos[0]), int(idx.arm_qpos[-1]) + 1)
        self._arm_v = slice(int(idx.arm_dof[0]), int(idx.arm_dof[-1]) + 1)
        self._arm_u = slice(int(idx.arm_actuators[0]), int(idx.arm_actuators[-1]) + 1)
        self._wheel_q = slice(int(idx.wheel_qpos[0]), int(idx.wheel_qpos[-1]) + 1)
        self._wheel_v = slice(int(idx.wheel_dof[0]), int(idx.wheel_dof[-1]) + 1)
        for name, sl, ids in (
            ("arm qpos", self._arm_q, idx.arm_qpos),
            ("arm dof", self._arm_v, idx.arm_dof),
            ("arm actuators", self._arm_u, idx.arm_actuators),
            ("wheel qpos", self._wheel_q, idx.wheel_qpos),
            ("wheel dof", self._wheel_v, idx.wheel_dof),
        ):
            if list(range(sl.start, sl.stop)) != [int(i) for i in ids]:
                raise RuntimeError(f"{name} addresses are not contiguous")
        # Views into MjData (its buffers never move), so the per-step code does no lookups.
        d = self.data
        self._arm_ctrl = d.ctrl[self._arm_u]
        self._arm_qfrc_applied = d.qfrc_applied[self._arm_v]
        self._arm_qfrc_bias = d.qfrc_bias[self._arm_v]
        self._wheel_qpos = d.qpos[self._wheel_q]
        self._wheel_qfrc_applied = d.qfrc_applied[self._wheel_v]
        self._dt = self.config.timestep
        self._watchdog_s = self.config.watchdog_timeout_s
        self._max_dv = BASE.max_linear_accel * self._dt
        self._max_dw = BASE.max_angular_accel * self._dt
        bias = self.model.actuator_biasprm[self._arm_u]
        # Position servo: force = kp (ctrl − q) − kv q̇; ctrl = q_ref + (kv/kp) q̇_ref adds
        # velocity feed-forward, so the servo acts as kp e + kv ė.
        self._arm_kv_over_kp = bias[:, 2] / bias[:, 1]
        wheel_bias = self.model.actuator_biasprm[int(idx.wheel_actuators[0])]
        self._wheel_kv_over_kp = float(wheel_bias[2] / wheel_bias[1])
        self._left_act = int(idx.wheel_actuators[0])
        self._right_act = int(idx.wheel_actuators[1])
        cfg = self.config
        angles = cfg.lidar_angle_min + cfg.lidar_angle_increment * np.arange(cfg.lidar_beams)
        self._lidar_dirs = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
        self._lidar_geomid = np.zeros(cfg.lidar_beams, dtype=np.int32)
        self._lidar_dist = np.zeros(cfg.lidar_beams, dtype=np.float64)
        self._lidar_world_dirs = np.zeros((cfg.lidar_beams, 3), dtype=np.float64)
        self._depth_dirs = self._depth_directions()
        self._depth_geomid = np.zeros(len(self._depth_dirs), dtype=np.int32)
        self._depth_dist = np.zeros(len(self._depth_dirs), dtype=np.float64)
        self._wheel_ref_left = self._wheel_ref_right = 0.0
        self._wheel_rate_left = self._wheel_rate_right = 0.0
        self._wheel_feedforward_on = False
        self._joint_names = [*ARM_JOINTS, *WHEEL_JOINTS]
        self.odometry_integrator = WheelOdometry(
            BASE.wheel_radius, BASE.wheel_separation, cfg.odometry_noise, self.rng
        )
        self.safety = SafetyMonitor(self.model, cfg.safety)
        self._arm_qvel = d.qvel[self._arm_v]
        self._accel_reach = float(np.sum(ARM_ACCELERATION_LIMIT)) * cfg.safety.max_period_s
        # A new odometry epoch per process: a restarted sim (the robot's driver) starts a
        # new odom frame, and says so in every Odometry it publishes.
        self.odometry_epoch = secrets.randbits(32)
        self.reset()

    # ------------------------------------------------------------------ state
    @property
    def time(self) -> float:
        """Simulation time, s."""
        return float(self.data.time)

    @property
    def arm_idle(self) -> bool:
        """True when no arm trajectory is running (the last one has reached its end time)."""
        return self._trajectory is None or self.data.time >= self._trajectory.end_time

    def reset(self) -> None:
        """Back to time 0: base at the world's start pose, arm at ``ARM_HOME``, noise reseeded."""
        mujoco.mj_resetData(self.model, self.data)
        self.rng = np.random.default_rng(self.config.seed)
        self.odometry_integrator.rng = self.rng
        x, y, yaw = self.world.start
        self._set_base_qpos(x, y, 0.0, yaw)
        self.data.qpos[self._arm_q] = ARM_HOME
        self._arm_hold = np.array(ARM_HOME, dtype=np.float64)
        self._arm_ctrl[:] = self._arm_hold
        self._trajectory: ArmTrajectory | None = None
        self._last_rate_sample: tuple[float, float] | None = None
        self._target_v = self._target_w = 0.0
        self._ref_v = self._ref_w = 0.0
        self._command_time = -math.inf
        self._watchdog_tripped = True
        self._hold_wheels()
        mujoco.mj_forward(self.model, self.data)
        self._wheel_inertia = self._compute_wheel_inertia()
        self._kinematics_fresh = True
        self._odometry_period = 1.0 / self.config.odometry_hz
        self._next_odometry = self._odometry_period - 1e-9
        self.odometry_integrator.reset(
            x, y, yaw, stamp=0.0, angles=self.data.qpos[self._wheel_q].copy()
        )
        self.safety.reset()
        self._next_safety = 0.0

    # --------------------------------------------------------------- stepping
    def step(self) -> None:
        """Advance one physics step (``config.timestep``), applying the controllers first."""
        d = self.data
        t = d.time
        self._control_base(t)
        trajectory = self._trajectory
        if trajectory is not None:
            if t >= trajectory.end_time:
                self._arm_hold = trajectory.final_positions.copy()
                self._arm_ctrl[:] = self._arm_hold
                self._trajectory = None
            else:
                self._arm_ctrl[:] = self._setpoints.at(t + self._dt)
        # Gravity + Coriolis feed-forward, as a UR controller does (from the last step).
        self._arm_qfrc_applied[:] = self._arm_qfrc_bias
        mujoco.mj_step(self.model, d)
        self._kinematics_fresh = False
        if d.time >= self._next_odometry:
            self.odometry_integrator.update(self._wheel_qpos, float(d.time))
            self._next_odometry += self._odometry_period
        if d.time >= self._next_safety:
            self._check_safety()

    # ----------------------------------------------------------------- safety
    def _check_safety(self) -> None:
        """Run the due safety checks; a fault halts the arm (protective stop)."""
        self._ensure_kinematics()
        d = self.data
        v = self.index.base_dof
        base = math.hypot(float(d.qvel[v]), float(d.qvel[v + 1])) + BASE_LEVER_M * abs(
            float(d.qvel[v + 5])
        )
        joints = float(np.abs(self._arm_qvel).sum())
        if self._trajectory is not None:
            joints += self._accel_reach  # it may speed up before the next check
        fault = self.safety.check(d, float(d.time), base + ARM_LEVER_M * joints, base)
        if fault is not None:
            self._halt_arm()
        self._next_safety = min(g.next_check for g in self.safety.groups.values())

    def _halt_arm(self) -> None:
        """Drop the running trajectory and hold the arm where it is."""
        self._trajectory = None
        self._arm_hold = self.arm_positions()
        self._arm_ctrl[:] = self._arm_hold

    def _recheck_safety_now(self) -> None:
        """Something starts moving: check at the next step whatever the schedule said."""
        for group in self.safety.groups.values():
            group.next_check = float(self.data.time)
        self._next_safety = float(self.data.time)

    @property
    def protective_stop(self) -> bool:
        """True while a protective stop is latched (new trajectories are rejected)."""
        return self.safety.state.protective_stop

    def unlock_protective_stop(self) -> None:
        """Clear a latched protective stop (the UR dashboard's "unlock protective stop")."""
        self.safety.unlock()
        self._recheck_safety_now()

    def safety_status(self) -> SafetyStatus:
        """The safety controller's state now (starts a new clearance window)."""
        state = self.safety.state
        cap = self.safety.config.query_range_m

        def capped(value: float) -> float:
            return min(value, cap)

        return SafetyStatus(
            stamp=self.time,
            frame_id="map",
            protective_stop=state.protective_stop,
            fault=state.fault[:4000],
            protective_stops=state.protective_stops,
            arm_contacts=state.arm_contacts,
            chassis_contacts=state.chassis_contacts,
            arm_clearance_m=capped(state.arm_clearance_m),
            min_arm_clearance_m=capped(state.min_arm_clearance_m),
            window_min_arm_clearance_m=capped(self.safety.take_window()),
            closest=state.closest[:200],
        )

    def advance(self, duration_s: float) -> None:
        """Step for ``duration_s`` sim seconds (rounded to whole steps)."""
        steps = math.floor(duration_s / self.config.timestep + 1e-6)
        for _ in range(steps):
            self.step()

    def _control_base(self, t: float) -> None:
        if t - self._command_time > self._watchdog_s:
            target_v = target_w = 0.0
            self._watchdog_tripped = True
            brake = WATCHDOG_BRAKE_FACTOR
        else:
            target_v, target_w = self._target_v, self._target_w
            brake = 1.0
        ref_v, ref_w = self._ref_v, self._ref_w
        if ref_v != target_v or ref_w != target_w:
            dv, dw = self._max_dv * brake, self._max_dw * brake
            ref_v += min(dv, max(-dv, target_v - ref_v))
            ref_w += min(dw, max(-dw, target_w - ref_w))
            self._ref_v, self._ref_w = ref_v, ref_w
        elif (
            ref_v == 0.0 and ref_w == 0.0 and self._wheel_rate_left == self._wheel_rate_right == 0.0
        ):
            # Parked: the wheels hold their reference angles; only clear the last feed-forward.
            if self._wheel_feedforward_on:
                self._wheel_qfrc_applied[:] = 0.0
                self._wheel_feedforward_on = False
            return
        half_track = 0.5 * BASE.wheel_separation * ref_w
        rate_left = (ref_v - half_track) / BASE.wheel_radius
        rate_right = (ref_v + half_track) / BASE.wheel_radius
        # Integrate the reference angles (PI velocity loop, see model.WHEEL_KV), with
        # anti-windup: the reference never leads the wheel by more than WHEEL_WINDUP_RAD.
        dt = self._dt
        angle_left, angle_right = self._wheel_qpos[0], self._wheel_qpos[1]
        limit = WHEEL_WINDUP_RAD
        ref_left = min(
            angle_left + limit, max(angle_left - limit, self._wheel_ref_left + rate_left * dt)
        )
        ref_right = min(
            angle_right + limit, max(angle_right - limit, self._wheel_ref_right + rate_right * dt)
        )
        self._wheel_ref_left, self._wheel_ref_right = ref_left, ref_right
        ctrl = self.data.ctrl
        ctrl[self._left_act] = ref_left + self._wheel_kv_over_kp * rate_left
        ctrl[self._right_act] = ref_right + self._wheel_kv_over_kp * rate_right
        # Acceleration feed-forward through the robot's inertia seen at the wheels, so the
        # base follows the ramp instead of lagging it (and overshooting when it stops).
        accel_left = (rate_left - self._wheel_rate_left) / dt
        accel_right = (rate_right - self._wheel_rate_right) / dt
        self._wheel_rate_left, self._wheel_rate_right = rate_left, rate_right
        w = self._wheel_inertia
        self._wheel_qfrc_applied[0] = w[0][0] * accel_left + w[0][1] * accel_right
        self._wheel_qfrc_applied[1] = w[1][0] * accel_left + w[1][1] * accel_right
        self._wheel_feedforward_on = True

    # -------------------------------------------------------------- actuation
    def set_base_velocity(self, linear_x: float, angular_z: float) -> None:
        """Command base velocity: forward m/s and yaw rate rad/s in ``base_link``.

        Clipped to ``BASE.max_linear_speed`` / ``max_angular_speed``; reached at the
        ``BASE`` acceleration limits. The command holds until the next one or until
        ``config.watchdog_timeout_s`` sim s pass without one, then the base brakes to rest
        at ``WATCHDOG_BRAKE_FACTOR`` × the limits.
        """
        if not (math.isfinite(linear_x) and math.isfinite(angular_z)):
            raise ValueError("velocity command must be finite")
        if linear_x != 0.0 or angular_z != 0.0:
            self._recheck_safety_now()
        self._target_v = max(-BASE.max_linear_speed, min(BASE.max_linear_speed, linear_x))
        self._target_w = max(-BASE.max_angular_speed, min(BASE.max_angular_speed, angular_z))
        self._command_time = float(self.data.time)
        self._watchdog_tripped = False

    @property
    def watchdog_tripped(self) -> bool:
        """True once the base has been stopped by the command watchdog (or never commanded)."""
        return self._watchdog_tripped

    def execute_trajectory(self, trajectory: JointTrajectory) -> float:
        """Validate and start an arm trajectory; returns its end time (sim s).

        Timing: ``time_from_start`` counts from ``trajectory.stamp`` if that is in the
        future, else from now. A new trajectory replaces a running one, starting from the
        arm's current configuration (and, if its first point is in the future, its current
        velocity: a streamed servo command continues the motion).

        Raises:
            TrajectoryError: (``unknown_joint``, ``joint_limit``, ``velocity_limit``,
                ``start_mismatch``, ``protective_stop`` while a stop is latched); the arm
                keeps doing what it did.
        """
        if self.safety.state.protective_stop:
            raise TrajectoryError(
                f"protective stop latched ({self.safety.state.fault}); unlock it first",
                code="protective_stop",
            )
        now = float(self.data.time)
        start = trajectory.stamp if trajectory.stamp > now else now
        plan = validate_trajectory(
            trajectory,
            joint_names=ARM_JOINTS,
            current_positions=self.arm_positions(),
            position_range=self.index.arm_range,
            velocity_limit=ARM_VELOCITY_LIMIT,
            start_time=start,
            current_velocities=np.array(self.data.qvel[self._arm_v]),
        )
        plan.set_feedforward_gain(self._arm_kv_over_kp)
        self._setpoints = SetpointTable(plan, now, self._dt)
        self._trajectory = plan
        self._recheck_safety_now()
        return plan.end_time

    def set_arm_configuration(self, q: FloatArray | list[float]) -> None:
        """Put the arm at ``q`` (rad, ``ARM_JOINTS`` order) at rest, instantly; cancels any trajectory.

        Raises:
            TrajectoryError: ``joint_limit`` if ``q`` is outside the joint ranges.
        """
        q = np.asarray(q, dtype=np.float64).reshape(len(ARM_JOINTS))
        low, high = self.index.arm_range[:, 0], self.index.arm_range[:, 1]
        if np.any(q < low) or np.any(q > high) or not np.all(np.isfinite(q)):
            raise TrajectoryError(
                f"configuration {q.tolist()} outside the joint ranges", code="joint_limit"
            )
        self.data.qpos[self._arm_q] = q
        self.data.qvel[self._arm_v] = 0.0
        self._arm_hold = q.copy()
        self._arm_ctrl[:] = q
        self._trajectory = None
        self._last_rate_sample = None  # the detector jumped: no integral across it
        mujoco.mj_forward(self.model, self.data)
        self._kinematics_fresh = True
        self._recheck_safety_now()

    def teleport_base(self, x: float, y: float, yaw: float) -> None:
        """Move the base to (x, y, yaw) in ``map`` at rest, stop it, reset odometry to that pose."""
        d = self.data
        z = float(d.qpos[self.index.base_qpos + 2])
        self._set_base_qpos(x, y, z, yaw)
        d.qvel[self.index.base_dof : self.index.base_dof + 6] = 0.0
        d.qvel[self._wheel_v] = 0.0
        self._target_v = self._target_w = self._ref_v = self._ref_w = 0.0
        self._hold_wheels()
        self._command_time = -math.inf
        self._last_rate_sample = None  # the detector jumped: no integral across it
        mujoco.mj_forward(self.model, d)
        self._kinematics_fresh = True
        self.odometry_integrator.reset(
            x, y, yaw, stamp=float(d.time), angles=d.qpos[self._wheel_q].copy()
        )
        self._recheck_safety_now()

    def restore(self, stamp: float, base: tuple[float, float, float], arm: Sequence[float]) -> None:
        """Continue from a stored state, as a restarted driver finds the robot where it was:
        the clock at ``stamp`` (s), the base at ``base`` (x, y, yaw in ``map``) and the arm
        at ``arm`` (rad), both at rest. Odometry restarts there (``odom`` = ``map`` again,
        as after :meth:`reset`), in this process's new :attr:`odometry_epoch`.

        Raises:
            TrajectoryError: ``joint_limit`` if ``arm`` is outside the joint ranges.
        """
        if not (math.isfinite(stamp) and stamp >= 0.0):
            raise SimConfigError(f"stored sim time must be finite and >= 0, got {stamp}")
        self.reset()
        self.data.time = stamp
        self.set_arm_configuration(list(arm))
        self.teleport_base(*base)
        self._next_odometry = stamp + self._odometry_period - 1e-9

    def _compute_wheel_inertia(self) -> list[list[float]]:
        """Robot inertia seen by the two wheels, kg·m² (2×2): Jᵀ M J with J the map from
        wheel rates to generalised velocities of rolling without slip."""
        m, d = self.model, self.data
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        _, _, yaw = self.base_pose()
        r, b = BASE.wheel_radius, BASE.wheel_separation
        jac = np.zeros((m.nv, 2))
        v0 = self.index.base_dof
        for k, sign in ((0, -1.0), (1, 1.0)):
            jac[v0 + 0, k] = 0.5 * r * math.cos(yaw)
            jac[v0 + 1, k] = 0.5 * r * math.sin(yaw)
            jac[v0 + 5, k] = sign * r / b  # free-joint angular velocity is body-frame
            jac[int(self.index.wheel_dof[k]), k] = 1.0
        inertia = jac.T @ full @ jac
        return [
            [float(inertia[0, 0]), float(inertia[0, 1])],
            [float(inertia[1, 0]), float(inertia[1, 1])],
        ]

    def _hold_wheels(self) -> None:
        """Wheel references at the current wheel angles, at rest."""
        self._wheel_rate_left = self._wheel_rate_right = 0.0
        self._wheel_qfrc_applied[:] = 0.0
        self._wheel_feedforward_on = False
        self._wheel_ref_left = float(self._wheel_qpos[0])
        self._wheel_ref_right = float(self._wheel_qpos[1])
        self.data.ctrl[self._left_act] = self._wheel_ref_left
        self.data.ctrl[self._right_act] = self._wheel_ref_right

    def _set_base_qpos(self, x: float, y: float, z: float, yaw: float) -> None:
        a = self.index.base_qpos
        self.data.qpos[a : a + 3] = [x, y, z]
        self.data.qpos[a + 3 : a + 7] = [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]

    # ---------------------------------------------------------------- reading
    def _ensure_kinematics(self) -> None:
        # After mj_step the positions are new but the frames are from the step's start.
        if not self._kinematics_fresh:
            mujoco.mj_kinematics(self.model, self.data)
            self._kinematics_fresh = True

    def arm_positions(self) -> FloatArray:
        """Measured arm joint positions, rad, ``ARM_JOINTS`` order."""
        return np.array(self.data.qpos[self._arm_q], dtype=np.float64)

    def base_pose(self) -> tuple[float, float, float]:
        """True base pose (x, y, yaw) in ``map``, m and rad."""
        a = self.index.base_qpos
        q = self.data.qpos
        w, qx, qy, qz = q[a + 3], q[a + 4], q[a + 5], q[a + 6]
        yaw = math.atan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        return float(q[a]), float(q[a + 1]), yaw

    def site_pose(self, site: int) -> FloatArray:
        """4×4 pose of a model site in ``map``."""
        self._ensure_kinematics()
        out = np.eye(4)
        out[:3, :3] = self.data.site_xmat[site].reshape(3, 3)
        out[:3, 3] = self.data.site_xpos[site]
        return out

    def detector_pose(self) -> FloatArray:
        """4×4 pose of the ``detector`` frame in ``map``."""
        return self.site_pose(self.index.detector_site)

    def true_dose_rate(self) -> float:
        """Noise-free ambient dose rate at the detector centre now, µSv/h (evaluation and
        tests): the world's radiation model with a point detector."""
        self._ensure_kinematics()
        position = self.data.site_xpos[self.index.detector_site]
        return float(self.radiation_field.dose_rate(position.reshape(1, 3))[0])

    def detector_count_rate(self) -> float:
        """Mean recorded count rate of the detector now, counts/s (its pose included:
        the realistic model's crystal, angular efficiency and dead time)."""
        self._ensure_kinematics()
        site = self.index.detector_site
        position = self.data.site_xpos[site].reshape(1, 3)
        axis = self.data.site_xmat[site].reshape(3, 3)[:, 2].reshape(1, 3)
        return float(self.radiation_field.count_rate(position, axis)[0])

    def scan(self) -> LaserScan:
        """A lidar scan now (frame ``lidar``); beams without a return within range are ``+inf``."""
        cfg = self.config
        self._ensure_kinematics()
        d = self.data
        site = self.index.lidar_site
        np.dot(self._lidar_dirs, d.site_xmat[site].reshape(3, 3).T, out=self._lidar_world_dirs)
        mujoco.mj_multiRay(
            self.model,
            d,
            d.site_xpos[site],
            self._lidar_world_dirs.reshape(-1),
            self._lidar_groups,
            1,
            -1,
            self._lidar_geomid,
            self._lidar_dist,
            None,
            cfg.lidar_beams,
            cfg.lidar_range_max,
        )
        ranges = self._lidar_dist
        if cfg.lidar_noise_std_m > 0.0:
            ranges = ranges + cfg.lidar_noise_std_m * self.rng.standard_normal(len(ranges))
            np.maximum(ranges, 0.0, out=ranges)
        else:
            ranges = ranges.copy()
        # No return (geomid −1) or beyond the maximum range (after noise): +inf (REP-117).
        ranges[(self._lidar_geomid < 0) | (ranges > cfg.lidar_range_max)] = np.inf
        return LaserScan(
            stamp=self.time,
            frame_id="lidar",
            angle_min=cfg.lidar_angle_min,
            angle_max=cfg.lidar_angle_min + cfg.lidar_angle_increment * (cfg.lidar_beams - 1),
            angle_increment=cfg.lidar_angle_increment,
            time_increment=0.0,  # every beam is cast at the same instant
            scan_time=1.0 / cfg.lidar_hz,
            range_min=cfg.lidar_range_min,
            range_max=cfg.lidar_range_max,
            ranges=ranges.tolist(),
        )

    def odometry(self) -> Odometry:
        """Wheel odometry (pose in ``odom``, twist in ``base_link``) at its last update."""
        odo = self.odometry_integrator
        noise = self.config.odometry_noise
        fraction = math.sqrt(
            noise.encoder_noise_std**2 + noise.slip_std**2 + noise.wheel_radius_error_std**2
        )
        sigma_xy = 1e-3 + fraction * odo.distance_travelled
        sigma_yaw = (
            1e-3 + fraction * odo.distance_travelled * math.sqrt(2.0) / BASE.wheel_separation
        )
        pose_cov = [0.0] * 36
        pose_cov[0] = pose_cov[7] = sigma_xy**2
        pose_cov[14] = pose_cov[21] = pose_cov[28] = 1e-6
        pose_cov[35] = sigma_yaw**2
        twist_cov = [0.0] * 36
        twist_cov[0] = (fraction * abs(odo.linear_x) + 1e-3) ** 2
        twist_cov[7] = twist_cov[14] = twist_cov[21] = twist_cov[28] = 1e-6
        twist_cov[35] = (fraction * abs(odo.angular_z) + 1e-3) ** 2
        return Odometry(
            stamp=odo.stamp,
            epoch=self.odometry_epoch,
            frame_id="odom",
            child_frame_id="base_link",
            pose=PoseWithCovarianceBody(
                pose=Pose(
                    position=Vector3(odo.x, odo.y, 0.0), orientation=yaw_to_quaternion(odo.yaw)
                ),
                covariance=pose_cov,
            ),
            twist=TwistWithCovarianceBody(
                twist=TwistVector(
                    linear=Vector3(odo.linear_x, 0.0, 0.0), angular=Vector3(0.0, 0.0, odo.angular_z)
                ),
                covariance=twist_cov,
            ),
        )

    def ground_truth(self) -> Odometry:
        """True base pose in ``map`` (3D, from the free joint) and twist in ``base_link``."""
        d = self.data
        a = self.index.base_qpos
        v = self.index.base_dof
        px, py, pz, qw, qx, qy, qz = d.qpos[a : a + 7].tolist()
        vx, vy, vz, wx, wy, wz = d.qvel[v : v + 6].tolist()
        # World linear velocity into the body frame: rotate by the conjugate quaternion
        # (v' = v + w t + u × t with u = −q_vec, t = 2 u × v). Plain floats: this runs at 50 Hz.
        ux, uy, uz = -qx, -qy, -qz
        tx, ty, tz = 2.0 * (uy * vz - uz * vy), 2.0 * (uz * vx - ux * vz), 2.0 * (ux * vy - uy * vx)
        bx = vx + qw * tx + (uy * tz - uz * ty)
        by = vy + qw * ty + (uz * tx - ux * tz)
        bz = vz + qw * tz + (ux * ty - uy * tx)
        return Odometry(
            stamp=float(d.time),
            frame_id="map",
            child_frame_id="base_link",
            pose=PoseWithCovarianceBody(
                pose=Pose(position=Vector3(px, py, pz), orientation=Quaternion(qx, qy, qz, qw))
            ),
            twist=TwistWithCovarianceBody(
                # Free-joint angular velocity is already in the body frame.
                twist=TwistVector(linear=Vector3(bx, by, bz), angular=Vector3(wx, wy, wz))
            ),
        )

    def joint_states(self) -> JointState:
        """Arm joints (``ARM_JOINTS`` order, first) then the two wheel joints.

        ``effort`` is the total joint torque from the servos and the feed-forwards (gravity
        for the arm, acceleration for the wheels), N·m.
        """
        d = self.data
        arm_v, wheel_v = self._arm_v, self._wheel_v
        torque = d.qfrc_actuator + d.qfrc_applied
        return JointState(
            stamp=float(d.time),
            frame_id="base_link",
            name=self._joint_names,
            position=d.qpos[self._arm_q].tolist() + d.qpos[self._wheel_q].tolist(),
            velocity=d.qvel[arm_v].tolist() + d.qvel[wheel_v].tolist(),
            effort=torque[arm_v].tolist() + torque[wheel_v].tolist(),
        )

    def radiation(self, dwell_s: float) -> RadiationReading:
        """One detector integration over the last ``dwell_s`` s, stamped now.

        Counts ~ Poisson(∫ recorded count rate dt) of the world's radiation model
        (:class:`~amber.services.sim.radiation.RadiationField`: the detector's pose, and in
        the realistic model its response and dead time). When the previous reading was taken
        exactly ``dwell_s`` ago with no teleport or reset since (back-to-back readings, as
        the node's stream takes them), the integral is the trapezoid between the rate then
        and now, so a reading taken while the arm moves averages the path; otherwise it is
        the rate now × dwell. ``dose_rate_usv_h`` is the estimate counts / dwell /
        sensitivity (what a real instrument reports).
        """
        if not dwell_s > 0.0:
            raise ValueError("dwell_s must be > 0")
        now = float(self.data.time)
        rate_now = self.detector_count_rate()
        previous = self._last_rate_sample
        if previous is not None and abs(now - previous[0] - dwell_s) < 0.5 * self._dt:
            mean_rate = 0.5 * (previous[1] + rate_now)
        else:
            mean_rate = rate_now
        self._last_rate_sample = (now, rate_now)
        sensitivity = self.config.detector_sensitivity_cps_per_usv_h
        counts = self.radiation_field.sample(mean_rate, dwell_s, self.rng)
        return RadiationReading(
            stamp=now,
            frame_id="detector",
            dose_rate_usv_h=counts / (dwell_s * sensitivity),
            counts=counts,
            dwell_s=dwell_s,
        )

    def _depth_directions(self) -> FloatArray:
        """Unit rays of the pinhole depth grid in ``depth_sensor`` (x optical axis, y left, z up)."""
        cfg = self.config
        u = np.linspace(1.0, -1.0, cfg.depth_width) * math.tan(cfg.depth_hfov / 2.0)
        v = np.linspace(1.0, -1.0, cfg.depth_height) * math.tan(cfg.depth_vfov / 2.0)
        uu, vv = np.meshgrid(u, v)
        rays = np.stack([np.ones(uu.size), uu.ravel(), vv.ravel()], axis=1)
        return np.asarray(rays / np.linalg.norm(rays, axis=1, keepdims=True), dtype=np.float64)

    def points(self, mount: DepthMount | None = None) -> PointCloud:
        """A depth camera's point cloud now (frame ``mount.frame``, default ``depth_sensor``;
        float32 x, y, z, m). ``mount`` may be any :class:`DepthMount` on the base (the
        coverage benchmark tries candidates).

        Robot geoms are not seen (self-filtered); the floor, walls and obstacles are.
        Points outside ``[depth_range_min, depth_range_max]`` along the optical axis are
        dropped.
        """
        cfg = self.config
        mount = mount or DEPTH_SENSORS[0]
        self._ensure_kinematics()
        d = self.data
        body = self.index.base_body
        base_rotation = d.xmat[body].reshape(3, 3)
        local = mount.transform()
        rotation = base_rotation @ local[:3, :3]
        origin = d.xpos[body] + base_rotation @ local[:3, 3]
        directions = self._depth_dirs @ rotation.T
        mujoco.mj_multiRay(
            self.model,
            d,
            origin,
            directions.reshape(-1),
            self._depth_groups,
            1,
            -1,
            self._depth_geomid,
            self._depth_dist,
            None,
            len(self._depth_dirs),
            cfg.depth_range_max * 2.0,
        )
        hit = self._depth_geomid >= 0
        dist = self._depth_dist[hit]
        dirs = self._depth_dirs[hit]
        depth = dist * dirs[:, 0]
        if cfg.depth_noise_std_m > 0.0:
            depth_noisy = depth + cfg.depth_noise_std_m * depth**2 * self.rng.standard_normal(
                len(depth)
            )
            dist = dist * depth_noisy / np.where(depth > 0, depth, 1.0)
            depth = depth_noisy
        keep = (depth >= cfg.depth_range_min) & (depth <= cfg.depth_range_max)
        points = (dirs[keep] * dist[keep, None]).astype("<f4")
        return PointCloud(
            stamp=self.time,
            frame_id=mount.frame,
            height=1,
            width=len(points),
            row_step=12 * len(points),
            data=points.tobytes(),
        )


def yaw_of(pose: Pose) -> float:
    """Yaw of a ``Pose`` message, rad (convenience for tests and tools)."""
    q = pose.orientation
    return wrap_angle(
        math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    )
