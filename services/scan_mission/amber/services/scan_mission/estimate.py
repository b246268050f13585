"""Source estimation: point sources in the mapped walls fitted to the detector counts.

The estimator's forward model is its own, deliberately simpler than the sim's physics
(:mod:`amber.services.sim.radiation`, which this service never imports): it uses only
the readings, the map's walls and what the operator states (a wall-material prior).

Forward model (lengths m, ``map`` frame). A source ``s`` lies in mapped wall ``w`` at
along-wall ``u``, height ``z`` and ``depth`` behind the face. A reading's detector centre
``p`` (or every sub-sample of its path, :meth:`Readings.sample_points`) sees

    n = S · ( b + Σ_s D1m_s · G(|p − x_s|) · exp(−μ ℓ_s) · (1 + μ ℓ_s) )   counts/s

* ``G(d) = (1 + a²/(5 d²)) / d²``: the inverse square law with the leading finite-size
  term of a spherical detector of radius ``a`` (the series of its volume average,
  accurate to 1 % beyond ``d = 2a``; Knoll, *Radiation Detection and Measurement*, §4).
* ``ℓ_s``: the chord of the line source → detector inside the wall material *as the map
  shows it*: one box behind each mapped face, ``wall_thickness`` thick (an assumption;
  the map sees faces only), closed at convex corners, so at a reflex corner the rays
  through the neighbouring wall are attenuated too.
* ``exp(−μℓ)(1 + μℓ)``: Beer–Lambert with the *linear* build-up factor ``B = 1 + μℓ``
  (the leading term of the usual build-up fits, e.g. the Berger form
  ``1 + C μℓ exp(D μℓ)`` with ``C = 1, D = 0``; Shultis & Faw, *Radiation Shielding*).
  ``μ`` is the wall material's attenuation coefficient: known (operator), or fitted as
  one nuisance parameter of the room, optionally with a Gaussian prior.
* ``S`` the detector sensitivity and, unless the reading carries its live time, the
  non-paralysable dead time ``τ`` of the detector datasheet
  (:data:`amber.common.detector.DETECTOR`): the expected counts are ``λ = T n / (1 + n τ)``
  (with a live time ``T_live``, ``λ = T_live n``; Knoll, §4.VII).
* ``ε(θ)``: the detector's relative efficiency for a source at ``θ`` from its axis,
  the datasheet's polar table (45° steps) interpolated linearly, with the detector
  facing the wall of its reading (as every mission layout aims it). ``G`` is weighted
  by it; the background is one fitted constant (what the detector sees of it).
* Not modelled: extended sources and the crystal's true shape (the relative model
  error ``relative_sigma`` covers them).

Likelihood: the counts are Poisson, but a reading's position carries localisation and
arm errors and the model is approximate, so each reading's variance is the effective
variance (Orear 1982, errors in both variables) ``V = λ + (σ_p |∇_p λ|)² + (σ_r λ)²``
and the fit is least squares on ``(n − λ)/sqrt(V(θ))``
(``scipy.optimize.least_squares``, trust region reflective, bounds).

Model order (which sources exist) is chosen by the Bayesian information criterion
``BIC = 2 NLL + k ln N`` (Schwarz 1978) over a sequence of moves, each refitting every
parameter and accepted only if it lowers the BIC (births and splits by more than
``bic_margin``, the look-elsewhere guard of picking the best of many starts):

* **birth**: a sparse search over candidate positions in and behind the mapped walls near
  the readings with the largest weighted residuals (a grid of along-wall, height and
  depth atoms, each scored by the weighted least-squares gain of its best amplitude, as
  in matching pursuit, Mallat & Zhang 1993), the best atom refined by the full fit;
* **split**: a source replaced by two at ± a step along the wall or in height (a close
  pair fitted as one source in the middle);
* **merge**: two sources closer than ``merge_distance`` replaced by one;
* **death**: a source seen above 3σ by fewer than ``min_support`` readings, not
  localised (1σ radius above ``max_position_sigma``), or whose removal costs less than
  ``bic_margin``.

These are the birth/death and split/merge moves of reversible-jump samplers
(Green 1995; Richardson & Green 1997), used here deterministically with the BIC as the
acceptance criterion. Sources are constrained to the walls the detector saw, within
``u_margin`` of the seen along-wall range and ``z_margin`` of the seen heights, and to
``0 ≤ depth ≤ max_depth`` behind the face (never in free space).

Uncertainty: the inverse Fisher information ``(Σ ∇λ ∇λᵀ / V)⁻¹`` at the optimum
(μ and the background marginalised by the inversion), propagated to the ``map``
position, plus a systematic floor (``systematic_position_sigma``,
``systematic_strength_rel``) for what the Fisher information cannot see: the model's
own error against real physics. The characterisation bench checks the calibration.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import msgspec
import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from amber.common.detector import DETECTOR
from amber.common.registry import Registry
from amber.common.robot import MOUNTS
from amber.common.slabs import WallSlab, path_lengths_in_slabs
from amber.services.scan_mission.scan_points import CORNER_TOLERANCE, Wall

FloatArray = NDArray[np.float64]

#: Longest step between the sub-samples a moving reading is integrated over, m.
PATH_SAMPLE_STEP = 0.01


@dataclass(frozen=True)
class Readings:
    """Measured readings, one row each, in ``map`` (m).

    A reading integrates the detector over its window. A static reading (a dwell at a
    point) has its detector centre in ``positions``; a moving one (a sweep) went in a
    straight line from ``path_start`` to ``path_end`` at constant speed during the window,
    and its expected counts are the model averaged along that path
    (:meth:`sample_points`). ``positions`` is then the path midpoint.

    Attributes:
        positions: (N, 3) detector centre (static) or path midpoint (moving), m.
        counts: (N,) recorded counts.
        dwell_s: (N,) real integration time, s.
        wall_ids: (N,) id of the wall each reading faces.
        path_start, path_end: (N, 3) detector centre at the window's start and end, m;
            ``None`` = static at ``positions`` (rows where start == end are static too).
        live_time_s: (N,) detector live time (the window less the dead time), s; ``None``
            = the detector reports no live time (dead time is then modelled from the
            detector's datasheet value, see :class:`EstimatorConfig`).
    """

    positions: FloatArray
    counts: FloatArray
    dwell_s: FloatArray
    wall_ids: NDArray[np.int64]
    path_start: FloatArray | None = None
    path_end: FloatArray | None = None
    live_time_s: FloatArray | None = None

    def __post_init__(self) -> None:
        n = len(self.positions)
        if not (len(self.counts) == len(self.dwell_s) == len(self.wall_ids) == n):
            raise ValueError("readings arrays differ in length")
        if (self.path_start is None) != (self.path_end is None):
            raise ValueError("path_start and path_end come together")
        for name in ("path_start", "path_end"):
            value = getattr(self, name)
            if value is not None and np.shape(value) != (n, 3):
                raise ValueError(f"{name} must be (N, 3)")
        if self.live_time_s is not None and len(self.live_time_s) != n:
            raise ValueError("live_time_s differs in length")

    @classmethod
    def from_paths(
        cls,
        path_start: FloatArray,
        path_end: FloatArray,
        counts: FloatArray,
        dwell_s: FloatArray,
        wall_ids: NDArray[np.int64],
        live_time_s: FloatArray | None = None,
    ) -> Readings:
        """Readings integrated along straight paths (``positions`` = the midpoints)."""
        start = np.asarray(path_start, dtype=np.float64).reshape(-1, 3)
        end = np.asarray(path_end, dtype=np.float64).reshape(-1, 3)
        return cls(
            positions=(start + end) / 2.0,
            counts=np.asarray(counts, dtype=np.float64),
            dwell_s=np.asarray(dwell_s, dtype=np.float64),
            wall_ids=np.asarray(wall_ids, dtype=np.int64),
            path_start=start,
            path_end=end,
            live_time_s=None if live_time_s is None else np.asarray(live_time_s, np.float64),
        )

    def __len__(self) -> int:
        return len(self.counts)

    def concat(self, other: Readings) -> Readings:
        """These readings followed by ``other``'s (paths and live times kept if both
        have them; a static side gets start = end = its position)."""
        paths = self.path_start is not None or other.path_start is not None
        live = self.live_time_s is not None and other.live_time_s is not None

        def ends(r: Readings) -> tuple[FloatArray, FloatArray]:
            if r.path_start is None or r.path_end is None:
                return r.positions, r.positions
            return r.path_start, r.path_end

        (s0, e0), (s1, e1) = ends(self), ends(other)
        return Readings(
            positions=np.concatenate([self.positions, other.positions]),
            counts=np.concatenate([self.counts, other.counts]),
            dwell_s=np.concatenate([self.dwell_s, other.dwell_s]),
            wall_ids=np.concatenate([self.wall_ids, other.wall_ids]),
            path_start=np.concatenate([s0, s1]) if paths else None,
            path_end=np.concatenate([e0, e1]) if paths else None,
            live_time_s=(
                np.concatenate([self.live_time_s, other.live_time_s])  # type: ignore[list-item]
                if live
                else None
            ),
        )

    def sample_points(
        self, step: float = PATH_SAMPLE_STEP
    ) -> tuple[FloatArray, NDArray[np.int64], FloatArray]:
        """Points the model is evaluated at: (M, 3) positions, (M,) owning reading, (M,)
        weights summing to 1 per reading.

        A moving reading of path length ``L`` gets ``ceil(L / step)`` sub-samples at the
        midpoints of equal pieces (the midpoint rule: at constant speed the window's mean
        of the model is its mean over the path); a static one its own position.
        """
        n = len(self.counts)
        if self.path_start is None or self.path_end is None:
            return self.positions, np.arange(n, dtype=np.int64), np.ones(n)
        length = np.linalg.norm(self.path_end - self.path_start, axis=1)
        pieces = np.maximum(1, np.ceil(length / step - 1e-9)).astype(np.int64)
        owner = np.repeat(np.arange(n, dtype=np.int64), pieces)
        first = np.concatenate([[0], np.cumsum(pieces)[:-1]]).astype(np.int64)
        index = np.arange(len(owner)) - np.repeat(first, pieces)
        fraction = (index + 0.5) / np.repeat(pieces, pieces)
        start = self.path_start[owner]
        points = start + fraction[:, None] * (self.path_end[owner] - start)
        static = np.repeat(length < 1e-9, pieces)
        points[static] = self.positions[owner[static]]
        weight = 1.0 / np.repeat(pieces, pieces).astype(np.float64)
        return np.asarray(points, dtype=np.float64), owner, weight


@dataclass(frozen=True)
class EstimatedSource:
    """A fitted source.

    Attributes:
        wall_id: Wall it lies in.
        position: (x, y, z) in ``map``, m.
        u, z, depth: Along-wall position, height and depth behind the face, m.
        dose_rate_1m: Unshielded dose rate at 1 m, µSv/h.
        optical_depth: ``τ = μ · depth`` of its wall cover, 1.
        position_sigma: 1σ of x, y, z, m.
        dose_rate_1m_sigma: 1σ of ``dose_rate_1m``, µSv/h.
        position_covariance: 3×3 covariance of (x, y, z), m² (row-major), floor included.
        systematic_position_sigma: The position floor included in ``position_sigma`` and
            ``position_covariance`` (added in quadrature to each axis), m.
        systematic_strength_rel: The relative strength floor included in
            ``dose_rate_1m_sigma`` (in quadrature), 1.
    """

    wall_id: int
    position: tuple[float, float, float]
    u: float
    z: float
    depth: float
    dose_rate_1m: float
    optical_depth: float
    position_sigma: tuple[float, float, float]
    dose_rate_1m_sigma: float
    position_covariance: tuple[tuple[float, float, float], ...] = ()
    systematic_position_sigma: float = 0.0
    systematic_strength_rel: float = 0.0

    @property
    def position_uncertainty(self) -> float:
        """Radius of the 1σ position error, sqrt(σx² + σy² + σz²), m (floor included)."""
        return math.sqrt(sum(s * s for s in self.position_sigma))

    @property
    def strength_rel_sigma(self) -> float:
        """Relative 1σ of the strength, 1 (floor included)."""
        return self.dose_rate_1m_sigma / self.dose_rate_1m if self.dose_rate_1m > 0 else math.inf

    @property
    def statistical_position_uncertainty(self) -> float:
        """:attr:`position_uncertainty` without the floor: the counts' (Fisher) part, the
        one more readings shrink, m."""
        floor = 3.0 * self.systematic_position_sigma**2
        return math.sqrt(max(sum(s * s for s in self.position_sigma) - floor, 0.0))

    @property
    def statistical_strength_rel_sigma(self) -> float:
        """:attr:`strength_rel_sigma` without the floor (the Fisher part), 1."""
        total = self.strength_rel_sigma
        if not math.isfinite(total):
            return total
        return math.sqrt(max(total * total - self.systematic_strength_rel**2, 0.0))

    def statistical_position_covariance(self) -> FloatArray:
        """:attr:`position_covariance` without the floor (3×3, m²)."""
        cov = (
            np.array(self.position_covariance, dtype=np.float64)
            if self.position_covariance
            else np.diag(np.square(self.position_sigma))
        )
        return np.asarray(cov - np.eye(3) * self.systematic_position_sigma**2, dtype=np.float64)

    def mahalanobis(self, point: Sequence[float]) -> float:
        """Mahalanobis distance of ``point`` (m, ``map``) from the position, 1."""
        delta = np.subtract(point, self.position)
        cov = (
            np.array(self.position_covariance)
            if self.position_covariance
            else np.diag(np.square(self.position_sigma))
        )
        try:
            return float(math.sqrt(max(float(delta @ np.linalg.solve(cov, delta)), 0.0)))
        except np.linalg.LinAlgError:
            return math.inf


@dataclass(frozen=True)
class Estimate:
    """Result of an estimation: sources, background, wall attenuation and fit statistics.

    Attributes:
        attenuation_per_m: μ used (known) or fitted, 1/m; NaN when no source needed it.
        attenuation_sigma: Its 1σ, 1/m (0 if known).
        moves: Accepted model moves in order (``birth``, ``split``, ``merge``, ``death``).
    """

    sources: list[EstimatedSource]
    background: float
    background_sigma: float
    nll: float
    bic: float
    bic_by_order: list[float] = field(default_factory=list)
    attenuation_per_m: float = math.nan
    attenuation_sigma: float = math.nan
    moves: list[str] = field(default_factory=list)


class EstimatorConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Source estimator parameters.

    Attributes:
        sensitivity: Detector counts per second per µSv/h (datasheet).
        dead_time_s: Detector non-paralysable dead time, s (datasheet); used when a
            reading carries no live time.
        angular_response: Weight each source's term by the datasheet's angular response
            table for the detector facing the reading's wall.
        detector_radius: Radius of the detector's sensitive volume, m.
        attenuation_per_m: Wall material μ (1/m) if the operator knows it (then fixed),
            else ``None`` (fitted).
        attenuation_prior: Operator's wall-material prior ``(mean, σ)`` of μ, 1/m, or
            ``None`` (flat within ``attenuation_range``). The mean also starts the fit.
        attenuation_range: Bounds of a fitted μ, 1/m.
        wall_thickness: Assumed thickness of the material behind every mapped face, m
            (the map shows faces only); also the largest depth.
        position_sigma: 1σ error of a reading's position (localisation + arm), m.
        relative_sigma: Relative model error (calibration, angular response, build-up), 1.
        min_support: A source must raise at least this many readings by more than 3σ.
        max_position_sigma: A source whose 1σ position radius exceeds this is dropped, m.
        max_sources: Largest number of sources.
        bic_margin: BIC drop a birth or split must bring.
        initial_depth: Depth of a new source at its refinement start, m.
        max_depth: Upper bound of a source's depth behind the face, m.
        max_height: Upper bound of a source's height, m.
        u_margin: How far beyond the along-wall range the detector saw a source may lie, m.
        z_margin: How far beyond the seen heights a source may lie, m.
        seeds: Readings with the largest weighted residuals a birth searches around.
        atom_half_width: Half width of a birth's candidate grid around a seed, m.
        atom_support_radius: A birth scores its candidate atoms on the readings within
            this of the seed only, m (beyond it an atom's kernel is a few % of its peak at
            the survey standoff and adds noise, not signal, to the score; the chosen atom
            is then refined and judged by the full fit on every reading). Without it a
            whole wall's sweep readings made each birth cost seconds.
        atom_score_cell: Side of the cubes a birth pools the near readings in to score its
            atoms, m (a sweep reads every 1 cm; a stop-and-measure survey's points, 10 cm
            apart, stay one per pool).
        atom_step: Step of that grid along the wall and in height, m.
        atom_depths: Depths of the candidate atoms, m.
        split_steps: Half separations a split tries, m.
        split_chi2: A split is tried only for a source whose readings within 0.35 m
            have a mean squared normalised residual above this, 1.
        merge_distance: Sources closer than this are tried merged, m.
        max_rounds: Rounds of (births, splits, merges, deaths).
        systematic_position_sigma: Floor added in quadrature to each position axis, m
            (the model's own error against richer physics, which the Fisher information
            cannot see; fitted with ``amber bench characterisation --calibrate`` on its
            calibration scenarios to 0.95 2σ coverage).
        systematic_strength_rel: Floor added in quadrature to the relative strength σ, 1
            (fitted as ``systematic_position_sigma``).
    """

    sensitivity: float = DETECTOR.sensitivity_cps_per_usv_h
    dead_time_s: float = DETECTOR.dead_time_s
    angular_response: bool = True
    detector_radius: float = MOUNTS.detector_radius
    attenuation_per_m: float | None = None
    attenuation_prior: tuple[float, float] | None = None
    attenuation_range: tuple[float, float] = (0.0, 40.0)
    wall_thickness: float = 0.15
    position_sigma: float = 0.005
    relative_sigma: float = 0.03
    min_support: int = 3
    max_position_sigma: float = 0.25
    max_sources: int = 8
    bic_margin: float = 10.0
    initial_depth: float = 0.02
    max_depth: float = 0.08
    max_height: float = 4.0
    u_margin: float = 0.10
    z_margin: float = 0.30
    seeds: int = 6
    atom_half_width: float = 0.12
    atom_support_radius: float = 0.75
    atom_score_cell: float = 0.03
    atom_step: float = 0.03
    atom_depths: tuple[float, ...] = (0.005, 0.035)
    split_steps: tuple[float, ...] = (0.08,)
    split_chi2: float = 1.3
    merge_distance: float = 0.30
    max_rounds: int = 3
    systematic_position_sigma: float = 0.0012
    systematic_strength_rel: float = 0.015


class SourceEstimator(Protocol):
    """Algorithm slot: readings and walls → estimated sources."""

    def estimate(
        self, readings: Readings, walls: Sequence[Wall], start: Estimate | None = None
    ) -> Estimate:
        """Fit sources to ``readings`` on the given walls (``start``: an earlier estimate
        of the same place, e.g. before a follow-up scan, to start from)."""
        ...


def map_slabs(walls: Sequence[Wall], thickness: float, height: float) -> list[WallSlab]:
    """Boxes of wall material behind the mapped faces: ``thickness`` deep, ``height`` tall.

    A box is extended by the thickness at an end whose neighbouring wall (an end point
    within :data:`CORNER_TOLERANCE`) turns left (a convex corner), closing it; at a
    reflex corner it is not (the extension would poke into the room).
    """
    slabs = []
    for wall in walls:
        direction = wall.direction
        extend = [0.0, 0.0]
        for other in walls:
            if other.wall_id == wall.wall_id:
                continue
            if (
                math.dist(other.end, wall.start) < CORNER_TOLERANCE
                and _cross(other.direction, direction) > 0
            ):
                extend[0] = thickness
            if (
                math.dist(wall.end, other.start) < CORNER_TOLERANCE
                and _cross(direction, other.direction) > 0
            ):
                extend[1] = thickness
        mid = (wall.length + extend[1] - extend[0]) / 2.0
        centre = wall.point(mid) - (thickness / 2.0) * wall.normal
        slabs.append(
            WallSlab(
                center=(float(centre[0]), float(centre[1])),
                yaw=math.atan2(float(direction[1]), float(direction[0])),
                length=wall.length + extend[0] + extend[1],
                thickness=thickness,
                height=height,
            )
        )
    return slabs


def _cross(a: FloatArray, b: FloatArray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


class _Context:
    """What every model of one estimation shares: readings, sub-samples, walls, boxes."""

    def __init__(self, readings: Readings, walls: Sequence[Wall], config: EstimatorConfig):
        self.r = readings
        self.cfg = config
        self.walls = {w.wall_id: w for w in walls}
        self.counts = np.asarray(readings.counts, dtype=np.float64)
        self.n = len(self.counts)
        points, owner, weight = readings.sample_points()
        self.points = points
        self.owner = owner
        self.weight = weight
        self.moving = len(points) != self.n
        self.live = readings.live_time_s is not None
        time = readings.live_time_s if readings.live_time_s is not None else readings.dwell_s
        self.time = np.maximum(np.asarray(time, dtype=np.float64), 1e-12)
        height = max(config.max_height, float(np.max(points[:, 2])) + 1.0) if self.n else 4.0
        self.slabs = tuple(map_slabs(walls, config.wall_thickness, height))
        self.regions = self._regions()
        # The detector faces the wall it measures (every mission layout aims it so).
        normals = {w.wall_id: w.normal for w in walls}
        wall_of_sample = readings.wall_ids[owner]
        self.axes = np.array(
            [
                [-normals[int(w)][0], -normals[int(w)][1], 0.0] if int(w) in normals else [0, 0, 0]
                for w in wall_of_sample
            ]
        ).reshape(-1, 3)
        self._cache: dict[bytes, tuple[FloatArray, FloatArray, FloatArray]] = {}
        # Fits and births already computed in this estimation, by (source walls, start θ):
        # a round that changes nothing repeats the previous round's last birth, split,
        # merge and death trials from the same model, and these are deterministic.
        self.fits: dict[tuple[tuple[int, ...], bytes], _Fit] = {}
        self.births: dict[tuple[tuple[int, ...], bytes], _Fit | None] = {}

    def _regions(self) -> dict[int, tuple[float, float, float, float]]:
        """Per seen wall: (u_lo, u_hi, z_lo, z_hi) where its sources may lie."""
        out = {}
        cfg = self.cfg
        for wall_id in sorted({int(w) for w in self.r.wall_ids}):
            wall = self.walls.get(wall_id)
            if wall is None:
                continue
            mine = self.points[self.r.wall_ids[self.owner] == wall_id]
            us = np.array([wall.along(p) for p in mine])
            out[wall_id] = (
                max(float(us.min()) - cfg.u_margin, -cfg.u_margin),
                min(float(us.max()) + cfg.u_margin, wall.length + cfg.u_margin),
                max(float(mine[:, 2].min()) - cfg.z_margin, 0.0),
                min(float(mine[:, 2].max()) + cfg.z_margin, cfg.max_height),
            )
        return out

    def reduce(self, per_sample: FloatArray) -> FloatArray:
        """Weighted mean over each reading's sub-samples."""
        if not self.moving:
            return per_sample
        return np.asarray(
            np.bincount(self.owner, weights=per_sample * self.weight, minlength=self.n),
            dtype=np.float64,
        )

    def source_xyz(self, wall_id: int, u: float, z: float, depth: float) -> FloatArray:
        wall = self.walls[wall_id]
        xy = wall.point(u) - depth * wall.normal
        return np.array([xy[0], xy[1], z])

    def geometry(
        self, xyz: FloatArray, points: FloatArray | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Per sample: ``G(d)`` (1/m²), the chord in wall material (m), and ``p − x``.

        Cached by source position: one least-squares step evaluates the same sources for
        its residuals, their variances and the Jacobian.
        """
        if points is None:
            key = xyz.tobytes()
            hit = self._cache.get(key)
            if hit is not None:
                return hit
        pts = self.points if points is None else points
        delta = pts - xyz
        d2 = np.maximum(np.sum(delta * delta, axis=1), self.cfg.detector_radius**2)
        a2 = self.cfg.detector_radius**2
        g = (1.0 + a2 / (5.0 * d2)) / d2
        if self.cfg.angular_response:
            cos = -np.sum(delta * self.axes, axis=1) / np.sqrt(d2)
            g = g * DETECTOR.relative_efficiency(cos)
        chord = path_lengths_in_slabs(pts, xyz, self.slabs)
        if points is None:
            if len(self._cache) > 512:
                self._cache.clear()
            self._cache[key] = (g, chord, delta)
        return g, chord, delta


def _shield(mu: float, chord: FloatArray) -> FloatArray:
    """Transmission with linear build-up, ``exp(−μℓ)(1 + μℓ)``."""
    x = mu * chord
    return np.asarray(np.exp(-x) * (1.0 + x), dtype=np.float64)


@dataclass
class _Fit:
    """A fitted model: source walls, parameters and its scores."""

    walls: list[int]
    theta: FloatArray
    objective: float
    bic: float


class _Model:
    """Parameter layout and forward model for sources on ``source_walls``.

    θ = per source (u, z, depth, log D1m), then μ if fitted, then log background.
    """

    def __init__(self, ctx: _Context, source_walls: list[int]) -> None:
        self.ctx = ctx
        self.source_walls = source_walls
        self.cfg = ctx.cfg
        self.k = len(source_walls)
        self.free_mu = self.cfg.attenuation_per_m is None and self.k > 0
        self.size = 4 * self.k + (1 if self.free_mu else 0) + 1

    def mu(self, theta: FloatArray) -> float:
        if self.free_mu:
            return float(theta[4 * self.k])
        if self.cfg.attenuation_per_m is not None:
            return float(self.cfg.attenuation_per_m)
        return self.default_mu(self.cfg)

    @staticmethod
    def default_mu(cfg: EstimatorConfig) -> float:
        if cfg.attenuation_per_m is not None:
            return float(cfg.attenuation_per_m)
        if cfg.attenuation_prior is not None:
            return float(cfg.attenuation_prior[0])
        return 12.0

    def unpack(self, theta: FloatArray, k: int) -> tuple[float, float, float, float]:
        u, z, depth, log_d = theta[4 * k : 4 * k + 4]
        return float(u), float(z), float(depth), float(math.exp(log_d))

    def xyz(self, theta: FloatArray, k: int) -> FloatArray:
        u, z, depth, _ = self.unpack(theta, k)
        return self.ctx.source_xyz(self.source_walls[k], u, z, depth)

    def _true_rate(
        self, theta: FloatArray
    ) -> tuple[FloatArray, list[tuple[FloatArray, FloatArray, FloatArray, FloatArray]]]:
        """Dead-time-free dose rate per reading (µSv/h) and each source's sample terms."""
        ctx = self.ctx
        mu = self.mu(theta)
        dose: FloatArray = np.full(ctx.n, math.exp(float(theta[-1])))
        parts = []
        for k in range(self.k):
            _, _, _, d1m = self.unpack(theta, k)
            g, chord, delta = ctx.geometry(self.xyz(theta, k))
            kernel = g * _shield(mu, chord)
            dose = dose + d1m * ctx.reduce(kernel)
            parts.append((g, chord, delta, kernel))
        return dose, parts

    def _counts(self, dose: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Expected counts and dλ/d(dose) per reading."""
        ctx, cfg = self.ctx, self.cfg
        cps = cfg.sensitivity * dose
        if ctx.live or cfg.dead_time_s <= 0.0:
            return ctx.time * cps, ctx.time * cfg.sensitivity
        factor = 1.0 / (1.0 + cps * cfg.dead_time_s)
        return ctx.time * cps * factor, ctx.time * cfg.sensitivity * factor * factor

    def rates(self, theta: FloatArray) -> FloatArray:
        dose, _ = self._true_rate(theta)
        return self._counts(dose)[0]

    def rates_and_jacobian(self, theta: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Expected counts and their derivatives (N, size).

        Amplitude, μ and background derivatives are exact; geometry ones are central
        differences of the one kernel they affect.
        """
        ctx = self.ctx
        mu = self.mu(theta)
        dose, parts = self._true_rate(theta)
        lam, slope = self._counts(dose)
        jac = np.zeros((ctx.n, self.size))
        jac[:, -1] = math.exp(float(theta[-1]))
        mu_column = np.zeros(ctx.n)
        for k in range(self.k):
            wall_id = self.source_walls[k]
            u, z, depth, d1m = self.unpack(theta, k)
            g, chord, _, kernel = parts[k]
            jac[:, 4 * k + 3] = d1m * ctx.reduce(kernel)
            # d/dμ of exp(−μℓ)(1 + μℓ) = −μ ℓ² exp(−μℓ).
            mu_column += d1m * ctx.reduce(-g * mu * chord * chord * np.exp(-mu * chord))
            here = ctx.reduce(kernel)
            for j in range(3):
                # Forward differences (toward the interior at the depth's upper bound).
                h = 1e-5 if j < 2 or depth + 1e-5 <= self.cfg.max_depth else -1e-5
                moved = [u, z, depth]
                moved[j] += h
                gg, cc, _ = ctx.geometry(ctx.source_xyz(wall_id, *moved))
                jac[:, 4 * k + j] = d1m * (ctx.reduce(gg * _shield(mu, cc)) - here) / h
        if self.free_mu:
            jac[:, 4 * self.k] = mu_column
        return lam, jac * slope[:, None]

    def position_gradient(self, theta: FloatArray) -> FloatArray:
        """|∂λ/∂p| per reading, counts per m (inverse-square part)."""
        ctx = self.ctx
        dose, parts = self._true_rate(theta)
        _, slope = self._counts(dose)
        total = np.zeros((ctx.n, 3))
        for k in range(self.k):
            _, _, _, d1m = self.unpack(theta, k)
            _, _, delta, kernel = parts[k]
            dist2 = np.maximum(np.sum(delta * delta, axis=1), 1e-6)
            per_sample = -(2.0 * d1m * kernel / dist2)[:, None] * delta
            for axis in range(3):
                total[:, axis] += ctx.reduce(per_sample[:, axis])
        return np.asarray(np.linalg.norm(total, axis=1) * slope, dtype=np.float64)

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        cfg = self.cfg
        lo: list[float] = []
        hi: list[float] = []
        for wall_id in self.source_walls:
            u_lo, u_hi, z_lo, z_hi = self.ctx.regions[wall_id]
            lo += [u_lo, z_lo, 0.0, math.log(1e-4)]
            hi += [u_hi, z_hi, min(cfg.max_depth, cfg.wall_thickness), math.log(1e5)]
        if self.free_mu:
            lo.append(cfg.attenuation_range[0])
            hi.append(cfg.attenuation_range[1])
        lo.append(math.log(1e-6))
        hi.append(math.log(1e4))
        return np.array(lo), np.array(hi)


@dataclass
class PoissonMLEstimator:
    """Maximum-likelihood source estimator with BIC-selected moves (module docstring)."""

    config: EstimatorConfig = field(default_factory=EstimatorConfig)

    # ------------------------------------------------------------------ driver

    def estimate(
        self, readings: Readings, walls: Sequence[Wall], start: Estimate | None = None
    ) -> Estimate:
        """Fit sources to ``readings`` on ``walls`` (the map's walls).

        ``start``: an earlier estimate of the same place (e.g. before a follow-up scan)
        whose sources start the moves instead of the background alone.
        """
        if len(readings.counts) == 0:
            return Estimate([], 0.0, math.inf, 0.0, 0.0)
        ctx = _Context(readings, walls, self.config)
        self._log_n = math.log(ctx.n)
        exposure = ctx.time * self.config.sensitivity
        background0 = max(float(np.percentile(ctx.counts / exposure, 10)), 1e-4)
        best = self._fit(ctx, [], np.array([math.log(background0)]))
        if start is not None:
            kept = [s for s in start.sources if s.wall_id in ctx.regions]
            if kept:
                theta = [x for s in kept for x in (s.u, s.z, s.depth, math.log(s.dose_rate_1m))]
                tail = (
                    []
                    if self.config.attenuation_per_m is not None
                    else [
                        start.attenuation_per_m
                        if math.isfinite(start.attenuation_per_m)
                        else _Model.default_mu(self.config)
                    ]
                )
                warm = self._fit(
                    ctx,
                    [s.wall_id for s in kept],
                    np.array([*theta, *tail, math.log(max(start.background, 1e-4))]),
                )
                best = min(best, warm, key=lambda f: f.bic)
        history = [best.bic]
        moves: list[str] = []
        margin = self.config.bic_margin
        for _ in range(self.config.max_rounds):
            changed = False
            while len(best.walls) < self.config.max_sources:
                born = self._birth(ctx, best)
                history.append(born.bic if born else math.inf)
                if born is None or born.bic >= best.bic - margin:
                    break
                best, changed = born, True
                moves.append("birth")
            split = self._best_split(ctx, best)
            if split is not None and split.bic < best.bic - margin:
                best, changed = split, True
                moves.append("split")
            merged = self._best_merge(ctx, best)
            if merged is not None and merged.bic < best.bic:
                best, changed = merged, True
                moves.append("merge")
            reduced = self._eliminate(ctx, best)
            if len(reduced.walls) < len(best.walls):
                moves += ["death"] * (len(best.walls) - len(reduced.walls))
                best = reduced
            if not changed:
                break
        return self._result(ctx, best, history, moves)

    # ------------------------------------------------------------------ moves

    def _birth(self, ctx: _Context, fit: _Fit) -> _Fit | None:
        """The best candidate atom near the largest residuals, refined by the full fit."""
        key = (tuple(fit.walls), fit.theta.tobytes())
        if key not in ctx.births:
            born = self._new_birth(ctx, fit)
            ctx.births[key] = born
            return born
        return ctx.births[key]

    def _new_birth(self, ctx: _Context, fit: _Fit) -> _Fit | None:
        cfg = self.config
        model = _Model(ctx, fit.walls)
        lam = model.rates(fit.theta)
        weights = 1.0 / self._variance(model, fit.theta)
        residual = ctx.counts - lam
        score = residual * np.sqrt(weights)
        order = np.argsort(-score)
        mu = model.mu(fit.theta)
        best: tuple[float, int, float, float, float, float] | None = None
        tried: list[FloatArray] = []
        steps = np.arange(-cfg.atom_half_width, cfg.atom_half_width + 1e-9, cfg.atom_step)
        for index in order[: cfg.seeds]:
            if score[index] <= 3.0:
                break
            p = ctx.r.positions[int(index)]
            if any(np.linalg.norm(p - q) < cfg.atom_half_width for q in tried):
                continue
            tried.append(p)
            near = np.linalg.norm(ctx.r.positions - p, axis=1) <= cfg.atom_support_radius
            for wall_id, (u_lo, u_hi, z_lo, z_hi) in ctx.regions.items():
                wall = ctx.walls[wall_id]
                u0 = wall.along(p)
                if abs(wall.distance(p)) > 0.6 or not u_lo - 0.3 < u0 < u_hi + 0.3:
                    continue
                us = np.clip(u0 + steps, u_lo, u_hi)
                zs = np.clip(float(p[2]) + steps, z_lo, z_hi)
                uu, zz, dd = np.meshgrid(np.unique(us), np.unique(zs), cfg.atom_depths)
                atoms = np.stack([uu.ravel(), zz.ravel(), dd.ravel()], axis=1)
                gains = self._atom_gains(ctx, wall, atoms, mu, residual, weights, near)
                j = int(np.argmax(gains[:, 0]))
                if best is None or gains[j, 0] > best[0]:
                    u_j, z_j, depth_j = (float(v) for v in atoms[j])
                    best = (float(gains[j, 0]), wall_id, u_j, z_j, depth_j, float(gains[j, 1]))
        if best is None or best[0] <= 0.0:
            return None
        _, wall_id, u, z, depth, amplitude = best
        init = np.array([u, z, depth, math.log(max(amplitude, 1e-4))])
        return self._fit(ctx, [*fit.walls, wall_id], self._insert(model, fit.theta, [init]))

    def _atom_gains(
        self,
        ctx: _Context,
        wall: Wall,
        atoms: FloatArray,
        mu: float,
        residual: FloatArray,
        weights: FloatArray,
        near: NDArray[np.bool_],
    ) -> FloatArray:
        """Per atom (u, z, depth): weighted LS gain of its best amplitude and the amplitude,
        over the readings flagged ``near``, pooled per ``atom_score_cell`` cube (each
        pool's kernel taken at its readings' mean position: a score picks a refinement
        start, it is not the fit)."""
        cfg = ctx.cfg
        xy = wall.point(0.0)[None, :] + atoms[:, :1] * wall.direction - atoms[:, 2:3] * wall.normal
        xyz = np.concatenate([xy, atoms[:, 1:2]], axis=1)
        index = np.flatnonzero(near)
        positions = ctx.r.positions[index]
        keys = np.concatenate(
            [
                np.floor(positions / cfg.atom_score_cell).astype(np.int64),
                ctx.r.wall_ids[index][:, None],
            ],
            axis=1,
        )
        _, pool = np.unique(keys, axis=0, return_inverse=True)
        pool = pool.ravel()
        size = np.bincount(pool).astype(np.float64)
        pts = np.stack([np.bincount(pool, positions[:, k]) / size for k in range(3)], axis=1)
        # The axis of a reading is its first sub-sample's (they share the reading's wall).
        first = np.searchsorted(ctx.owner, index)
        pool_axes = np.zeros((len(size), 3))
        pool_axes[pool] = ctx.axes[first]
        # Counts per µSv/h at 1 m (dead-time slope at the current rates is ~ the exposure).
        exposure = ctx.time[index] * cfg.sensitivity
        weighted = np.bincount(pool, exposure * residual[index] * weights[index])
        squared = np.bincount(pool, exposure**2 * weights[index])
        a, m = len(xyz), len(pts)
        starts = np.repeat(pts[None], a, axis=0).reshape(-1, 3)
        ends = np.repeat(xyz, m, axis=0)
        delta = starts - ends
        d2 = np.maximum(np.sum(delta * delta, axis=1), cfg.detector_radius**2)
        a2 = cfg.detector_radius**2
        g = (1.0 + a2 / (5.0 * d2)) / d2
        if cfg.angular_response:
            axes = np.repeat(pool_axes[None], a, axis=0).reshape(-1, 3)
            g = g * DETECTOR.relative_efficiency(-np.sum(delta * axes, axis=1) / np.sqrt(d2))
        chord = path_lengths_in_slabs(starts, ends, ctx.slabs)
        kernel = (g * _shield(mu, chord)).reshape(a, m)
        projection = kernel @ weighted
        norm = (kernel * kernel) @ squared
        gain = np.where(
            (projection > 0) & (norm > 0), projection**2 / np.maximum(norm, 1e-300), 0.0
        )
        return np.stack([gain, projection / np.maximum(norm, 1e-300)], axis=1)

    def _best_split(self, ctx: _Context, fit: _Fit) -> _Fit | None:
        """Each source tried as two at ± a step along the wall or in height; the best."""
        if not fit.walls or len(fit.walls) >= self.config.max_sources:
            return None
        model = _Model(ctx, fit.walls)
        lam = model.rates(fit.theta)
        chi2 = (ctx.counts - lam) ** 2 / self._variance(model, fit.theta)
        best: _Fit | None = None
        for k in range(model.k):
            u, z, depth, d1m = model.unpack(fit.theta, k)
            # Only a source whose neighbourhood the model misfits can be two.
            near = np.linalg.norm(ctx.r.positions - model.xyz(fit.theta, k), axis=1) < 0.35
            if not np.any(near) or float(np.mean(chi2[near])) < self.config.split_chi2:
                continue
            for step in self.config.split_steps:
                for du, dz in ((step, 0.0), (0.0, step)):
                    pair = [
                        np.array([u - du, z - dz, depth, math.log(d1m / 2)]),
                        np.array([u + du, z + dz, depth, math.log(d1m / 2)]),
                    ]
                    others = [j for j in range(model.k) if j != k]
                    theta = self._compose(model, fit.theta, others, pair)
                    walls = [fit.walls[j] for j in others] + [fit.walls[k]] * 2
                    trial = self._fit(ctx, walls, theta)
                    if best is None or trial.bic < best.bic:
                        best = trial
        return best

    def _best_merge(self, ctx: _Context, fit: _Fit) -> _Fit | None:
        """Each pair closer than ``merge_distance`` tried as one source; the best."""
        model = _Model(ctx, fit.walls)
        best: _Fit | None = None
        for i in range(model.k):
            for j in range(i + 1, model.k):
                xi, xj = model.xyz(fit.theta, i), model.xyz(fit.theta, j)
                if float(np.linalg.norm(xi - xj)) > self.config.merge_distance:
                    continue
                _, _, di, si = model.unpack(fit.theta, i)
                _, _, dj, sj = model.unpack(fit.theta, j)
                keep = i if si >= sj else j
                w = si / (si + sj)
                wall = fit.walls[keep]
                target = ctx.walls[wall]
                mid = w * xi + (1 - w) * xj
                merged = np.array(
                    [target.along(mid), float(mid[2]), w * di + (1 - w) * dj, math.log(si + sj)]
                )
                others = [m for m in range(model.k) if m not in (i, j)]
                theta = self._compose(model, fit.theta, others, [merged])
                trial = self._fit(ctx, [fit.walls[m] for m in others] + [wall], theta)
                if best is None or trial.bic < best.bic:
                    best = trial
        return best

    def _eliminate(self, ctx: _Context, fit: _Fit) -> _Fit:
        """Deaths: outliers, unlocalised sources, and sources the BIC does not need."""
        cfg = self.config
        while fit.walls:
            model = _Model(ctx, fit.walls)
            support = self._support(model, fit.theta)
            weakest = int(np.argmin(support))
            if support[weakest] < cfg.min_support:
                fit = self._without(ctx, fit, weakest)
                continue
            spread = self._position_sigmas(model, fit.theta)
            vaguest = int(np.argmax(spread))
            if spread[vaguest] > cfg.max_position_sigma:
                fit = self._without(ctx, fit, vaguest)
                continue
            trials = [self._without(ctx, fit, k) for k in range(model.k)]
            candidate = min(trials, key=lambda t: t.bic)
            if candidate.bic < fit.bic + cfg.bic_margin:
                fit = candidate
            else:
                break
        return fit

    def _without(self, ctx: _Context, fit: _Fit, k: int) -> _Fit:
        model = _Model(ctx, fit.walls)
        others = [j for j in range(model.k) if j != k]
        theta = self._compose(model, fit.theta, others, [])
        return self._fit(ctx, [fit.walls[j] for j in others], theta)

    # ------------------------------------------------------------------ θ plumbing

    def _compose(
        self, model: _Model, theta: FloatArray, keep: list[int], extra: list[FloatArray]
    ) -> FloatArray:
        """θ of the sources ``keep`` of ``model`` followed by ``extra`` ones (u, z, d, logD)."""
        blocks = [theta[4 * j : 4 * j + 4] for j in keep] + list(extra)
        k = len(blocks)
        tail: list[float] = []
        if self.config.attenuation_per_m is None and k > 0:
            tail.append(model.mu(theta))
        tail.append(float(theta[-1]))
        head = np.concatenate(blocks) if blocks else np.zeros(0)
        return np.concatenate([head, np.array(tail)])

    def _insert(self, model: _Model, theta: FloatArray, extra: list[FloatArray]) -> FloatArray:
        return self._compose(model, theta, list(range(model.k)), extra)

    # ------------------------------------------------------------------ likelihood

    def _variance(self, model: _Model, theta: FloatArray) -> FloatArray:
        """Per-reading variance of the counts, counts²."""
        cfg = self.config
        lam = np.maximum(model.rates(theta), 1e-9)
        if cfg.position_sigma == 0.0 and cfg.relative_sigma == 0.0:
            return lam
        gradient = model.position_gradient(theta) if model.k else np.zeros_like(lam)
        return np.asarray(
            lam + (cfg.position_sigma * gradient) ** 2 + (cfg.relative_sigma * lam) ** 2,
            dtype=np.float64,
        )

    def _prior_residual(self, model: _Model, theta: FloatArray) -> FloatArray:
        prior = self.config.attenuation_prior
        if not model.free_mu or prior is None:
            return np.zeros(0)
        return np.array([(model.mu(theta) - prior[0]) / prior[1]])

    def _objective(self, model: _Model, theta: FloatArray) -> float:
        """Twice the negative log-likelihood (up to a constant), prior included."""
        counts = model.ctx.counts
        lam = model.rates(theta)
        variance = self._variance(model, theta)
        prior = self._prior_residual(model, theta)
        return float(np.sum((counts - lam) ** 2 / variance + np.log(variance)) + np.sum(prior**2))

    def _fit(self, ctx: _Context, walls: list[int], theta: FloatArray) -> _Fit:
        """Refit every parameter from ``theta``: effective-variance least squares with
        ``V`` re-evaluated at every step (Orear 1982)."""
        model = _Model(ctx, walls)
        lo, hi = model.bounds()
        x0 = np.clip(theta, lo + 1e-9, hi - 1e-9)
        key = (tuple(walls), x0.tobytes())
        done = ctx.fits.get(key)
        if done is not None:
            return done
        counts = ctx.counts
        prior = self.config.attenuation_prior

        def residuals(x: FloatArray) -> FloatArray:
            r = (counts - model.rates(x)) / np.sqrt(self._variance(model, x))
            return np.concatenate([r, self._prior_residual(model, x)])

        def jacobian(x: FloatArray) -> FloatArray:
            # Gauss–Newton part only (∂V/∂θ dropped): it only affects the step direction.
            _, dlam = model.rates_and_jacobian(x)
            out = -dlam / np.sqrt(self._variance(model, x))[:, None]
            if model.free_mu and prior is not None:
                row = np.zeros((1, model.size))
                row[0, 4 * model.k] = 1.0 / prior[1]
                out = np.concatenate([out, row])
            return np.asarray(out, dtype=np.float64)

        solution = optimize.least_squares(
            residuals,
            x0,
            jac=jacobian,  # type: ignore[arg-type]
            bounds=(lo, hi),
            method="trf",
            x_scale="jac",
            max_nfev=40 + 8 * model.size,
        )
        x = np.asarray(solution.x, dtype=np.float64)
        objective = self._objective(model, x)
        fit = _Fit(list(walls), x, objective, objective + model.size * self._log_n)
        ctx.fits[key] = fit
        return fit

    def _fisher(self, model: _Model, theta: FloatArray) -> FloatArray:
        _, grads = model.rates_and_jacobian(theta)
        variance = self._variance(model, theta)
        fisher = grads.T @ (grads / variance[:, None])
        prior = self.config.attenuation_prior
        if model.free_mu and prior is not None:
            fisher[4 * model.k, 4 * model.k] += 1.0 / prior[1] ** 2
        return np.asarray(fisher, dtype=np.float64)

    def _covariance(self, model: _Model, theta: FloatArray) -> FloatArray:
        """Inverse Fisher information at the optimum."""
        fisher = self._fisher(model, theta)
        try:
            return np.asarray(np.linalg.inv(fisher), dtype=np.float64)
        except np.linalg.LinAlgError:
            return np.asarray(np.linalg.pinv(fisher), dtype=np.float64)

    def _position_covariance(
        self, model: _Model, theta: FloatArray, cov: FloatArray, k: int
    ) -> FloatArray:
        wall = model.ctx.walls[model.source_walls[k]]
        jac = np.zeros((3, model.size))
        jac[:2, 4 * k] = wall.direction
        jac[2, 4 * k + 1] = 1.0
        jac[:2, 4 * k + 2] = -wall.normal
        return np.asarray(jac @ cov @ jac.T, dtype=np.float64)

    def _position_sigmas(self, model: _Model, theta: FloatArray) -> FloatArray:
        cov = self._covariance(model, theta)
        out = np.zeros(model.k)
        for k in range(model.k):
            block = cov[4 * k : 4 * k + 3, 4 * k : 4 * k + 3]
            out[k] = math.sqrt(max(float(np.trace(block)), 0.0))
        return out

    def _support(self, model: _Model, theta: FloatArray) -> FloatArray:
        """Per source: how many readings it raises by more than 3σ of their noise."""
        sigma = np.sqrt(self._variance(model, theta))
        ctx = model.ctx
        _, slope = model._counts(model._true_rate(theta)[0])
        out = np.zeros(model.k)
        mu = model.mu(theta)
        for k in range(model.k):
            _, _, _, d1m = model.unpack(theta, k)
            g, chord, _ = ctx.geometry(model.xyz(theta, k))
            contribution = d1m * ctx.reduce(g * _shield(mu, chord)) * slope
            out[k] = float(np.sum(contribution > 3.0 * sigma))
        return out

    # ------------------------------------------------------------------ result

    def _result(self, ctx: _Context, fit: _Fit, history: list[float], moves: list[str]) -> Estimate:
        cfg = self.config
        model = _Model(ctx, fit.walls)
        theta = fit.theta
        cov = self._covariance(model, theta)
        mu = model.mu(theta)
        sources = []
        for k, wall_id in enumerate(model.source_walls):
            u, z, depth, d1m = model.unpack(theta, k)
            xyz = model.xyz(theta, k)
            pos_cov = self._position_covariance(model, theta, cov, k)
            pos_cov = pos_cov + np.eye(3) * cfg.systematic_position_sigma**2
            sigma_xyz = tuple(float(math.sqrt(max(v, 0.0))) for v in np.diag(pos_cov))
            rel = math.sqrt(
                max(float(cov[4 * k + 3, 4 * k + 3]), 0.0) + cfg.systematic_strength_rel**2
            )
            sources.append(
                EstimatedSource(
                    wall_id=wall_id,
                    position=(float(xyz[0]), float(xyz[1]), float(xyz[2])),
                    u=u,
                    z=z,
                    depth=depth,
                    dose_rate_1m=d1m,
                    optical_depth=mu * depth,
                    position_sigma=(sigma_xyz[0], sigma_xyz[1], sigma_xyz[2]),
                    dose_rate_1m_sigma=d1m * rel,
                    position_covariance=tuple(
                        (float(r[0]), float(r[1]), float(r[2])) for r in pos_cov
                    ),
                    systematic_position_sigma=cfg.systematic_position_sigma,
                    systematic_strength_rel=cfg.systematic_strength_rel,
                )
            )
        background = math.exp(float(theta[-1]))
        sigma_b = background * math.sqrt(max(float(cov[-1, -1]), 0.0))
        if model.free_mu:
            mu_sigma = math.sqrt(max(float(cov[4 * model.k, 4 * model.k]), 0.0))
        else:
            mu_sigma = 0.0 if cfg.attenuation_per_m is not None else math.nan
        return Estimate(
            sources,
            background,
            sigma_b,
            fit.objective / 2.0,
            fit.bic,
            history,
            attenuation_per_m=mu if model.k or cfg.attenuation_per_m is not None else math.nan,
            attenuation_sigma=mu_sigma,
            moves=moves,
        )


#: Optional path keys of a measured row (a sweep's window); see :func:`readings_from_rows`.
PATH_KEYS = ("start_x", "start_y", "start_z", "end_x", "end_y", "end_z")


def readings_from_rows(rows: Sequence[Mapping[str, Any]]) -> Readings:
    """:class:`Readings` from measured store rows.

    Keys: ``x, y, z, counts, dwell_s, wall_id`` (a point reading); optionally the
    detector path of the window, ``start_x, start_y, start_z, end_x, end_y, end_z`` (m,
    ``map``; a row without them, or with any of them ``None``, is a point at x, y, z),
    and ``live_time_s`` (s; missing or ``None``: the dead time is modelled). Either all
    measured rows carry a live time or the estimator models dead time for all of them.
    """
    measured = [r for r in rows if r.get("status") == "measured"]
    positions = np.array([[r["x"], r["y"], r["z"]] for r in measured], dtype=np.float64).reshape(
        -1, 3
    )
    has_path = [all(r.get(k) is not None for k in PATH_KEYS) for r in measured]
    start = end = None
    if any(has_path):
        start = positions.copy()
        end = positions.copy()
        for i, (row, moving) in enumerate(zip(measured, has_path, strict=True)):
            if moving:
                start[i] = [row["start_x"], row["start_y"], row["start_z"]]
                end[i] = [row["end_x"], row["end_y"], row["end_z"]]
    live = [r.get("live_time_s") for r in measured]
    live_time = (
        np.array(live, dtype=np.float64) if measured and all(v is not None for v in live) else None
    )
    return Readings(
        positions=positions,
        counts=np.array([r["counts"] for r in measured], dtype=np.float64),
        dwell_s=np.array([r["dwell_s"] for r in measured], dtype=np.float64),
        wall_ids=np.array([r["wall_id"] for r in measured], dtype=np.int64),
        path_start=start,
        path_end=end,
        live_time_s=live_time,
    )


def _path_readings(rows: Sequence[Mapping[str, Any]]) -> Readings:
    """:class:`Readings` from stored sweep/follow-up readings (``x0..z1`` paths, m)."""
    return Readings.from_paths(
        np.array([[x["x0"], x["y0"], x["z0"]] for x in rows], dtype=np.float64).reshape(-1, 3),
        np.array([[x["x1"], x["y1"], x["z1"]] for x in rows], dtype=np.float64).reshape(-1, 3),
        np.array([x["counts"] for x in rows], dtype=np.float64),
        np.array([x["dwell_s"] for x in rows], dtype=np.float64),
        np.array([x["wall_id"] for x in rows], dtype=np.int64),
    )


def mission_readings(
    rows: Sequence[Mapping[str, Any]], stored_readings: Sequence[Mapping[str, Any]]
) -> Readings:
    """What the estimator fits of a mission: every stored reading (survey sweeps and
    follow-up scans), each with the detector's measured path over its window; a
    stop-and-measure survey contributes its point rows instead. (A swept mission's point
    rows are its readings binned per cell: fitting both would count every count twice.)

    ``rows``: the store's point rows; ``stored_readings``: its ``readings`` rows (those
    with a ``followup`` number belong to a follow-up scan)."""
    survey = [r for r in stored_readings if r.get("followup") is None]
    if survey or not stored_readings:
        return _path_readings(stored_readings) if stored_readings else readings_from_rows(rows)
    return readings_from_rows(rows).concat(_path_readings(stored_readings))


def binned_readings(
    rows: Sequence[Mapping[str, Any]], stored_readings: Sequence[Mapping[str, Any]]
) -> Readings:
    """A coarser, much cheaper view of a mission's readings for the follow-up decisions:
    the survey as its point rows (a sweep's readings binned per cell, each at the mean
    position of its readings), the follow-ups' readings as they are (with their paths).
    Good to a cell's fraction for where a candidate is; the report fits
    :func:`mission_readings`."""
    extra = [r for r in stored_readings if r.get("followup") is not None]
    base = readings_from_rows(rows)
    return base.concat(_path_readings(extra)) if extra else base


def encode_estimate(estimate: Estimate) -> bytes:
    """An estimate as msgpack bytes (NaN and inf kept), for the results store."""
    return msgspec.msgpack.encode(estimate)


def decode_estimate(data: bytes) -> Estimate:
    """Inverse of :func:`encode_estimate`."""
    return msgspec.msgpack.decode(data, type=Estimate)


SOURCE_ESTIMATORS: Registry[SourceEstimator] = Registry("source estimator")
"""Source estimator slot: factories ``(EstimatorConfig) -> SourceEstimator``."""
SOURCE_ESTIMATORS.register("poisson_ml", PoissonMLEstimator)
