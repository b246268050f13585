"""Wheel-encoder odometry with a drift model (pure, no MuJoCo).

The sim feeds the true wheel joint angles (the encoders) at ``odometry_hz``; this
class turns each increment into a distance with three error terms, then integrates
the differential-drive kinematics (midpoint rule) into the ``odom`` pose:

* ``wheel_radius_error_std``: each wheel's effective radius differs from the nominal by
  a factor drawn once per reset (tyre wear, load): a systematic error, the main cause
  of heading drift on real wheelchairs.
* ``slip_std`` / ``slip_time_constant_s``: per-wheel slip as a first-order Gauss–Markov
  process (correlated over the time constant), so it does not average out quickly.
* ``encoder_noise_std``: white multiplicative noise on each increment.

Physical slip of the MuJoCo wheel contacts comes on top, since the encoders read the
simulated wheel joints. With all three terms 0 odometry equals the ideal integration
of the wheel rotations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from amber.common.geometry import wrap_angle

STANDSTILL_RAD = 1e-7
"""Wheel increments below this (rad, ≈ 16 nm of travel) count as standing still."""


@dataclass(frozen=True)
class OdometryNoise:
    """Error model parameters (dimensionless fractions of each wheel's travel)."""

    encoder_noise_std: float = 0.01
    slip_std: float = 0.01
    slip_time_constant_s: float = 2.0
    wheel_radius_error_std: float = 0.003


class WheelOdometry:
    """Integrates wheel encoder readings into a planar ``odom`` pose and body twist.

    Args:
        wheel_radius: Nominal drive wheel radius, m.
        wheel_separation: Distance between the wheel contact points, m.
        noise: Error model.
        rng: Random generator (seeded by the sim).
    """

    def __init__(
        self,
        wheel_radius: float,
        wheel_separation: float,
        noise: OdometryNoise,
        rng: np.random.Generator,
    ) -> None:
        self.wheel_radius = wheel_radius
        self.wheel_separation = wheel_separation
        self.noise = noise
        self.rng = rng
        self.x = 0.0
        self.y = 0.0
        self.yaw = 0.0
        self.linear_x = 0.0
        self.angular_z = 0.0
        self.stamp = 0.0
        self.distance_travelled = 0.0
        self._has_angles = False
        self._last_left = self._last_right = 0.0
        self._slip_left = self._slip_right = 0.0
        self._slip_stamp = 0.0
        self._scale_left = self._scale_right = 1.0
        self._pool: list[float] = []
        self._pool_index = 0
        self.reset(0.0, 0.0, 0.0, stamp=0.0, angles=None)

    def reset(
        self, x: float, y: float, yaw: float, *, stamp: float, angles: np.ndarray | None
    ) -> None:
        """Set the pose (m, rad, ``odom``), forget motion, redraw the radius errors."""
        self.x, self.y, self.yaw = x, y, wrap_angle(yaw)
        self.linear_x = self.angular_z = 0.0
        self.stamp = stamp
        self.distance_travelled = 0.0
        self._has_angles = angles is not None
        if angles is not None:
            self._last_left, self._last_right = float(angles[0]), float(angles[1])
        self._slip_left = self._slip_right = 0.0
        self._slip_stamp = stamp
        self._pool = []
        self._pool_index = 0
        scale = 1.0 + self.noise.wheel_radius_error_std * self.rng.standard_normal(2)
        self._scale_left, self._scale_right = float(scale[0]), float(scale[1])

    def set_pose(self, x: float, y: float, yaw: float) -> None:
        """Overwrite the pose only (keeps encoder state and error draws)."""
        self.x, self.y, self.yaw = x, y, wrap_angle(yaw)

    @property
    def last_angles(self) -> tuple[float, float]:
        """The (left, right) wheel angles of the last update, rad."""
        return self._last_left, self._last_right

    def _normal(self) -> float:
        """A standard normal draw from a pre-drawn block (one numpy call per 512 draws)."""
        if self._pool_index >= len(self._pool):
            self._pool = self.rng.standard_normal(512).tolist()
            self._pool_index = 0
        value = self._pool[self._pool_index]
        self._pool_index += 1
        return float(value)

    def update(self, angles: np.ndarray, stamp: float) -> None:
        """Feed the (left, right) wheel angles (rad) read at sim time ``stamp`` (s)."""
        left_angle, right_angle = float(angles[0]), float(angles[1])
        if not self._has_angles:
            self._has_angles = True
            self._last_left, self._last_right = left_angle, right_angle
            self.stamp = stamp
            return
        dt = stamp - self.stamp
        inc_left, inc_right = left_angle - self._last_left, right_angle - self._last_right
        self._last_left, self._last_right = left_angle, right_angle
        self.stamp = stamp
        if dt <= 0.0:
            return
        if abs(inc_left) < STANDSTILL_RAD and abs(inc_right) < STANDSTILL_RAD:
            # Standing still: nothing to integrate. The slip process is advanced exactly over
            # the whole pause when the wheels turn again (Ornstein–Uhlenbeck transition).
            self.linear_x = self.angular_z = 0.0
            return
        noise = self.noise
        if noise.slip_std > 0.0:
            slip_dt = stamp - self._slip_stamp  # since the last moving update (or reset)
            self._slip_stamp = stamp
            decay = math.exp(-slip_dt / noise.slip_time_constant_s)
            kick = noise.slip_std * math.sqrt(1.0 - decay * decay)
            self._slip_left = self._slip_left * decay + kick * self._normal()
            self._slip_right = self._slip_right * decay + kick * self._normal()
        white_left = white_right = 0.0
        if noise.encoder_noise_std > 0.0:
            white_left = noise.encoder_noise_std * self._normal()
            white_right = noise.encoder_noise_std * self._normal()
        r = self.wheel_radius
        left = inc_left * r * self._scale_left * (1.0 + self._slip_left + white_left)
        right = inc_right * r * self._scale_right * (1.0 + self._slip_right + white_right)
        ds = 0.5 * (left + right)
        dyaw = (right - left) / self.wheel_separation
        heading = self.yaw + 0.5 * dyaw  # midpoint rule: exact for constant curvature to O(dyaw³)
        self.x += ds * math.cos(heading)
        self.y += ds * math.sin(heading)
        self.yaw = wrap_angle(self.yaw + dyaw)
        self.linear_x = ds / dt
        self.angular_z = dyaw / dt
        self.distance_travelled += abs(ds)
