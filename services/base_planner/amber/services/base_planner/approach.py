"""Final approach: slow down, stop inside the xy tolerance, rotate in place to the goal
yaw — with latches and hysteresis so the base never oscillates around the goal.

The seed's base oscillated at goals because position and heading were servoed at the
same time with a tolerance tighter than its control could hold. Here the phases are
separated and each ends in a latch:

1. ``translate``: when the base is behind the goal within a 45° cone and faces
   roughly along the goal yaw (the global plan ends on a straight lead-in along it),
   it tracks the goal's heading line — a desired heading ``−atan(k_y·y)`` makes the
   lateral error ``y`` decay by ``exp(−k_y)`` per metre driven — with a speed profile
   ``min(v_max, k·s, √(2·a·s))`` on the distance ``s`` left along the line (never more
   than it can stop from), forward or backward; if it ends off the line by more than
   ``retry_fraction · xy_tolerance`` it backs up and tries again (at most
   ``max_retries``, then finishes like the next case). Otherwise it steers at the goal
   point, and within
   ``near_distance`` (where the bearing of the point is ill-conditioned for steering
   while driving) it turns in place to face the point, forward or backward, then drives
   straight at it. The xy latch closes when the distance falls below
   ``xy_stop_fraction · xy_tolerance``, and opens again only if the distance exceeds
   ``xy_unlatch_factor · xy_tolerance`` (hysteresis).
2. ``rotate``: turn in place with ``min(ω_max, k·|e|, √(2·α·|e|))``, never below
   ``min_yaw_rate``. The turn direction is chosen once; an overshoot that is already
   inside the yaw tolerance ends the phase instead of turning back, and a larger one
   (only possible under a disturbance) allows a reversal at half speed.
3. ``done``: zero command, held until the pose drifts beyond the unlatch thresholds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import msgspec

from amber.common.geometry import wrap_angle
from amber.common.params import require

Phase = Literal["translate", "rotate", "done"]


class ApproachConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Final approach: line tracking or point seeking, the xy latch, then the rotation in
    place (module docstring)."""

    max_speed: float = 0.20
    """Linear speed limit of the approach, m/s."""
    linear_gain: float = 3.0
    """Speed per metre left (``k`` of ``min(v_max, k·s, √(2·a·s))``), 1/s. Below
    ``2·a/k²`` (8 cm) the linear term rules: an exponential stop with time constant
    ``1/k``; 1.2 spent ~2.6 s per stop in its tail."""
    linear_decel: float = 0.35
    """Deceleration of the speed profile (``a``), m/s²."""
    min_speed: float = 0.01
    """Lowest linear speed while still driving, m/s."""
    heading_gain: float = 2.0
    """Yaw rate per rad of bearing to the goal point while seeking it, 1/s."""
    near_distance: float = 0.12
    """Within this distance of the goal point it turns in place to face it, then drives
    straight (steering is ill-conditioned that close), m; also the cone's apex offset."""
    near_yaw_rate: float = 0.15
    """Yaw-rate limit while driving straight at the point when near, rad/s."""
    near_turn_angle: float = 0.25
    """Bearing above which the near turn-in-place starts, rad."""
    near_turn_release: float = 0.05
    """Bearing below which the near turn-in-place ends (hysteresis), rad."""
    max_yaw_rate: float = 0.6
    """Yaw-rate limit of every phase, rad/s."""
    yaw_gain: float = 4.0
    """Yaw rate per rad of heading error in turns in place (``k``), 1/s."""
    yaw_decel: float = 1.0
    """Yaw deceleration of the rotation profile (``α``), rad/s²."""
    min_yaw_rate: float = 0.02
    """Lowest yaw rate of a turn in place, rad/s."""
    xy_stop_fraction: float = 0.15
    """The xy latch closes below this fraction of the goal's xy tolerance."""
    xy_unlatch_factor: float = 2.5
    """The xy latch opens again beyond this multiple of the xy tolerance."""
    yaw_stop_fraction: float = 0.25
    """The rotation ends below this fraction of the goal's yaw tolerance."""
    yaw_unlatch_factor: float = 3.0
    """``done`` rotates again beyond this multiple of the yaw tolerance."""
    along_stop: float = 0.002
    """Line tracking stops within this distance along the line from the goal, m."""
    line_heading_limit: float = 1.6
    """Line tracking needs the heading within this of the goal yaw, rad."""
    retry_heading_limit: float = 0.5
    """A back-up retry stops if the heading drifts beyond this from the goal yaw, rad."""
    align_angle: float = 0.6
    """Heading error to the line's desired heading above which it turns in place onto it
    first, rad."""
    align_release: float = 0.1
    """... and below which that turn ends (hysteresis), rad."""
    line_heading_gain: float = 3.0
    """Yaw rate per rad of heading error while tracking the line (``k_θ``), 1/s."""
    line_lateral_gain: float = 10.0
    """Desired heading ``−atan(k_y·y)`` per metre off the line (``k_y``), 1/m."""
    retry_distance: float = 0.25
    """A retry backs up this far along the line, m."""
    retry_speed: float = 0.1
    """Speed of the back-up, m/s."""
    max_retries: int = 2
    """Back-up retries before finishing on the point instead."""
    retry_fraction: float = 0.33
    """Ending off the line by more than this fraction of the xy tolerance triggers a retry."""

    def __post_init__(self) -> None:
        require(self.max_speed > 0, "max_speed", "must be > 0")
        require(self.max_yaw_rate > 0, "max_yaw_rate", "must be > 0")
        require(0 <= self.min_speed <= self.max_speed, "min_speed", "must be in [0, max_speed]")
        require(
            0 <= self.min_yaw_rate <= self.max_yaw_rate,
            "min_yaw_rate",
            "must be in [0, max_yaw_rate]",
        )
        require(self.linear_decel > 0, "linear_decel", "must be > 0")
        require(self.yaw_decel > 0, "yaw_decel", "must be > 0")
        require(
            self.xy_unlatch_factor > self.xy_stop_fraction,
            "xy_unlatch_factor",
            "must be > xy_stop_fraction",
        )
        require(
            self.yaw_unlatch_factor > self.yaw_stop_fraction,
            "yaw_unlatch_factor",
            "must be > yaw_stop_fraction",
        )
        require(
            self.near_turn_release <= self.near_turn_angle,
            "near_turn_release",
            "must be <= near_turn_angle",
        )
        require(self.align_release <= self.align_angle, "align_release", "must be <= align_angle")
        require(self.max_retries >= 0, "max_retries", "must be >= 0")


@dataclass
class FinalApproach:
    """Final-approach state machine for one goal (see module docstring).

    Attributes:
        goal: (x, y, yaw) in ``map``.
        xy_tolerance, yaw_tolerance: Goal tolerances, m and rad.
        reversals: Sign changes of the commanded yaw rate during ``rotate``.
    """

    goal: tuple[float, float, float]
    xy_tolerance: float
    yaw_tolerance: float
    config: ApproachConfig = field(default_factory=ApproachConfig)
    phase: Phase = "translate"
    reversals: int = 0
    retries: int = 0
    _backing_up: bool = False
    _aligning: bool = False
    _near_turning: bool = False
    _line_exhausted: bool = False
    _seeking: bool = False
    _near: bool = False
    _turn_sign: float = 0.0
    _last_w_sign: float = 0.0
    _yaw_rate_scale: float = 1.0

    def errors(self, pose: tuple[float, float, float]) -> tuple[float, float]:
        """(distance to the goal point m, signed yaw error rad) at ``pose``."""
        return (
            math.hypot(self.goal[0] - pose[0], self.goal[1] - pose[1]),
            wrap_angle(self.goal[2] - pose[2]),
        )

    def step(self, pose: tuple[float, float, float]) -> tuple[float, float]:
        """Command (v m/s, ω rad/s) for the robot at ``pose`` (map)."""
        c = self.config
        dist, yaw_err = self.errors(pose)
        # hysteresis: re-open latches only on a clear disturbance
        if self.phase != "translate" and dist > c.xy_unlatch_factor * self.xy_tolerance:
            self.phase = "translate"
            self._turn_sign = 0.0
        if self.phase == "done" and abs(yaw_err) > c.yaw_unlatch_factor * self.yaw_tolerance:
            self.phase = "rotate"
            self._turn_sign = 0.0
        if self.phase == "translate":
            if dist <= c.xy_stop_fraction * self.xy_tolerance:
                self.phase = "rotate"
            else:
                v, w = self._translate(pose, dist)
                if v == 0.0 and w == 0.0:
                    self.phase = "rotate"
                else:
                    return v, w
        if self.phase == "rotate":
            w = self._rotate(yaw_err)
            if w == 0.0:
                self.phase = "done"
            return 0.0, w
        return 0.0, 0.0

    def _translate(self, pose: tuple[float, float, float], dist: float) -> tuple[float, float]:
        c = self.config
        gx, gy, gyaw = self.goal
        cg, sg = math.cos(gyaw), math.sin(gyaw)
        # robot in the goal frame: s = distance still to go along the goal heading,
        # lateral = offset from the goal's heading line, heading = yaw relative to it
        rx, ry = pose[0] - gx, pose[1] - gy
        s = -(cg * rx + sg * ry)
        lateral = -sg * rx + cg * ry
        heading = wrap_angle(pose[2] - gyaw)
        if self._backing_up:
            if s >= c.retry_distance or abs(heading) > c.retry_heading_limit:
                self._backing_up = False
            else:
                return -c.retry_speed, 0.0
        # on or behind the goal's heading line, within a 45° cone: track the line
        in_cone = s > -c.near_distance and abs(lateral) <= max(c.near_distance, s)
        # once seeking the point, keep at it: on the cone's edge the two modes ask for
        # headings up to 90° apart and alternating between them never converges
        if not self._seeking and abs(heading) < c.line_heading_limit and in_cone:
            desired = -math.atan(c.line_lateral_gain * lateral)
            align_err = wrap_angle(desired - heading)
            # far off the line's heading: turn in place onto it first (with hysteresis)
            limit = c.align_release if self._aligning else c.align_angle
            self._aligning = abs(align_err) > limit and s > c.near_distance
            if self._aligning:
                rate = min(c.max_yaw_rate, c.yaw_gain * abs(align_err))
                return 0.0, math.copysign(max(rate, c.min_yaw_rate), align_err)
            if not self._line_exhausted:
                v, w = self._track_line(s, lateral, heading)
                if not self._line_exhausted:
                    return v, w
        self._seeking = True
        return self._seek_point(pose, dist)

    def _track_line(self, s: float, lateral: float, heading: float) -> tuple[float, float]:
        """Follow the goal's heading line to the goal.

        The desired heading ``θ_d = −sign(v)·atan(k_y·y)`` makes the lateral error ``y``
        decay by ``exp(−k_y)`` per metre driven, whatever the speed; ``ω = k_θ·(θ_d − θ)``
        tracks it. The speed profile stops at s = 0.
        """
        c = self.config
        if abs(s) <= c.along_stop:
            if abs(lateral) > c.retry_fraction * self.xy_tolerance:
                if self.retries < c.max_retries:
                    self.retries += 1
                    self._backing_up = True  # too far off the line: back up and try again
                    return -c.retry_speed, 0.0
                # still off after the retries: finish with turn-drive on the point
                self._line_exhausted = True
                return 0.0, 0.0
            return 0.0, 0.0
        speed = min(c.max_speed, c.linear_gain * abs(s), math.sqrt(2.0 * c.linear_decel * abs(s)))
        speed = max(speed, c.min_speed)
        speed = min(speed, abs(s) / 0.05)  # never step past the goal in one 50 ms period
        v = math.copysign(speed, s)
        desired = -math.copysign(1.0, v) * math.atan(c.line_lateral_gain * lateral)
        w = c.line_heading_gain * wrap_angle(desired - heading)
        w = max(-c.max_yaw_rate, min(c.max_yaw_rate, w))
        return v, w

    def _seek_point(self, pose: tuple[float, float, float], dist: float) -> tuple[float, float]:
        """Steer at the goal point (used when arriving far from the goal heading)."""
        c = self.config
        dx, dy = self.goal[0] - pose[0], self.goal[1] - pose[1]
        cos_y, sin_y = math.cos(pose[2]), math.sin(pose[2])
        along = cos_y * dx + sin_y * dy
        lateral = -sin_y * dx + cos_y * dy
        speed = min(c.max_speed, c.linear_gain * dist, math.sqrt(2.0 * c.linear_decel * dist))
        # near/far with hysteresis, for the same reason as the seeking latch
        self._near = dist <= c.near_distance or (self._near and dist <= 1.5 * c.near_distance)
        if not self._near:
            bearing = math.atan2(lateral, along)
            backward = abs(bearing) > math.pi / 2 and dist < 2 * c.near_distance
            if backward:  # overshoot: back up rather than turn around
                bearing = wrap_angle(bearing - math.pi)
            w = max(-c.max_yaw_rate, min(c.max_yaw_rate, c.heading_gain * bearing))
            v = speed * max(0.0, math.cos(bearing)) ** 2
            return (-v if backward else v), w
        # near: turn-drive — face the point (or its reverse) in place, then drive
        # straight at it; steering while driving this close is ill-conditioned
        if dist <= c.xy_stop_fraction * self.xy_tolerance:
            return 0.0, 0.0
        bearing = math.atan2(lateral, along)
        backward = abs(bearing) > math.pi / 2
        if backward:
            bearing = wrap_angle(bearing - math.pi)
        limit = c.near_turn_release if self._near_turning else c.near_turn_angle
        self._near_turning = abs(bearing) > limit
        if self._near_turning:
            rate = min(c.max_yaw_rate, c.yaw_gain * abs(bearing))
            return 0.0, math.copysign(max(rate, c.min_yaw_rate), bearing)
        v = min(speed, c.linear_gain * dist)
        v = max(v, c.min_speed)
        v = min(v, dist / 0.05)
        w = max(-c.near_yaw_rate, min(c.near_yaw_rate, c.heading_gain * bearing))
        return (-v if backward else v), w

    def _rotate(self, yaw_err: float) -> float:
        c = self.config
        mag = abs(yaw_err)
        if mag <= c.yaw_stop_fraction * self.yaw_tolerance:
            return 0.0
        sign = 1.0 if yaw_err > 0 else -1.0
        if self._turn_sign == 0.0:
            self._turn_sign = sign
        elif sign != self._turn_sign:
            if mag <= self.yaw_tolerance:
                return 0.0  # overshot into the tolerance: stop, do not turn back
            self._turn_sign = sign
            self._yaw_rate_scale *= 0.5
        rate = min(
            c.max_yaw_rate * self._yaw_rate_scale,
            c.yaw_gain * mag,
            math.sqrt(2.0 * c.yaw_decel * mag),
        )
        rate = max(rate, c.min_yaw_rate)
        w = self._turn_sign * rate
        w_sign = 1.0 if w > 0 else -1.0
        if self._last_w_sign != 0.0 and w_sign != self._last_w_sign:
            self.reversals += 1
        self._last_w_sign = w_sign
        return w
