"""Radiation physics of point sources behind walls: dose rate and detector counts.

Pure numpy, no simulator: the sim uses it to synthesise detector readings and the
mission's source estimator uses the same functions as its forward model.

Model (all lengths m, dose rates µSv/h, frame ``map``):

* **Finite detector.** The detector's sensitive volume is a sphere of radius ``a``
  (:data:`amber.common.robot.MOUNTS.detector_radius`) centred on the ``detector`` frame.
  Its reading is the source's inverse-square field averaged over that volume. For a
  point source at distance ``d`` from the sphere centre the volume average of ``1/r²`` is
  (derivation: the shell theorem gives the mean of ``1/r²`` over a spherical shell of
  radius ``ρ`` as ``ln((d+ρ)/|d−ρ|) / (2ρd)``; averaging the shells over the ball with
  weight ``3ρ²/a³`` and integrating by parts gives)::

      <1/r²> = 3 / (2 a³ d) · [ a d + (a² − d²)/2 · ln((d + a) / |d − a|) ]

  It tends to ``1/d²`` far away (the ``a³`` terms cancel), equals ``3/(2a²)`` at contact
  (``d = a``) and ``3/a²`` with the source at the centre: finite everywhere, smooth, and
  the same function a point detector would give beyond a few radii (1 % at ``d = 2.5a``).
  See e.g. Knoll, *Radiation Detection and Measurement*, 4th ed., §4 (solid-angle and
  inverse-square geometry) for the point-kernel model this averages.
* **Attenuation.** Beer–Lambert along the straight line from the source to the
  detector centre: ``exp(−μ ℓ)`` with ``μ`` the wall material's linear attenuation
  coefficient (1/m) and ``ℓ`` the chord length of that line inside wall material (the
  union of the wall slabs, so overlapping corner pieces are not counted twice).
  Build-up and scatter are ignored (narrow-beam approximation).
* **Dose rate.** ``D = Σ_s D1m_s · <1/r²>_s · exp(−μ ℓ_s) + background`` where ``D1m`` is
  the unshielded dose rate at 1 m (so ``D1m · 1 m² / r²`` is the point-source law).
* **Counts.** ``N ~ Poisson(S · D · T)`` for dwell ``T`` s and sensitivity ``S`` in counts per
  second per µSv/h (:data:`DEFAULT_SENSITIVITY_CPS_PER_USV_H`). Summing counts of
  consecutive dwells is again Poisson with the summed mean, so a consumer integrates a
  longer dwell by summing readings.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from amber.common.world import Room, World, signed_area

FloatArray = NDArray[np.float64]

DEFAULT_SENSITIVITY_CPS_PER_USV_H = 100.0
"""Detector sensitivity, counts per second per µSv/h.

Order of magnitude of a small (≈ 10 cm³) CsI(Tl)/NaI(Tl) scintillation probe for
Cs-137 (662 keV); a Geiger–Müller tube is ~1–3 cps per µSv/h. At the 0.1 µSv/h
background it gives 10 counts per second.
"""


@dataclass(frozen=True)
class PointSource:
    """An isotropic point source: ``position`` (m, ``map``) and ``dose_rate_1m`` (µSv/h at 1 m)."""

    position: tuple[float, float, float]
    dose_rate_1m: float


@dataclass(frozen=True)
class WallSlab:
    """A wall as a solid box standing on the floor (the material radiation passes through).

    Attributes:
        center: (x, y) of the box centre, m, ``map``.
        yaw: Direction of the box's long axis, rad.
        length: Extent along the long axis, m.
        thickness: Extent across, m.
        height: Extent up from the floor (z = 0), m.
    """

    center: tuple[float, float]
    yaw: float
    length: float
    thickness: float
    height: float


def wall_slabs(room: Room) -> list[WallSlab]:
    """The solid walls of ``room``: one box per face, ``wall_thickness`` thick, behind the face.

    Each face's box lies on the right of the CCW outline (outside the room). At a convex
    corner (the outline turns left) the box is extended by the thickness so the outer
    corner is closed; at a reflex corner it is not (the extension would poke into the
    room, and the neighbouring boxes already overlap there). The sim builds its MuJoCo
    walls from exactly these boxes.
    """
    outline = list(room.outline)
    if signed_area(outline) < 0:  # defensive: the loader already enforces CCW
        outline.reverse()
    n = len(outline)
    t = room.wall_thickness
    slabs = []
    for i in range(n):
        prev_pt, a, b, next_pt = (
            outline[i - 1],
            outline[i],
            outline[(i + 1) % n],
            outline[(i + 2) % n],
        )
        dx, dy = b[0] - a[0], b[1] - a[1]
        length = math.hypot(dx, dy)
        ux, uy = dx / length, dy / length
        extend_start = t if _turns_left(prev_pt, a, b) else 0.0
        extend_end = t if _turns_left(a, b, next_pt) else 0.0
        # Along-wall interval [−extend_start, length + extend_end]; across: the right side.
        mid_along = (length + extend_end - extend_start) / 2.0
        right_x, right_y = uy, -ux
        cx = a[0] + ux * mid_along + right_x * t / 2.0
        cy = a[1] + uy * mid_along + right_y * t / 2.0
        slabs.append(
            WallSlab(
                center=(cx, cy),
                yaw=math.atan2(uy, ux),
                length=length + extend_start + extend_end,
                thickness=t,
                height=room.wall_height,
            )
        )
    return slabs


def _turns_left(p: tuple[float, float], q: tuple[float, float], r: tuple[float, float]) -> bool:
    return (q[0] - p[0]) * (r[1] - q[1]) - (q[1] - p[1]) * (r[0] - q[0]) > 0.0


def sources_of(world: World) -> list[PointSource]:
    """The world's sources at their true positions (``depth`` behind the face)."""
    return [
        PointSource(position=point, dose_rate_1m=source.dose_rate_1m)
        for point, source in zip(world.source_points(), world.sources)
    ]


def mean_inverse_square(distance: ArrayLike, radius: float) -> FloatArray:
    """Volume average of ``1/r²`` over a ball of ``radius`` (m) whose centre is ``distance``
    (m) from a point source; 1/m². ``radius`` 0 gives the point law ``1/d²``.

    Uses the closed form in the module docstring; for ``d > 20 a`` the series
    ``1/d² · (1 + a²/(5 d²))`` avoids cancellation in the logarithm.
    """
    d = np.abs(np.asarray(distance, dtype=np.float64))
    if radius <= 0.0:
        with np.errstate(divide="ignore"):
            return np.asarray(1.0 / np.square(d), dtype=np.float64)
    a = float(radius)
    out = np.empty_like(d)
    far = d > 20.0 * a
    near_centre = d < 1e-9 * a
    mid = ~far & ~near_centre
    df = d[far]
    out[far] = (1.0 + a * a / (5.0 * df * df)) / (df * df)
    out[near_centre] = 3.0 / (a * a)
    dm = d[mid]
    gap = np.abs(dm - a)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_term = np.where(gap > 0.0, np.log((dm + a) / np.where(gap > 0.0, gap, 1.0)), 0.0)
    out[mid] = 3.0 / (2.0 * a**3 * dm) * (a * dm + 0.5 * (a * a - dm * dm) * log_term)
    return out


@lru_cache(maxsize=64)
def _slab_arrays(
    slabs: tuple[WallSlab, ...],
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Box centres (B, 3), cos/sin of yaw (B,), half extents (B, 3) of ``slabs`` (cached)."""
    centers = np.array([[s.center[0], s.center[1], s.height / 2.0] for s in slabs])
    cos_yaw = np.array([math.cos(s.yaw) for s in slabs])
    sin_yaw = np.array([math.sin(s.yaw) for s in slabs])
    half = np.array([[s.length / 2.0, s.thickness / 2.0, s.height / 2.0] for s in slabs])
    return centers, cos_yaw, sin_yaw, half


def path_lengths_in_slabs(
    points: ArrayLike, targets: ArrayLike, slabs: Sequence[WallSlab]
) -> FloatArray:
    """Length (m) of each straight segment ``points[i] → targets[i]`` inside the union of ``slabs``.

    Each box is clipped with the slab method in its own frame, giving a parameter
    interval per (segment, box); overlapping intervals (wall corners) are merged before
    summing. Vectorised over segments and boxes.

    Args:
        points: (N, 3) or (3,) segment starts, m, ``map``.
        targets: (N, 3) or (3,) segment ends (e.g. a source; broadcast), m, ``map``.
    """
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    q = np.atleast_2d(np.asarray(targets, dtype=np.float64))
    p, q = np.broadcast_arrays(p, q)
    n = len(p)
    if not slabs or n == 0:
        return np.zeros(n)
    centers, cos_yaw, sin_yaw, half = _slab_arrays(tuple(slabs))
    direction = q - p  # (N, 3)
    rel = p[:, None, :] - centers[None, :, :]  # (N, B, 3)
    # Into each box's frame (rotation by −yaw about z).
    origin = np.stack(
        [
            cos_yaw * rel[..., 0] + sin_yaw * rel[..., 1],
            -sin_yaw * rel[..., 0] + cos_yaw * rel[..., 1],
            rel[..., 2],
        ],
        axis=-1,
    )
    dx, dy, dz = direction[:, None, 0], direction[:, None, 1], direction[:, None, 2]
    velocity = np.stack(
        [
            cos_yaw * dx + sin_yaw * dy,
            -sin_yaw * dx + cos_yaw * dy,
            np.broadcast_to(dz, origin.shape[:2]),
        ],
        axis=-1,
    )
    parallel = np.abs(velocity) < 1e-15
    safe = np.where(parallel, 1.0, velocity)
    t1 = (-half[None] - origin) / safe
    t2 = (half[None] - origin) / safe
    inside = np.abs(origin) <= half[None]
    lo = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    hi = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    starts = np.maximum(lo.max(axis=-1), 0.0)  # (N, B)
    ends = np.minimum(hi.min(axis=-1), 1.0)
    empty = ends <= starts
    starts = np.where(empty, 1.0, starts)
    ends = np.where(empty, 1.0, ends)
    # Union of intervals: sort by start; each interval adds what lies beyond the running end.
    order = np.argsort(starts, axis=1)
    s_sorted = np.take_along_axis(starts, order, axis=1)
    e_sorted = np.take_along_axis(ends, order, axis=1)
    running_end = np.maximum.accumulate(e_sorted, axis=1)
    previous_end = np.concatenate([np.full((n, 1), -np.inf), running_end[:, :-1]], axis=1)
    covered = np.clip(e_sorted - np.maximum(s_sorted, previous_end), 0.0, None).sum(axis=1)
    return np.asarray(covered * np.linalg.norm(direction, axis=1), dtype=np.float64)


def dose_rate(
    points: ArrayLike,
    sources: Sequence[PointSource],
    *,
    slabs: Sequence[WallSlab] = (),
    attenuation_per_m: float = 0.0,
    background: float = 0.0,
    detector_radius: float = 0.0,
) -> FloatArray:
    """Ambient dose rate (µSv/h) at detector centres ``points`` ((N, 3) or (3,), m, ``map``).

    ``D = Σ D1m · <1/r²> · exp(−μ ℓ) + background`` (module docstring). ``<1/r²>`` is in
    1/m², so ``D1m`` (µSv/h at 1 m) scales it directly.
    """
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    total = np.full(len(p), float(background))
    if not sources:
        return total
    positions = np.array([source.position for source in sources], dtype=np.float64)  # (S, 3)
    strengths = np.array([source.dose_rate_1m for source in sources], dtype=np.float64)
    # Every (point, source) pair at once: row i*S + k is point i, source k.
    starts = np.repeat(p, len(sources), axis=0)
    ends = np.tile(positions, (len(p), 1))
    distance = np.linalg.norm(starts - ends, axis=1)
    rate = np.tile(strengths, len(p)) * mean_inverse_square(distance, detector_radius)
    if attenuation_per_m > 0.0 and slabs:
        rate = rate * np.exp(-attenuation_per_m * path_lengths_in_slabs(starts, ends, slabs))
    total += rate.reshape(len(p), len(sources)).sum(axis=1)
    return total


def mean_inverse_square_scalar(distance: float, radius: float) -> float:
    """Scalar :func:`mean_inverse_square` (same formula; for one detector position)."""
    d = abs(distance)
    a = radius
    if a <= 0.0:
        return math.inf if d == 0.0 else 1.0 / (d * d)
    if d > 20.0 * a:
        return (1.0 + a * a / (5.0 * d * d)) / (d * d)
    if d < 1e-9 * a:
        return 3.0 / (a * a)
    gap = abs(d - a)
    log_term = math.log((d + a) / gap) if gap > 0.0 else 0.0
    return 3.0 / (2.0 * a**3 * d) * (a * d + 0.5 * (a * a - d * d) * log_term)


@lru_cache(maxsize=64)
def _slab_tuples(
    slabs: tuple[WallSlab, ...],
) -> list[tuple[float, float, float, float, float, float, float, float]]:
    """(centre x, y, z, cos yaw, sin yaw, half extents x, y, z) of each slab (cached)."""
    return [
        (
            s.center[0],
            s.center[1],
            s.height / 2.0,
            math.cos(s.yaw),
            math.sin(s.yaw),
            s.length / 2.0,
            s.thickness / 2.0,
            s.height / 2.0,
        )
        for s in slabs
    ]


def path_length_in_slabs_scalar(
    point: Sequence[float], target: Sequence[float], slabs: Sequence[WallSlab]
) -> float:
    """Scalar :func:`path_lengths_in_slabs` for one segment ``point → target`` (m)."""
    px, py, pz = point
    qx, qy, qz = target
    dx, dy, dz = qx - px, qy - py, qz - pz
    intervals = []
    for cx, cy, cz, c, s, hx, hy, hz in _slab_tuples(tuple(slabs)):
        rx, ry, rz = px - cx, py - cy, pz - cz
        origin = (c * rx + s * ry, -s * rx + c * ry, rz)
        velocity = (c * dx + s * dy, -s * dx + c * dy, dz)
        half = (hx, hy, hz)
        lo, hi = 0.0, 1.0
        for o, v, h in zip(origin, velocity, half):
            if abs(v) < 1e-15:
                if abs(o) > h:
                    lo, hi = 1.0, 0.0
                    break
                continue
            t1, t2 = (-h - o) / v, (h - o) / v
            if t1 > t2:
                t1, t2 = t2, t1
            lo, hi = max(lo, t1), min(hi, t2)
            if hi <= lo:
                break
        if hi > lo:
            intervals.append((lo, hi))
    covered = 0.0
    end = -math.inf
    for lo, hi in sorted(intervals):
        if hi > end:
            covered += hi - max(lo, end)
            end = hi
    return covered * math.sqrt(dx * dx + dy * dy + dz * dz)


def dose_rate_at(
    point: Sequence[float],
    sources: Sequence[PointSource],
    *,
    slabs: Sequence[WallSlab] = (),
    attenuation_per_m: float = 0.0,
    background: float = 0.0,
    detector_radius: float = 0.0,
) -> float:
    """:func:`dose_rate` at one detector centre, in plain Python (≈10× faster for one point)."""
    total = float(background)
    for source in sources:
        distance = math.dist(point, source.position)
        rate = source.dose_rate_1m * mean_inverse_square_scalar(distance, detector_radius)
        if attenuation_per_m > 0.0 and slabs:
            rate *= math.exp(
                -attenuation_per_m * path_length_in_slabs_scalar(point, source.position, slabs)
            )
        total += rate
    return total


def world_dose_rate(world: World, points: ArrayLike, *, detector_radius: float = 0.0) -> FloatArray:
    """:func:`dose_rate` for every source of ``world`` through its walls, with its background."""
    return dose_rate(
        points,
        sources_of(world),
        slabs=wall_slabs(world.room),
        attenuation_per_m=world.room.attenuation_per_m,
        background=world.background,
        detector_radius=detector_radius,
    )


def sample_counts(
    rate_usv_h: float,
    dwell_s: float,
    rng: np.random.Generator,
    *,
    sensitivity_cps_per_usv_h: float = DEFAULT_SENSITIVITY_CPS_PER_USV_H,
) -> int:
    """Detector counts over ``dwell_s`` s: ``Poisson(sensitivity · rate · dwell)``."""
    mean = max(0.0, sensitivity_cps_per_usv_h * rate_usv_h * dwell_s)
    return int(rng.poisson(mean))


def counts_to_dose_rate(
    counts: int,
    dwell_s: float,
    *,
    sensitivity_cps_per_usv_h: float = DEFAULT_SENSITIVITY_CPS_PER_USV_H,
) -> float:
    """Dose-rate estimate (µSv/h) from ``counts`` over ``dwell_s`` s (the unbiased estimator)."""
    return counts / (dwell_s * sensitivity_cps_per_usv_h)
