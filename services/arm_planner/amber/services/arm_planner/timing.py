"""Time parameterisation of joint paths within the UR5 velocity and acceleration limits.

* ``topp`` (default): time-optimal along a cubic spline through the path, densified first
  so the spline stays within a few mrad of the piecewise-linear path: the reachability
  analysis of TOPP-RA (Pham & Pham 2018) with closed-form steps for box limits (see
  :class:`TimeOptimalParameterization`). It does not stop at waypoints, which matters for
  Cartesian paths (dozens of nearly collinear waypoints). Because the spline cuts corners
  slightly, the caller re-validates the *timed* samples for collisions and falls back to
  ``trapezoidal`` if they fail.
* ``toppra``: the same on the ``toppra`` package (LP per grid point; ~5× slower here).
* ``trapezoidal``: every segment is a straight joint-space move with a trapezoidal (or
  triangular) speed profile along it, synchronised across joints, stopping at each waypoint.
  Follows the validated path exactly; slower on paths with many waypoints.

Both return samples every ``dt`` seconds, checked against the limits (a small numerical
overshoot of TOPP-RA's piecewise-constant acceleration is removed by uniform time scaling).
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from amber.services.arm_planner.model import FloatArray

logging.getLogger("toppra").setLevel(logging.WARNING)


@dataclass
class TimedTrajectory:
    """Samples of a timed joint trajectory: times (N,) s from start, positions (N, 6) rad,
    velocities rad/s and accelerations rad/s² (same shape)."""

    times: FloatArray
    positions: FloatArray
    velocities: FloatArray
    accelerations: FloatArray
    method: str

    @property
    def duration(self) -> float:
        """Duration, s."""
        return float(self.times[-1])


class TimeParameterization(Protocol):
    """A time-parameterisation slot: one work method."""

    def parameterize(self, waypoints: FloatArray) -> TimedTrajectory:
        """A timed trajectory through ``waypoints`` (N, 6) starting and ending at rest."""
        ...


def densify(waypoints: FloatArray, max_step: float) -> FloatArray:
    """Insert points so no joint moves more than ``max_step`` rad between consecutive points."""
    w = np.asarray(waypoints, dtype=np.float64)
    out = [w[0]]
    for a, b in itertools.pairwise(w):
        n = max(1, math.ceil(float(np.max(np.abs(b - a))) / max_step))
        for k in range(1, n + 1):
            out.append(a + (b - a) * (k / n))
    return np.array(out)


def densify_with(
    waypoints: FloatArray, max_step: float, param: FloatArray | None
) -> tuple[FloatArray, FloatArray]:
    """:func:`densify` that also interpolates a per-waypoint path parameter linearly
    (``None``: the joint-space chord length is the parameter)."""
    w = np.asarray(waypoints, dtype=np.float64)
    if param is None:
        knots = densify(w, max_step)
        chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(knots, axis=0), axis=1))])
        return knots, chord
    out, values = [w[0]], [float(param[0])]
    for i, (a, b) in enumerate(itertools.pairwise(w)):
        n = max(1, math.ceil(float(np.max(np.abs(b - a))) / max_step))
        for k in range(1, n + 1):
            out.append(a + (b - a) * (k / n))
            values.append(float(param[i] + (param[i + 1] - param[i]) * (k / n)))
    return np.array(out), np.array(values)


def _drop_duplicates_with(
    waypoints: FloatArray, param: FloatArray, tolerance: float = 1e-9
) -> tuple[FloatArray, FloatArray]:
    """Drop waypoints equal to the previous kept one, with their parameter values."""
    keep, values = [waypoints[0]], [float(param[0])]
    for p, v in zip(waypoints[1:], param[1:], strict=True):
        if float(np.max(np.abs(p - keep[-1]))) > tolerance:
            keep.append(p)
            values.append(float(v))
    return np.array(keep), np.array(values)


def _drop_duplicates(waypoints: FloatArray, tolerance: float = 1e-9) -> FloatArray:
    keep = [waypoints[0]]
    for p in waypoints[1:]:
        if float(np.max(np.abs(p - keep[-1]))) > tolerance:
            keep.append(p)
    return np.array(keep)


def _at_rest(point: FloatArray) -> TimedTrajectory:
    zeros = np.zeros((1, point.size))
    return TimedTrajectory(np.zeros(1), point.reshape(1, -1), zeros, zeros.copy(), "none")


def limit_ratio(
    trajectory: TimedTrajectory, velocity_limit: FloatArray, acceleration_limit: FloatArray
) -> float:
    """Largest |v|/v_max or |a|/a_max over the samples (≤ 1 means within the limits)."""
    v = (
        float(np.max(np.abs(trajectory.velocities) / velocity_limit))
        if len(trajectory.times)
        else 0.0
    )
    a = (
        float(np.max(np.abs(trajectory.accelerations) / acceleration_limit))
        if len(trajectory.times)
        else 0.0
    )
    return max(v, a)


def _rescale(trajectory: TimedTrajectory, factor: float) -> TimedTrajectory:
    """Slow ``trajectory`` down uniformly by ``factor`` ≥ 1 (v / factor, a / factor²)."""
    return TimedTrajectory(
        trajectory.times * factor,
        trajectory.positions,
        trajectory.velocities / factor,
        trajectory.accelerations / factor**2,
        trajectory.method,
    )


def _within_limits(
    trajectory: TimedTrajectory, velocity_limit: FloatArray, acceleration_limit: FloatArray
) -> TimedTrajectory:
    """``trajectory`` slowed uniformly just enough to respect both limits at every sample."""
    v_ratio = float(np.max(np.abs(trajectory.velocities) / velocity_limit))
    a_ratio = float(np.max(np.abs(trajectory.accelerations) / acceleration_limit))
    factor = max(v_ratio, math.sqrt(a_ratio))
    return _rescale(trajectory, factor * (1.0 + 1e-12)) if factor > 1.0 else trajectory


class TrapezoidalParameterization:
    """Stop-at-every-waypoint synchronised trapezoidal profiles.

    Args:
        velocity_limit, acceleration_limit: Per joint, rad/s and rad/s².
        dt: Sample period, s.
    """

    name = "trapezoidal"

    def __init__(
        self, velocity_limit: FloatArray, acceleration_limit: FloatArray, *, dt: float = 0.02
    ) -> None:
        self.velocity_limit = np.asarray(velocity_limit, dtype=np.float64)
        self.acceleration_limit = np.asarray(acceleration_limit, dtype=np.float64)
        self.dt = dt

    def parameterize(self, waypoints: FloatArray) -> TimedTrajectory:
        """Samples every ``dt`` plus each segment end."""
        w = _drop_duplicates(np.asarray(waypoints, dtype=np.float64))
        if len(w) == 1:
            return _at_rest(w[0])
        times, positions, velocities, accelerations = [0.0], [w[0]], [np.zeros(6)], [np.zeros(6)]
        t0 = 0.0
        for a, b in itertools.pairwise(w):
            delta = b - a
            moving = np.abs(delta) > 1e-12
            # Profile of the path parameter s ∈ [0, 1]: the tightest joint sets the limits.
            v_s = float(np.min(self.velocity_limit[moving] / np.abs(delta[moving])))
            a_s = float(np.min(self.acceleration_limit[moving] / np.abs(delta[moving])))
            if v_s * v_s / a_s >= 1.0:  # triangular: never reaches v_s
                t_acc = math.sqrt(1.0 / a_s)
                v_peak, t_cruise = a_s * t_acc, 0.0
            else:
                t_acc = v_s / a_s
                v_peak, t_cruise = v_s, 1.0 / v_s - v_s / a_s
            total = 2 * t_acc + t_cruise
            n = max(1, math.ceil(total / self.dt))
            for k in range(1, n + 1):
                t = total * k / n
                if t < t_acc:
                    s, sd, sdd = 0.5 * a_s * t * t, a_s * t, a_s
                elif t < t_acc + t_cruise:
                    s, sd, sdd = 0.5 * a_s * t_acc**2 + v_peak * (t - t_acc), v_peak, 0.0
                else:
                    r = total - t
                    s, sd, sdd = 1.0 - 0.5 * a_s * r * r, a_s * r, -a_s
                if k == n:
                    s, sd, sdd = 1.0, 0.0, 0.0
                times.append(t0 + t)
                positions.append(a + delta * s)
                velocities.append(delta * sd)
                accelerations.append(delta * sdd)
            t0 += total
        return TimedTrajectory(
            np.array(times),
            np.array(positions),
            np.array(velocities),
            np.array(accelerations),
            self.name,
        )


class ToppraParameterization:
    """TOPP-RA on a cubic spline through the densified path.

    Args:
        velocity_limit, acceleration_limit: Per joint, rad/s and rad/s².
        dt: Sample period, s.
        densify_step: Largest joint step between spline knots, rad.
        grid_points: TOPP-RA grid size bounds (min, max); the grid has about two points per
            knot in between.
        limit_margin: TOPP-RA is given this fraction of the limits, leaving room for the
            discretisation (checked and rescaled afterwards anyway).
    """

    name = "toppra"

    def __init__(
        self,
        velocity_limit: FloatArray,
        acceleration_limit: FloatArray,
        *,
        dt: float = 0.02,
        densify_step: float = 0.05,
        grid_points: tuple[int, int] = (20, 200),
        limit_margin: float = 0.97,
    ) -> None:
        self.velocity_limit = np.asarray(velocity_limit, dtype=np.float64)
        self.acceleration_limit = np.asarray(acceleration_limit, dtype=np.float64)
        self.dt = dt
        self.densify_step = densify_step
        self.grid_points = grid_points
        self.limit_margin = limit_margin

    def parameterize(self, waypoints: FloatArray) -> TimedTrajectory:
        """Time-optimal samples every ``dt``.

        Raises:
            RuntimeError: if TOPP-RA finds the path infeasible (the caller falls back).
        """
        import toppra
        import toppra.algorithm
        import toppra.constraint

        w = _drop_duplicates(np.asarray(waypoints, dtype=np.float64))
        if len(w) == 1:
            return _at_rest(w[0])
        knots = densify(w, self.densify_step)
        if len(knots) == 2:  # a spline needs three knots; the midpoint keeps it straight
            knots = np.array([knots[0], 0.5 * (knots[0] + knots[1]), knots[1]])
        chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(knots, axis=0), axis=1))])
        s = chord / chord[-1]
        # Not-a-knot ends: on densified straight segments the spline is exactly the line.
        # (Clamped ends, q'(0) = 0, make the path speed singular at the endpoints.)
        path = toppra.SplineInterpolator(s, knots, bc_type="not-a-knot")
        n_grid = int(np.clip(2 * len(knots), *self.grid_points))
        instance = toppra.algorithm.TOPPRA(
            [
                toppra.constraint.JointVelocityConstraint(self.velocity_limit * self.limit_margin),
                toppra.constraint.JointAccelerationConstraint(
                    self.acceleration_limit * self.limit_margin
                ),
            ],
            path,
            gridpoints=np.linspace(0.0, 1.0, n_grid),
            parametrizer="ParametrizeConstAccel",
        )
        spline = instance.compute_trajectory(0.0, 0.0)
        if spline is None:
            raise RuntimeError("TOPP-RA: path not parameterisable")
        duration = float(spline.duration)
        n = max(2, math.ceil(duration / self.dt) + 1)
        times = np.linspace(0.0, duration, n)
        positions = np.asarray(spline(times))
        positions[0], positions[-1] = w[0], w[-1]
        velocities = np.asarray(spline(times, 1))
        velocities[0] = velocities[-1] = 0.0
        accelerations = np.asarray(spline(times, 2))
        trajectory = TimedTrajectory(times, positions, velocities, accelerations, self.name)
        return _within_limits(trajectory, self.velocity_limit, self.acceleration_limit)


class TimeOptimalParameterization:
    """Time-optimal parameterisation along a cubic spline through the densified path, for box
    joint velocity and acceleration limits.

    The reachability analysis of TOPP-RA (Pham & Pham 2018) on a grid of the path parameter s,
    with x = ṡ² and u = s̈ constant between grid points (x_{i+1} = x_i + 2Δ u_i): a backward
    pass computes the largest controllable x at each grid point (ending at rest), a forward
    pass takes the largest admissible u (starting at rest). With only per-joint box
    constraints each step has a closed form (|q'_j| u + … bounds are linear in x), so no LP
    is solved: ~3 ms for a Cartesian neighbour move instead of ~9 ms with the ``toppra``
    package (whose debug logging formats arrays even when disabled).

    Args:
        velocity_limit, acceleration_limit: Per joint, rad/s and rad/s².
        dt: Sample period, s.
        densify_step: Largest joint step between spline knots, rad.
        grid_points: Grid size bounds (min, max).
        grid_per_knot: Grid points per spline knot. The constraints hold at grid points; a
            finer grid leaves less overshoot between them to remove by time scaling (3 per
            knot made curved paths 15–20 % slower than ``toppra``, 10 per knot matches it).
        limit_margin: Fraction of the limits planned with (constraints hold at the grid
            points; between them the samples are checked and rescaled if needed).
        local_passes: With a path-speed cap (a constant-speed sweep), passes that lower
            the cap only around samples over the limits before falling back to the
            uniform slow-down.
    """

    name = "topp"

    def __init__(
        self,
        velocity_limit: FloatArray,
        acceleration_limit: FloatArray,
        *,
        dt: float = 0.02,
        densify_step: float = 0.05,
        grid_points: tuple[int, int] = (30, 2000),
        grid_per_knot: int = 10,
        limit_margin: float = 0.97,
        local_passes: int = 8,
    ) -> None:
        self.velocity_limit = np.asarray(velocity_limit, dtype=np.float64)
        self.acceleration_limit = np.asarray(acceleration_limit, dtype=np.float64)
        self.dt = dt
        self.densify_step = densify_step
        self.grid_points = grid_points
        self.grid_per_knot = grid_per_knot
        self.limit_margin = limit_margin
        self.local_passes = local_passes

    def parameterize(
        self,
        waypoints: FloatArray,
        *,
        path_param: FloatArray | None = None,
        max_path_speed: float | None = None,
    ) -> TimedTrajectory:
        """Time-optimal samples every ``dt`` (see the class docstring).

        Args:
            waypoints: (N, 6) joint path, rad.
            path_param: Optional (N,) non-decreasing length of the path at each waypoint in
                another space, e.g. the tool's arc length, m. The spline is then
                parameterised by it (instead of the joint-space chord), so a bound on the
                path speed is a bound on the speed in that space.
            max_path_speed: Largest speed along ``path_param`` (m/s): the tool's cruise
                speed. With it the result accelerates at the joint limits up to this speed,
                holds it wherever the joint limits allow, and decelerates to rest.
        """
        from scipy.interpolate import CubicSpline

        raw = np.asarray(waypoints, dtype=np.float64)
        if path_param is not None:
            param = np.asarray(path_param, dtype=np.float64).reshape(-1)
            if param.shape != (len(raw),) or np.any(np.diff(param) < -1e-12):
                raise ValueError("path_param must be non-decreasing with one value per waypoint")
            w, param = _drop_duplicates_with(raw, param)
        else:
            w, param = _drop_duplicates(raw), None
        if len(w) == 1:
            return _at_rest(w[0])
        knots, knot_param = densify_with(w, self.densify_step, param)
        if len(knots) == 2:
            knots = np.array([knots[0], 0.5 * (knots[0] + knots[1]), knots[1]])
            knot_param = np.array(
                [knot_param[0], 0.5 * (knot_param[0] + knot_param[1]), knot_param[1]]
            )
        total = float(knot_param[-1] - knot_param[0])
        if total <= 0.0 or np.any(np.diff(knot_param) <= 0.0):
            raise ValueError("path_param must increase between distinct waypoints")
        spline = CubicSpline((knot_param - knot_param[0]) / total, knots, bc_type="not-a-knot")
        n = int(np.clip(self.grid_per_knot * len(knots), *self.grid_points))
        grid = np.linspace(0.0, 1.0, n + 1)
        qs = spline(grid, 1)
        qss = spline(grid, 2)
        vmax = self.velocity_limit * self.limit_margin
        amax = self.acceleration_limit * self.limit_margin
        x_max, a_over, b = _admissible(qs, qss, vmax, amax)
        if max_path_speed is not None:
            # ṡ ≤ v / L with s ∈ [0, 1] spanning the length L: x = ṡ² ≤ (v / L)².
            x_max = np.minimum(x_max, (max_path_speed / total) ** 2)
        if max_path_speed is None:
            trajectory, _, _ = self._profile(spline, grid, x_max, a_over, b, w)
            return _within_limits(trajectory, self.velocity_limit, self.acceleration_limit)
        # A constant-speed path: a limit exceeded between grid points (at a sharp turn)
        # lowers the speed cap only around that turn, so the rest keeps the requested
        # speed; a uniform slow-down would slow the whole sweep for one corner.
        caps = x_max.copy()
        # Never cap to a standstill inside the path (the passes would stall): 1 % of the speed.
        floor = 1e-4 * (max_path_speed / total) ** 2
        for _ in range(self.local_passes):
            trajectory, index, x = self._profile(spline, grid, caps, a_over, b, w)
            ratio = np.maximum(
                np.max(np.abs(trajectory.velocities) / self.velocity_limit, axis=1),
                np.max(np.abs(trajectory.accelerations) / self.acceleration_limit, axis=1),
            )
            over = np.nonzero(ratio > 1.0)[0]
            if not len(over):
                return trajectory
            for sample in over:
                i = int(index[sample])
                lo, hi = max(0, i - 3), min(len(caps), i + 5)
                caps[lo:hi] = np.minimum(caps[lo:hi], max(floor, x[i] / ratio[sample] ** 2 * 0.9))
        return _within_limits(trajectory, self.velocity_limit, self.acceleration_limit)

    def _profile(
        self,
        spline: Any,
        grid: FloatArray,
        x_max: FloatArray,
        a_over: FloatArray,
        b: FloatArray,
        w: FloatArray,
    ) -> tuple[TimedTrajectory, NDArray[np.int64], FloatArray]:
        """The two passes for the caps ``x_max``: the sampled trajectory, the grid interval
        of each sample and x = ṡ² at the grid points."""
        n = len(grid) - 1
        delta = 1.0 / n
        # Backward pass: largest x at each grid point from which rest at s = 1 is reachable:
        # x + 2Δ(−a_j/|q'_j| + b_j x) ≤ K_{i+1} for every joint j (a_over = inf if still).
        slope = 1.0 + 2.0 * delta * b  # (n+1, 6)
        decel = 2.0 * delta * a_over
        usable = (slope > 0.0) & np.isfinite(a_over)
        safe_slope = np.where(usable, slope, 1.0)
        controllable = np.empty(n + 1)
        controllable[n] = 0.0
        x_max_list = x_max.tolist()
        for i in range(n - 1, -1, -1):
            k_next = controllable[i + 1]
            row = np.where(usable[i], (k_next + decel[i]) / safe_slope[i], np.inf)
            controllable[i] = max(0.0, min(x_max_list[i], float(row.min())))
        # Forward pass: accelerate as hard as allowed while staying controllable; the upper u
        # bound of joint j is a_j/|q'_j| + b_j x.
        x = np.zeros(n + 1)
        u = np.zeros(n)
        for i in range(n):
            u_high = float((a_over[i] + b[i] * x[i]).min())
            u[i] = min(u_high, (controllable[i + 1] - x[i]) / (2.0 * delta))
            x[i + 1] = max(0.0, x[i] + 2.0 * delta * u[i])
        root = np.sqrt(x)
        denominators = root[:-1] + root[1:]
        if np.any(denominators <= 0.0):
            raise RuntimeError("time-optimal parameterisation stalled (zero speed inside the path)")
        step_times = 2.0 * delta / denominators
        knot_times = np.concatenate([[0.0], np.cumsum(step_times)])
        duration = float(knot_times[-1])
        count = max(2, math.ceil(duration / self.dt) + 1)
        times = np.linspace(0.0, duration, count)
        k = np.clip(np.searchsorted(knot_times, times, side="right") - 1, 0, n - 1)
        tau = times - knot_times[k]
        s = np.clip(grid[k] + root[k] * tau + 0.5 * u[k] * tau**2, 0.0, 1.0)
        sd = np.maximum(root[k] + u[k] * tau, 0.0)
        sdd = u[k]
        d1 = spline(s, 1)
        positions = spline(s)
        velocities = d1 * sd[:, None]
        accelerations = d1 * sdd[:, None] + spline(s, 2) * (sd**2)[:, None]
        positions[0], positions[-1] = w[0], w[-1]
        velocities[0] = velocities[-1] = 0.0
        trajectory = TimedTrajectory(times, positions, velocities, accelerations, self.name)
        return trajectory, k, x


def _admissible(
    qs: FloatArray, qss: FloatArray, vmax: FloatArray, amax: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per grid point: the largest x = ṡ² with a non-empty admissible u interval, and the
    terms of each joint's acceleration bounds −a_j/|q'_j| + b_j x ≤ u ≤ a_j/|q'_j| + b_j x
    (``a_over`` = a_j/|q'_j|, inf for a joint that does not move along the path)."""
    n1 = len(qs)
    moving = np.abs(qs) > 1e-9
    safe_qs = np.where(moving, qs, 1.0)
    a_over = np.where(moving, amax / np.abs(safe_qs), np.inf)
    b = np.where(moving, -qss / safe_qs, 0.0)
    # Velocity: q'_j² x ≤ v_j².
    x_vel = np.where(moving, vmax**2 / safe_qs**2, np.inf).min(axis=1)
    # Joints at rest along the path still see q''_j x: |q''_j| x ≤ a_j.
    still = ~moving & (np.abs(qss) > 1e-12)
    x_still = np.where(still, amax / np.where(still, np.abs(qss), 1.0), np.inf).min(axis=1)
    # Non-empty interval: −a_j/|q'_j| + b_j x ≤ a_k/|q'_k| + b_k x for all pairs (j, k).
    diff = b[:, :, None] - b[:, None, :]
    rhs = a_over[:, :, None] + a_over[:, None, :]
    bounded = moving[:, :, None] & moving[:, None, :] & (diff > 1e-12)
    x_pair = np.where(bounded, rhs / np.where(bounded, diff, 1.0), np.inf)
    x_max = np.minimum(np.minimum(x_vel, x_still), x_pair.reshape(n1, -1).min(axis=1))
    return x_max, a_over, b


TIME_PARAMETERIZATIONS = {
    "toppra": ToppraParameterization,
    "trapezoidal": TrapezoidalParameterization,
}
"""Time parameterisations by config name."""
