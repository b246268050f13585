"""Wall lines from 2D points: split-and-merge with total-least-squares line fits.

Used twice: on a lidar scan at a station (points within arm reach, sensor or ``map``
frame) and on the free-space boundary of the occupancy map (whole-room planning).

Split-and-merge (Pavlidis & Horowitz 1974; the "iterative end point fit" split):
ordered points are cut into chains at gaps, each chain is split recursively at the
point farthest from its chord while the best-fit line leaves a residual above a
threshold, short pieces are dropped, and neighbouring pieces are merged while their
union still fits one line — also across a gap, so a wall seen in two pieces (a pillar,
a dropout) stays one wall. Lines are total least squares fits (orthogonal regression:
the eigenvector of the scatter matrix with the smallest eigenvalue is the normal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import msgspec
import numpy as np
from numpy.typing import NDArray

from amber.common.registry import Registry

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LineFit:
    """A TLS line: points p with ``normal · p = offset``; ``rms``/``max_residual`` in m."""

    centroid: FloatArray
    direction: FloatArray
    normal: FloatArray
    offset: float
    rms: float
    max_residual: float


def fit_line(points: FloatArray) -> LineFit:
    """Total least squares line through ≥ 2 points (N, 2), m.

    ``direction`` points from the first towards the last point, ``normal`` is
    ``direction`` rotated +90° (to its left).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 2:
        raise ValueError("a line fit needs at least two points")
    centroid = pts.mean(axis=0)
    centred = pts - centroid
    scatter = centred.T @ centred
    _, vectors = np.linalg.eigh(scatter)  # ascending eigenvalues
    direction = vectors[:, 1]
    if float(np.dot(pts[-1] - pts[0], direction)) < 0.0:
        direction = -direction
    normal = np.array([-direction[1], direction[0]])
    residuals = centred @ normal
    return LineFit(
        centroid=centroid,
        direction=direction,
        normal=normal,
        offset=float(normal @ centroid),
        rms=float(np.sqrt(np.mean(residuals**2))),
        max_residual=float(np.max(np.abs(residuals))),
    )


@dataclass(frozen=True)
class LineSegment:
    """A fitted wall segment: the TLS line clipped to its points' extent.

    Attributes:
        start, end: End points on the line (projections of the first/last point), m.
        normal: Unit normal, to the left of start → end.
        rms: RMS orthogonal residual of the fit, m.
        count: Number of points fitted.
    """

    start: FloatArray
    end: FloatArray
    normal: FloatArray
    rms: float
    count: int

    @property
    def direction(self) -> FloatArray:
        """Unit vector start → end."""
        d = self.end - self.start
        return np.asarray(d / np.linalg.norm(d), dtype=np.float64)

    @property
    def length(self) -> float:
        """Length, m."""
        return float(np.linalg.norm(self.end - self.start))

    @property
    def angle(self) -> float:
        """Direction angle in the points' frame, rad."""
        d = self.direction
        return math.atan2(float(d[1]), float(d[0]))

    def signed_distance(self, point: FloatArray) -> float:
        """Signed distance of ``point`` to the infinite line, + on the normal's side, m."""
        return float(np.dot(np.asarray(point, dtype=np.float64) - self.start, self.normal))

    def along(self, point: FloatArray) -> float:
        """Coordinate of ``point``'s projection along the segment from ``start``, m."""
        return float(np.dot(np.asarray(point, dtype=np.float64) - self.start, self.direction))

    def reversed(self) -> LineSegment:
        """The same segment traversed end → start (normal flips)."""
        return LineSegment(self.end, self.start, -self.normal, self.rms, self.count)

    @classmethod
    def from_points(cls, points: FloatArray) -> LineSegment:
        """TLS fit of ordered points, clipped to the first and last point's projections."""
        fit = fit_line(points)
        first = float((points[0] - fit.centroid) @ fit.direction)
        last = float((points[-1] - fit.centroid) @ fit.direction)
        return cls(
            start=fit.centroid + first * fit.direction,
            end=fit.centroid + last * fit.direction,
            normal=fit.normal,
            rms=fit.rms,
            count=len(points),
        )


def intersect_lines(
    a: LineSegment, b: LineSegment, *, min_angle: float = math.radians(10.0)
) -> FloatArray | None:
    """Intersection of the infinite lines of ``a`` and ``b``; ``None`` if nearly parallel."""
    da, db = a.direction, b.direction
    cross = float(da[0] * db[1] - da[1] * db[0])
    if abs(cross) < math.sin(min_angle):
        return None
    delta = b.start - a.start
    t = float(delta[0] * db[1] - delta[1] * db[0]) / cross
    return np.asarray(a.start + t * da, dtype=np.float64)


def scan_to_points(
    ranges: FloatArray | list[float],
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
) -> FloatArray:
    """Valid returns of a ``LaserScan`` as (N, 2) points in the sensor frame, in beam order, m.

    Beams outside [range_min, range_max) or not finite (no return, REP-117) are dropped.
    """
    r = np.asarray(ranges, dtype=np.float64)
    angles = angle_min + angle_increment * np.arange(len(r))
    keep = np.isfinite(r) & (r >= range_min) & (r < range_max)
    return np.column_stack([r[keep] * np.cos(angles[keep]), r[keep] * np.sin(angles[keep])])


def within_reach(points: FloatArray, center: FloatArray, radius: float) -> FloatArray:
    """The points (order kept) within ``radius`` m of ``center`` (2D)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    keep = np.linalg.norm(pts - np.asarray(center, dtype=np.float64), axis=1) <= radius
    return pts[keep]


class LineExtractor(Protocol):
    """Algorithm slot: ordered 2D points → wall segments in the same frame and order."""

    def extract(self, points: FloatArray, *, closed: bool = False) -> list[LineSegment]:
        """Segments fitted to ``points`` (``closed``: the points form a loop)."""
        ...


class SplitAndMerge(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Split-and-merge line extractor.

    Attributes:
        split_threshold: A piece is split while its TLS max residual exceeds this, m
            (≈ 4σ of the range noise plus the wall's roughness).
        merge_threshold: Neighbours merge if their union's max residual stays below, m.
        merge_angle: ... and their directions differ by less than this, rad.
        max_gap: Consecutive points farther apart start a new chain, m.
        merge_gap: Pieces separated by at most this may still merge (a wall seen in two
            parts), m.
        min_points: Pieces with fewer points are dropped (clutter, corner fringes).
        min_length: Pieces shorter than this are dropped, m.
    """

    split_threshold: float = 0.04
    merge_threshold: float = 0.05
    merge_angle: float = math.radians(8.0)
    max_gap: float = 0.20
    merge_gap: float = 1.5
    min_points: int = 6
    min_length: float = 0.15

    def extract(self, points: FloatArray, *, closed: bool = False) -> list[LineSegment]:
        """Segments fitted to ordered ``points`` (N, 2); see the class docstring."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if len(pts) < self.min_points:
            return []
        if closed:
            # Start the loop at the point farthest from an arbitrary one: a vertex-like
            # place, so no true segment is cut in two by the loop's seam.
            far = int(np.argmax(np.linalg.norm(pts - pts[0], axis=1)))
            pts = np.roll(pts, -far, axis=0)
        pieces: list[FloatArray] = []
        for chain in self._chains(pts, closed=closed):
            self._split(chain, pieces)
        pieces = [
            p
            for p in pieces
            if len(p) >= self.min_points and float(np.linalg.norm(p[-1] - p[0])) >= self.min_length
        ]
        pieces = self._merge(pieces, closed=closed)
        return [LineSegment.from_points(p) for p in pieces]

    def _chains(self, pts: FloatArray, *, closed: bool) -> list[FloatArray]:
        steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        cuts = np.nonzero(steps > self.max_gap)[0] + 1
        chains = np.split(pts, cuts)
        if closed and len(chains) > 1 and float(np.linalg.norm(pts[-1] - pts[0])) <= self.max_gap:
            # The loop's seam is not a gap: join the last chain onto the first.
            chains = [np.vstack([chains[-1], chains[0]]), *chains[1:-1]]
        return [c for c in chains if len(c) >= 2]

    def _split(self, chain: FloatArray, out: list[FloatArray]) -> None:
        # Iterative rather than recursive: map boundaries can hold thousands of points.
        stack = [chain]
        done: list[FloatArray] = []
        while stack:
            piece = stack.pop()
            if len(piece) < 3:
                done.append(piece)
                continue
            fit = fit_line(piece)
            if fit.max_residual <= self.split_threshold:
                done.append(piece)
                continue
            chord = piece[-1] - piece[0]
            norm = float(np.linalg.norm(chord))
            if norm < 1e-9:
                dist = np.linalg.norm(piece - piece[0], axis=1)
            else:
                normal = np.array([-chord[1], chord[0]]) / norm
                dist = np.abs((piece - piece[0]) @ normal)
            k = int(np.argmax(dist[1:-1])) + 1
            # Keep the split point in both halves: it is the corner both lines share.
            stack.append(piece[k:])
            stack.append(piece[: k + 1])
        # The stack pops the first half first, so ``done`` is already in order.
        out.extend(done)

    def _fits_one_line(self, a: FloatArray, b: FloatArray) -> bool:
        # A piece's end points may be the corner it shares with its other neighbour (split
        # points belong to both halves): judge the interior points only.
        a_in = a[1:-1] if len(a) > 4 else a
        b_in = b[1:-1] if len(b) > 4 else b
        fa, fb = fit_line(a_in), fit_line(b_in)
        cos = abs(float(fa.direction @ fb.direction))
        if cos < math.cos(self.merge_angle):
            return False
        return fit_line(np.vstack([a_in, b_in])).max_residual <= self.merge_threshold

    def _merge(self, pieces: list[FloatArray], *, closed: bool) -> list[FloatArray]:
        merged = list(pieces)
        changed = True
        while changed and len(merged) > 1:
            changed = False
            i = 0
            while i < len(merged):
                j = i + 1
                if j == len(merged):
                    if not (closed and len(merged) > 2):
                        break
                    j = 0
                a, b = merged[i], merged[j]
                gap = float(np.linalg.norm(b[0] - a[-1]))
                if gap <= self.merge_gap and self._fits_one_line(a, b):
                    joined = np.vstack([a, b[1:] if gap < 1e-9 else b])
                    if j == 0:
                        merged = [joined, *merged[1:i]]
                    else:
                        merged[i : j + 1] = [joined]
                    changed = True
                else:
                    i += 1
        return merged


LINE_EXTRACTORS: Registry[LineExtractor] = Registry("line extractor")
"""Line extractor slot: factories ``(SplitAndMerge parameters) -> LineExtractor``."""
LINE_EXTRACTORS.register("split_and_merge", lambda params: params)
