"""Dynamic Window Approach local controller (Fox, Burgard & Thrun 1997), vectorised.

Each control step samples (v, ω) in the dynamic window — the velocities reachable from
the current command within one control period under the acceleration limits,
intersected with the speed limits — rolls each pair out as a constant-twist arc over
``horizon`` s, rejects rollouts whose footprint touches an obstacle of the local
costmap, and scores the rest (lower is better, every term normalised to ~[0, 1]):

* path alignment: distance of the rollout's end from the global path, and heading
  difference to the path there;
* goal progress: distance of the rollout's end to a carrot point ``lookahead`` m ahead
  on the path;
* clearance: footprint clearance along the rollout (capped);
* speed: preference for forward speed.

All rollouts are evaluated at once in numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import msgspec
import numpy as np
from numpy.typing import NDArray

from amber.common.geometry import wrap_angles
from amber.common.params import require
from amber.services.base_planner.costmap import Costmap
from amber.services.base_planner.footprint import Footprint


class DwaConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """DWA local controller: limits, sampling, rollouts and score weights (module
    docstring: every score term is normalised to about [0, 1])."""

    max_speed: float = 0.6
    """Forward speed limit, m/s."""
    min_speed: float = 0.0
    """Lowest sampled linear speed, m/s (0: DWA never reverses; recoveries do)."""
    max_yaw_rate: float = 1.2
    """Yaw-rate limit, rad/s."""
    max_accel: float = 0.8
    """Linear acceleration limit of the dynamic window, m/s²."""
    max_yaw_accel: float = 2.0
    """Yaw acceleration limit of the dynamic window, rad/s²."""
    control_period: float = 0.05
    """Control period the controller is stepped at, s (sim time)."""
    window_time: float = 0.25
    """The window spans ``±accel · window_time`` around the current command, s: wider than
    one period so a few steps can reach distant velocities even if the base lags."""
    linear_samples: int = 7
    """Linear speeds sampled across the window."""
    angular_samples: int = 15
    """Yaw rates sampled across the window."""
    horizon: float = 1.6
    """Rollout duration scored, s."""
    rollout_dt: float = 0.1
    """Time step of the rollout poses, s."""
    lookahead: float = 0.9
    """Carrot distance along the path for the goal-progress term, m."""
    clearance_cap: float = 0.30
    """Footprint clearance above this counts as fully clear, m."""
    safety_horizon: float = 1.6
    """Rollout time checked with the exact footprint, s; at least the stopping time."""
    w_path: float = 2.0
    """Weight of the rollout end's distance from the path (per reach ``max_speed · horizon``)."""
    w_heading: float = 0.6
    """Weight of the heading difference to the path there (per π)."""
    w_goal: float = 2.5
    """Weight of the rollout end's distance to the carrot (per reach)."""
    w_clearance: float = 0.6
    """Weight of the missing clearance (per ``clearance_cap``)."""
    w_speed: float = 0.4
    """Reward for forward speed (per ``max_speed``)."""

    def __post_init__(self) -> None:
        require(self.max_speed > 0, "max_speed", "must be > 0")
        require(self.min_speed <= self.max_speed, "min_speed", "must be <= max_speed")
        require(self.max_yaw_rate >= 0, "max_yaw_rate", "must be >= 0")
        require(self.max_accel > 0, "max_accel", "must be > 0")
        require(self.max_yaw_accel > 0, "max_yaw_accel", "must be > 0")
        require(self.control_period > 0, "control_period", "must be > 0")
        require(self.linear_samples >= 1, "linear_samples", "must be >= 1")
        require(self.angular_samples >= 1, "angular_samples", "must be >= 1")
        require(self.rollout_dt > 0, "rollout_dt", "must be > 0")
        require(self.horizon >= self.rollout_dt, "horizon", "must be >= rollout_dt")
        require(self.clearance_cap > 0, "clearance_cap", "must be > 0")


@dataclass
class DwaCommand:
    """The chosen command and diagnostics.

    Attributes:
        linear, angular: Command, m/s and rad/s (0, 0 if nothing is admissible).
        valid: False when every rollout collided.
        admissible: Number of collision-free rollouts.
    """

    linear: float
    angular: float
    valid: bool
    admissible: int
    clearance: float = 0.0


class LocalController(Protocol):
    """Local controller slot: one command per control step."""

    def command(
        self,
        pose: tuple[float, float, float],
        velocity: tuple[float, float],
        path: NDArray[np.float64],
        costmap: Costmap,
        speed_limit: float | None = None,
    ) -> DwaCommand:
        """Command for the robot at ``pose`` (map) moving at ``velocity`` along ``path``."""
        ...


def rollout(
    pose: tuple[float, float, float],
    v: NDArray[np.float64],
    w: NDArray[np.float64],
    times: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Poses (R, S, 3) of constant-twist arcs (v, w each (R,)) at ``times`` (S,), exact."""
    x0, y0, th0 = pose
    v = v[:, None]
    w = w[:, None]
    t = times[None, :]
    th = th0 + w * t
    straight = np.abs(w) < 1e-6
    w_safe = np.where(straight, 1.0, w)
    x_arc = x0 + v / w_safe * (np.sin(th) - math.sin(th0))
    y_arc = y0 - v / w_safe * (np.cos(th) - math.cos(th0))
    x_lin = x0 + v * t * math.cos(th0)
    y_lin = y0 + v * t * math.sin(th0)
    x = np.where(straight, x_lin, x_arc)
    y = np.where(straight, y_lin, y_arc)
    return np.stack([x, y, th], axis=-1)


class DwaController:
    """The DWA local controller (see module docstring)."""

    def __init__(self, config: DwaConfig, footprint: Footprint) -> None:
        self.config = config
        self.footprint = footprint
        n = max(1, round(config.horizon / config.rollout_dt))
        self.times: NDArray[np.float64] = config.rollout_dt * np.arange(1, n + 1, dtype=np.float64)
        stop_time = config.max_speed / max(config.max_accel, 1e-6) + config.window_time
        self._safety_steps = min(
            n, max(1, math.ceil(min(config.safety_horizon, config.horizon) / config.rollout_dt))
        )
        self._safety_steps = max(
            self._safety_steps, min(n, math.ceil(stop_time / config.rollout_dt))
        )

    def window(
        self, velocity: tuple[float, float], speed_limit: float | None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Sampled (v, w) grid of the dynamic window, flattened (R,) each."""
        c = self.config
        v0, w0 = velocity
        vmax = c.max_speed if speed_limit is None else min(c.max_speed, speed_limit)
        dv, dw = c.max_accel * c.window_time, c.max_yaw_accel * c.window_time
        v_lo, v_hi = max(c.min_speed, v0 - dv), min(vmax, v0 + dv)
        if v_lo > v_hi:  # above a new speed limit: decelerate as fast as allowed
            v_lo = v_hi = max(c.min_speed, min(v0 - dv, vmax))
        w_lo, w_hi = max(-c.max_yaw_rate, w0 - dw), min(c.max_yaw_rate, w0 + dw)
        vs = np.linspace(v_lo, v_hi, c.linear_samples)
        ws = np.linspace(w_lo, w_hi, c.angular_samples)
        # always offer exact stop and exact straight where reachable
        vs = np.unique(np.concatenate([vs, [0.0] if v_lo <= 0.0 <= v_hi else []]))
        ws = np.unique(np.concatenate([ws, [0.0] if w_lo <= 0.0 <= w_hi else []]))
        vv, ww = np.meshgrid(vs, ws, indexing="ij")
        return vv.ravel(), ww.ravel()

    def command(
        self,
        pose: tuple[float, float, float],
        velocity: tuple[float, float],
        path: NDArray[np.float64],
        costmap: Costmap,
        speed_limit: float | None = None,
    ) -> DwaCommand:
        """Best admissible command toward ``path`` ((N, 2) map points, from the robot on).

        Returns a stop command with ``valid=False`` if every rollout collides.
        """
        c = self.config
        v, w = self.window(velocity, speed_limit)
        poses = rollout(pose, v, w, self.times)
        # Exact footprint checks up to the safety horizon (longer than any stop from the
        # window's speeds); beyond it the centre-distance bound is enough for scoring.
        k = self._safety_steps
        clearance = self.footprint.clearance(costmap, poses[:, :k], c.clearance_cap)
        min_clear = clearance.min(axis=1)
        if k < poses.shape[1]:
            far = (
                costmap.distance_xy(poses[:, k:, 0], poses[:, k:, 1])
                - self.footprint.circumscribed_radius
            )
            min_clear = np.minimum(min_clear, np.maximum(far.min(axis=1), self.footprint.margin))
        # Braking distance must stay collision-free too: a rollout is admissible only
        # if its poses up to the stopping time are free.
        # If the base already sits inside the margin (pushed, or localisation jumped),
        # rollouts that do not get any closer are admissible, so it can move away.
        now_clear = float(self.footprint.clearance(costmap, np.array([pose]), c.clearance_cap)[0])
        required = min(self.footprint.margin, max(now_clear, 0.0) * 0.999)
        admissible = (min_clear >= required) & (min_clear > 0.0)
        if not np.any(admissible):
            return DwaCommand(0.0, 0.0, valid=False, admissible=0)
        end = poses[:, -1, :]
        pts = np.asarray(path, dtype=np.float64).reshape(-1, 2)
        if len(pts) == 0:
            pts = np.array([[pose[0], pose[1]]])
        # nearest path point to each rollout end
        d2 = (end[:, None, 0] - pts[None, :, 0]) ** 2 + (end[:, None, 1] - pts[None, :, 1]) ** 2
        nearest = d2.argmin(axis=1)
        path_dist = np.sqrt(d2[np.arange(len(end)), nearest])
        tangent = np.diff(pts, axis=0)
        if len(tangent):
            headings = np.arctan2(tangent[:, 1], tangent[:, 0])
            headings = np.concatenate([headings, headings[-1:]])
            heading_err = np.abs(wrap_angles(end[:, 2] - headings[nearest])) / math.pi
        else:
            heading_err = np.zeros(len(end))
        carrot = _point_along(pts, c.lookahead)
        goal_dist = np.hypot(end[:, 0] - carrot[0], end[:, 1] - carrot[1])
        reach = max(c.max_speed * c.horizon, 1e-3)
        score = (
            c.w_path * path_dist / reach
            + c.w_heading * heading_err
            + c.w_goal * goal_dist / reach
            + c.w_clearance * (1.0 - min_clear / c.clearance_cap)
            - c.w_speed * v / max(c.max_speed, 1e-6)
        )
        score[~admissible] = np.inf
        best = int(np.argmin(score))
        return DwaCommand(
            float(v[best]),
            float(w[best]),
            valid=True,
            admissible=int(admissible.sum()),
            clearance=float(min_clear[best]),
        )


def _point_along(pts: NDArray[np.float64], distance: float) -> NDArray[np.float64]:
    """The point ``distance`` m along polyline ``pts`` from its start (its end if shorter)."""
    if len(pts) == 1:
        return pts[0]
    seg = np.hypot(*np.diff(pts, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if distance >= cum[-1]:
        return pts[-1]
    i = int(np.searchsorted(cum, distance, side="right") - 1)
    t = (distance - cum[i]) / max(seg[i], 1e-12)
    return pts[i] + t * (pts[i + 1] - pts[i])
