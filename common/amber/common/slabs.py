"""Wall material as boxes and the chords of straight lines through it.

Pure geometry (m, ``map``): the sim builds its solid walls and its radiation's
attenuation from the true room's boxes (:func:`wall_slabs`), and the source estimator
builds its own boxes from the *mapped* wall faces; both measure how much material a
ray crosses with :func:`path_lengths_in_slabs`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from amber.common.world import Room, signed_area

FloatArray = NDArray[np.float64]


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


#: Margin of the bounding-box test that skips a (segment, box) pair, m: far above the
#: slab method's rounding (~1e-15 m), so a skipped pair is one the exact method finds empty.
_CULL_MARGIN = 1e-6


@lru_cache(maxsize=64)
def _slab_arrays(
    slabs: tuple[WallSlab, ...],
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Box centres (B, 3), cos/sin of yaw (B,), half extents (B, 3) of ``slabs``, and
    their axis-aligned bounding boxes in ``map`` (B, 3) low and high corners (cached)."""
    centers = np.array([[s.center[0], s.center[1], s.height / 2.0] for s in slabs])
    cos_yaw = np.array([math.cos(s.yaw) for s in slabs])
    sin_yaw = np.array([math.sin(s.yaw) for s in slabs])
    half = np.array([[s.length / 2.0, s.thickness / 2.0, s.height / 2.0] for s in slabs])
    reach = np.stack(
        [
            np.abs(cos_yaw) * half[:, 0] + np.abs(sin_yaw) * half[:, 1],
            np.abs(sin_yaw) * half[:, 0] + np.abs(cos_yaw) * half[:, 1],
            half[:, 2],
        ],
        axis=1,
    )
    return centers, cos_yaw, sin_yaw, half, centers - reach, centers + reach


def path_lengths_in_slabs(
    points: ArrayLike, targets: ArrayLike, slabs: Sequence[WallSlab]
) -> FloatArray:
    """Length (m) of each straight segment ``points[i] → targets[i]`` inside the union of ``slabs``.

    Each box is clipped with the slab method in its own frame, giving a parameter
    interval per (segment, box); overlapping intervals (wall corners) are merged before
    summing. Vectorised over segments, one box at a time.

    Why it is fast: a segment crosses one or two of a room's boxes, so the pairs whose
    bounding boxes do not overlap are skipped (they would clip to an empty interval),
    and the union's sort runs only for the segments with two or more intervals (one
    interval is its own union). Both shortcuts give the same floating-point result as
    clipping every pair and sorting every segment.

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
    centers, cos_yaw, sin_yaw, half, box_lo, box_hi = _slab_arrays(tuple(slabs))
    direction = q - p  # (N, 3)
    seg_lo = np.minimum(p, q) - _CULL_MARGIN
    seg_hi = np.maximum(p, q) + _CULL_MARGIN
    b_count = len(centers)
    # Empty intervals are [1, 1] (they sort last and add nothing to the union).
    starts = np.ones((n, b_count))
    ends = np.ones((n, b_count))
    for b in range(b_count):
        near = np.flatnonzero(np.all((seg_lo <= box_hi[b]) & (seg_hi >= box_lo[b]), axis=1))
        if len(near) == 0:
            continue
        rel = p[near] - centers[b]
        d = direction[near]
        c, s = cos_yaw[b], sin_yaw[b]
        # Into the box's frame (rotation by −yaw about z).
        origin = (c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2])
        velocity = (c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2])
        lo_max = np.full(len(near), -np.inf)
        hi_min = np.full(len(near), np.inf)
        for o, v, h in zip(origin, velocity, half[b], strict=True):
            parallel = np.abs(v) < 1e-15
            safe = np.where(parallel, 1.0, v)
            t1 = (-h - o) / safe
            t2 = (h - o) / safe
            inside = np.abs(o) <= h
            lo = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
            hi = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
            lo_max = np.maximum(lo_max, lo)
            hi_min = np.minimum(hi_min, hi)
        first = np.maximum(lo_max, 0.0)
        last = np.minimum(hi_min, 1.0)
        empty = last <= first
        starts[near, b] = np.where(empty, 1.0, first)
        ends[near, b] = np.where(empty, 1.0, last)
    covered = (ends - starts).sum(axis=1)
    several = np.flatnonzero(np.count_nonzero(ends > starts, axis=1) > 1)
    if len(several):
        # Union of intervals: sort by start; each adds what lies beyond the running end.
        order = np.argsort(starts[several], axis=1)
        s_sorted = np.take_along_axis(starts[several], order, axis=1)
        e_sorted = np.take_along_axis(ends[several], order, axis=1)
        running_end = np.maximum.accumulate(e_sorted, axis=1)
        previous_end = np.concatenate(
            [np.full((len(several), 1), -np.inf), running_end[:, :-1]], axis=1
        )
        covered[several] = np.clip(e_sorted - np.maximum(s_sorted, previous_end), 0.0, None).sum(
            axis=1
        )
    return np.asarray(covered * np.linalg.norm(direction, axis=1), dtype=np.float64)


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
