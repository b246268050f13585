"""Differential-drive odometry motion model (α1–α4).

``sample_motion_model_odometry`` of Probabilistic Robotics (Thrun, Burgard, Fox 2005,
§5.4, table 5.6). The odometry change between two ``odom`` poses is decomposed into a
rotation ``δrot1`` towards the direction of travel, a translation ``δtrans`` and a final
rotation ``δrot2``; each is perturbed by zero-mean Gaussian noise whose *variance* is

* ``δrot1``: ``α1 δrot1² + α2 δtrans²``
* ``δtrans``: ``α3 δtrans² + α4 (δrot1² + δrot2²)``
* ``δrot2``: ``α1 δrot2² + α2 δtrans²``

and the perturbed motion is applied to each particle. Two practical details as in ROS
AMCL's ``diff`` model: below 1 cm of translation ``δrot1`` is taken as 0 (its direction is
meaningless), and for backward motion the rotation noise uses the smaller of ``δrot1`` and
``π − δrot1`` so driving backwards is not mistaken for a half turn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np
from numpy.typing import NDArray

from amber.common.geometry import SE2, wrap_angle

FloatArray = NDArray[np.float64]

MIN_TRANSLATION_FOR_HEADING = 0.01
"""Below this translation (m) the direction of travel is undefined: δrot1 = 0."""


@dataclass(frozen=True)
class OdometryDelta:
    """An odometry increment decomposed as (δrot1, δtrans, δrot2), rad / m / rad."""

    rot1: float
    trans: float
    rot2: float

    @classmethod
    def between(cls, before: SE2, after: SE2) -> OdometryDelta:
        """Decompose the motion from ``before`` to ``after`` (both in ``odom``)."""
        dx, dy = after.x - before.x, after.y - before.y
        trans = math.hypot(dx, dy)
        rot1 = (
            0.0
            if trans < MIN_TRANSLATION_FOR_HEADING
            else wrap_angle(math.atan2(dy, dx) - before.yaw)
        )
        rot2 = wrap_angle(after.yaw - before.yaw - rot1)
        return cls(rot1, trans, rot2)


class OdometryMotionModel(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Noise parameters α1–α4 (dimensionless; variances scale with the squared motion).

    Attributes:
        alpha1: Rotation noise from rotation.
        alpha2: Rotation noise from translation (rad²/m²).
        alpha3: Translation noise from translation.
        alpha4: Translation noise from rotation (m²/rad²).
    """

    alpha1: float = 0.05
    alpha2: float = 0.02
    alpha3: float = 0.05
    alpha4: float = 0.02

    def variances(self, delta: OdometryDelta) -> tuple[float, float, float]:
        """Noise variances of (δrot1, δtrans, δrot2) for ``delta``."""
        # Backward motion: measure the heading change from the reversed direction.
        rot1 = min(abs(delta.rot1), abs(wrap_angle(delta.rot1 - math.pi)))
        rot2 = min(abs(delta.rot2), abs(wrap_angle(delta.rot2 - math.pi)))
        var_rot1 = self.alpha1 * rot1**2 + self.alpha2 * delta.trans**2
        var_trans = self.alpha3 * delta.trans**2 + self.alpha4 * (rot1**2 + rot2**2)
        var_rot2 = self.alpha1 * rot2**2 + self.alpha2 * delta.trans**2
        return var_rot1, var_trans, var_rot2

    def sample(
        self, particles: FloatArray, delta: OdometryDelta, rng: np.random.Generator
    ) -> FloatArray:
        """Move (N, 3) particles (x, y, yaw) by a noisy copy of ``delta``; returns a new array."""
        n = len(particles)
        var_rot1, var_trans, var_rot2 = self.variances(delta)
        rot1 = delta.rot1 - rng.normal(0.0, math.sqrt(var_rot1), n)
        trans = delta.trans - rng.normal(0.0, math.sqrt(var_trans), n)
        rot2 = delta.rot2 - rng.normal(0.0, math.sqrt(var_rot2), n)
        out = np.empty_like(particles)
        heading = particles[:, 2] + rot1
        out[:, 0] = particles[:, 0] + trans * np.cos(heading)
        out[:, 1] = particles[:, 1] + trans * np.sin(heading)
        out[:, 2] = (particles[:, 2] + rot1 + rot2 + np.pi) % (2 * np.pi) - np.pi
        return out
