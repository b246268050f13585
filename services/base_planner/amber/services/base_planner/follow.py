"""Path following at a given speed: the base drives a given polyline (e.g. parallel to a
wall) at a constant speed, forwards or backwards, holding the lateral error small.

The lateral law is the linearised unicycle tracking controller (Samson 1993; the
Kanayama-type state feedback Nav2's pure pursuit approximates): with ``e`` the signed
lateral offset from the path (left of the path's direction positive) and ``eθ`` the
heading error against the direction the base faces along it (the tangent, or its opposite
when the base drives backwards), ė = |v| sin eθ in both directions, and

    ω = κ v − k_y |v| e − k_θ |v| sin eθ

gives ë ≈ −k_y v² e − k_θ |v| ė: a second-order system with
natural frequency |v| √k_y and damping k_θ / (2 √k_y), independent of the speed in
distance travelled (errors decay over the same path length at any speed). The speed
ramps up and down at the base's acceleration limit so it stops at the path's end.

No bus, no map: the caller gives the pose (``map``, brought forward with odometry) and
publishes the command; the path must be free (the mission plans it through the map's free
space along a wall section).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np
from numpy.typing import NDArray

from amber.common.params import require
from amber.common.robot import BASE

FloatArray = NDArray[np.float64]


class FollowConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Tunables of path following (m, rad, s).

    Attributes:
        rate_hz: Control rate of the follow action, Hz of sim time.
        lateral_gain: k_y of the lateral law, 1/m² (natural frequency |v| √k_y).
        heading_gain: k_θ of the lateral law, 1/m (damping k_θ / (2 √k_y)).
        max_angular_speed: Largest yaw rate commanded, rad/s.
        acceleration: Speed ramp at the start and the end, m/s².
        max_lateral_error: The goal aborts (``off_path``) beyond this lateral error, m.
        max_heading_error: The goal aborts (``off_path``) beyond this heading error, rad.
        end_tolerance: The goal succeeds when the base is this close (along the path) to
            its end, m.
    """

    rate_hz: float = 50.0
    lateral_gain: float = 16.0
    heading_gain: float = 6.0
    max_angular_speed: float = 0.6
    acceleration: float = 0.4
    max_lateral_error: float = 0.15
    max_heading_error: float = 0.5
    end_tolerance: float = 0.01

    def __post_init__(self) -> None:
        for name in (
            "rate_hz",
            "lateral_gain",
            "heading_gain",
            "max_angular_speed",
            "acceleration",
            "max_lateral_error",
            "max_heading_error",
            "end_tolerance",
        ):
            require(getattr(self, name) > 0, name, "must be > 0")
        require(
            self.acceleration <= BASE.max_linear_accel,
            "acceleration",
            f"must be <= the base's {BASE.max_linear_accel} m/s²",
        )


@dataclass(frozen=True)
class PathProjection:
    """Where a pose stands against the path.

    Attributes:
        progress: Arc length of the nearest path point from the start, m.
        lateral: Signed offset, left of the path's direction positive, m.
        heading: Path tangent's heading at that point, rad.
        segment: Index of the path segment.
    """

    progress: float
    lateral: float
    heading: float
    segment: int


@dataclass(frozen=True)
class FollowStep:
    """One control output."""

    linear: float
    angular: float
    lateral_error: float
    heading_error: float
    progress: float
    done: bool


class PathFollower:
    """Follows ``points`` ((N, 2) in ``map``, N ≥ 2) at ``speed`` m/s (negative: the base
    drives backwards along them, facing the other way)."""

    def __init__(
        self, points: FloatArray, speed: float, config: FollowConfig | None = None
    ) -> None:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if len(points) < 2:
            raise ValueError("a path to follow needs at least two points")
        if speed == 0.0 or abs(speed) > BASE.max_linear_speed:
            raise ValueError(f"speed must be non-zero and within ±{BASE.max_linear_speed} m/s")
        keep = np.r_[True, np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-9]
        self.points = points[keep]
        if len(self.points) < 2:
            raise ValueError("a path to follow needs two distinct points")
        self.speed = float(speed)
        self.config = config or FollowConfig()
        deltas = np.diff(self.points, axis=0)
        self._lengths = np.linalg.norm(deltas, axis=1)
        self._tangents = deltas / self._lengths[:, None]
        self._headings = np.arctan2(self._tangents[:, 1], self._tangents[:, 0])
        self._cumulative = np.concatenate([[0.0], np.cumsum(self._lengths)])
        self.length = float(self._cumulative[-1])
        self._segment = 0
        self._command = 0.0

    def hold(self) -> None:
        """The base was stopped (e.g. on a stale pose): ramp up again from rest."""
        self._command = 0.0

    def project(self, x: float, y: float) -> PathProjection:
        """The pose's projection on the path (segments searched from the last one on, so a
        path that passes near itself is followed in order)."""
        best: PathProjection | None = None
        best_d = math.inf
        for k in range(self._segment, len(self._lengths)):
            rel = np.array([x, y]) - self.points[k]
            along = float(np.clip(rel @ self._tangents[k], 0.0, self._lengths[k]))
            if k == len(self._lengths) - 1:
                along = float(rel @ self._tangents[k])  # beyond the end: keep measuring
            foot = self.points[k] + along * self._tangents[k]
            offset = np.array([x, y]) - foot
            d = float(np.hypot(*offset))
            if d < best_d - 1e-12:
                t = self._tangents[k]
                lateral = float(t[0] * offset[1] - t[1] * offset[0])
                best_d = d
                best = PathProjection(
                    progress=float(self._cumulative[k] + along),
                    lateral=lateral,
                    heading=float(self._headings[k]),
                    segment=k,
                )
            elif d > best_d + 0.5:
                break
        assert best is not None
        self._segment = best.segment
        return best

    def step(self, pose: tuple[float, float, float], dt: float) -> FollowStep:
        """The command for the base at ``pose`` (x, y, yaw in ``map``), ``dt`` s after the
        previous step."""
        c = self.config
        x, y, yaw = pose
        p = self.project(x, y)
        forward = self.speed > 0.0
        # Driving backwards the base faces against the path's direction.
        facing = p.heading if forward else p.heading + math.pi
        heading_error = _wrap(yaw - facing)
        remaining = self.length - p.progress
        if remaining <= c.end_tolerance:
            self._command = 0.0
            return FollowStep(0.0, 0.0, p.lateral, heading_error, p.progress, True)
        # Ramp up at the acceleration limit, and down so the base stops at the end.
        stop_speed = math.sqrt(2.0 * c.acceleration * max(0.0, remaining - c.end_tolerance))
        # (never below a creep near the end, so the base does not stall short of it)
        creep = min(0.02, abs(self.speed))
        speed = min(
            abs(self.speed), abs(self._command) + c.acceleration * dt, max(stop_speed, creep)
        )
        v = speed if forward else -speed
        self._command = v
        # ė = |v| sin eθ forwards and backwards (eθ against the way the base faces), so
        # both gains scale with |v|; straight segments: no curvature feed-forward.
        omega = -c.lateral_gain * speed * p.lateral - c.heading_gain * speed * math.sin(
            heading_error
        )
        omega = float(np.clip(omega, -c.max_angular_speed, c.max_angular_speed))
        return FollowStep(v, omega, p.lateral, heading_error, p.progress, False)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
