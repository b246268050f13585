"""Source estimation: point sources in the walls fitted to the detector counts.

Forward model (the detector physics of :mod:`amber.common.radiation`): a source ``s``
lies in wall ``w`` at along-wall ``u``, height ``z`` and ``depth`` behind the face. A
detector reading at centre ``p`` with dwell ``T`` has Poisson counts with mean

    λ = S · T · ( b + Σ_s D1m_s · <1/r²>(|p − x_s|) · exp(−τ_s / cos θ_s) )

with ``S`` the sensitivity (counts/s per µSv/h), ``b`` the background (µSv/h), ``<1/r²>``
the finite-detector average (:func:`amber.common.radiation.mean_inverse_square`) and
``exp(−τ/cos θ)`` Beer–Lambert through the source's own wall: the chord from a source
``depth`` behind the face to the face is ``depth / cos θ`` (θ from the wall normal), so
``τ = μ · depth``. When the wall material's ``μ`` is configured, ``τ`` follows from the
depth; otherwise ``τ`` is a free parameter per source (the map says nothing about the
material).

Moving readings (a sweep's windows): a reading may carry the straight path its detector
centre followed during the window (``path_start`` → ``path_end``, see :class:`Readings`);
its expected counts are the model averaged over sub-samples of that path at most
:data:`PATH_SAMPLE_STEP` apart (the midpoint rule of the time integral at constant
speed). A reading with no path, or start == end, is a point. With a live time, the
exposure is the live time (the detector's own dead-time correction); else the dwell.

Fit: maximum likelihood by least squares (``scipy.optimize.least_squares``, trust-region
reflective with bounds). With exact positions the counts are Poisson and the residuals
are deviance residuals ``sign(n − λ) · sqrt(2 (n ln(n/λ) − (n − λ)))`` (their squared sum
is twice the negative log-likelihood up to a constant). Real positions carry the
localisation and arm errors, and close to a source a centimetre changes the reading by
tens of percent — far more than its Poisson noise — so by default each reading's
variance is the effective variance (Orear 1982, errors in both variables)
``V = λ + (σ_p |∇_p λ|)² + (σ_r λ)²`` and the residuals are ``(n − λ)/sqrt(V(θ))``.
Uncertainty: the inverse Fisher information ``(Σ ∇λ ∇λᵀ / V)⁻¹`` at the optimum,
propagated to the ``map`` position.

Model order: stepwise. Starting from background only, the next source is initialised at
the measured point's wall location whose best single-amplitude addition explains the
most weighted residual; all parameters are then refitted, and the source is kept only
if the BIC (``2 NLL + k ln N``) drops by more than ``bic_margin``. A backward pass then
removes any source that fewer than ``min_support`` readings see above 3σ of their noise
(an outlier, not a source), any source the data do not localise (1σ position radius
above ``max_position_sigma``) and any source whose removal costs less than ``bic_margin``.
On background-only data no source survives.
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

from amber.common.radiation import DEFAULT_SENSITIVITY_CPS_PER_USV_H, mean_inverse_square
from amber.common.registry import Registry
from amber.common.robot import MOUNTS
from amber.services.scan_mission.scan_points import Wall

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
        optical_depth: ``τ = μ · depth`` of its wall cover.
        position_sigma: 1σ of x, y, z, m (inverse Fisher information).
        dose_rate_1m_sigma: 1σ of ``dose_rate_1m``, µSv/h.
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

    @property
    def position_uncertainty(self) -> float:
        """Radius of the 1σ position error, sqrt(σx² + σy² + σz²), m."""
        return math.sqrt(sum(s * s for s in self.position_sigma))


@dataclass(frozen=True)
class Estimate:
    """Result of an estimation: sources, background and the fit statistics."""

    sources: list[EstimatedSource]
    background: float
    background_sigma: float
    nll: float
    bic: float
    bic_by_order: list[float] = field(default_factory=list)


class EstimatorConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Source estimator parameters.

    Attributes:
        sensitivity: Detector counts per second per µSv/h.
        detector_radius: Radius of the sensitive volume, m.
        attenuation_per_m: Wall material μ (1/m) if known, else ``None`` (τ fitted).
        position_sigma: 1σ error of a reading's position (localisation + arm), m; inflates
            each reading's variance by ``(σ_p |∇_p λ|)²``. 0 with ``relative_sigma`` 0 gives
            the plain Poisson likelihood.
        relative_sigma: Relative model error (detector calibration, build-up), 1.
        min_support: A source must raise at least this many readings by more than 3σ of
            their noise (one hot reading is an outlier or a position error, not a source
            at 5–10 cm spacing, where a real source lights up several neighbours).
        max_position_sigma: A source whose 1σ position radius exceeds this is dropped as
            not localised by the data, m.
        max_sources: Largest model order tried.
        bic_margin: Extra BIC drop a new source must bring (guards the look-elsewhere
            effect of picking the best of many start positions).
        initial_depth: Depth of new sources at initialisation, m.
        max_depth: Upper bound of a source's depth behind the face, m.
        max_height: Upper bound of a source's height, m.
    """

    sensitivity: float = DEFAULT_SENSITIVITY_CPS_PER_USV_H
    detector_radius: float = MOUNTS.detector_radius
    attenuation_per_m: float | None = None
    position_sigma: float = 0.02
    relative_sigma: float = 0.03
    min_support: int = 3
    max_position_sigma: float = 0.25
    max_sources: int = 6
    bic_margin: float = 10.0
    initial_depth: float = 0.03
    max_depth: float = 0.30
    max_height: float = 4.0


class SourceEstimator(Protocol):
    """Algorithm slot: readings and walls → estimated sources."""

    def estimate(self, readings: Readings, walls: Sequence[Wall]) -> Estimate:
        """Fit sources to ``readings`` on the given walls."""
        ...


class _Model:
    """Parameter vector layout and forward model for ``k`` sources.

    Per source: (u, z, depth, log D1m[, τ]); last: log background.
    """

    def __init__(
        self,
        readings: Readings,
        walls: dict[int, Wall],
        source_walls: list[int],
        config: EstimatorConfig,
    ) -> None:
        self.r = readings
        self.walls = walls
        self.source_walls = source_walls
        self.cfg = config
        self.free_tau = config.attenuation_per_m is None
        self.per = 5 if self.free_tau else 4
        self.exposure = model_exposure(readings, config)  # counts per µSv/h
        # A moving reading is the mean of the model over sub-samples of its path.
        self.points, self.owner, self.weight = readings.sample_points()
        self.moving = len(self.points) != len(readings.counts)

    def reduce(self, per_sample: FloatArray) -> FloatArray:
        """Weighted mean of a per-sample quantity over each reading's sub-samples."""
        if not self.moving:
            return per_sample
        return np.asarray(
            np.bincount(self.owner, weights=per_sample * self.weight, minlength=len(self.r)),
            dtype=np.float64,
        )

    @property
    def size(self) -> int:
        return self.per * len(self.source_walls) + 1

    def unpack(self, theta: FloatArray, k: int) -> tuple[float, float, float, float, float]:
        base = self.per * k
        u, z, depth, log_d = theta[base : base + 4]
        tau = theta[base + 4] if self.free_tau else (self.cfg.attenuation_per_m or 0.0) * depth
        return float(u), float(z), float(depth), float(math.exp(log_d)), float(tau)

    def source_xyz(self, wall: Wall, u: float, z: float, depth: float) -> FloatArray:
        xy = wall.point(u) - depth * wall.normal
        return np.array([xy[0], xy[1], z])

    def kernel(self, wall: Wall, u: float, z: float, depth: float, tau: float) -> FloatArray:
        """Dose rate per µSv/h-at-1m of a source at every reading, µSv/h (the mean over a
        moving reading's path)."""
        return self.reduce(self._sample_kernel(wall, u, z, depth, tau))

    def _sample_kernel(
        self, wall: Wall, u: float, z: float, depth: float, tau: float
    ) -> FloatArray:
        src = self.source_xyz(wall, u, z, depth)
        delta = self.points - src
        dist = np.linalg.norm(delta, axis=1)
        cos = np.abs(delta[:, :2] @ wall.normal) / np.maximum(dist, 1e-9)
        shield = np.exp(-tau / np.maximum(cos, 0.02))
        return np.asarray(
            mean_inverse_square(dist, self.cfg.detector_radius) * shield, dtype=np.float64
        )

    def rates(self, theta: FloatArray) -> FloatArray:
        dose = np.full(len(self.r.counts), math.exp(float(theta[-1])))
        for k, wall_id in enumerate(self.source_walls):
            u, z, depth, d1m, tau = self.unpack(theta, k)
            dose = dose + d1m * self.kernel(self.walls[wall_id], u, z, depth, tau)
        return np.asarray(dose * self.exposure, dtype=np.float64)

    def position_gradient(self, theta: FloatArray) -> FloatArray:
        """|∂λ/∂p| per reading, counts per m (inverse-square part; shielding varies slowly)."""
        total = np.zeros_like(self.points)
        for k, wall_id in enumerate(self.source_walls):
            wall = self.walls[wall_id]
            u, z, depth, d1m, tau = self.unpack(theta, k)
            delta = self.points - self.source_xyz(wall, u, z, depth)
            dist2 = np.maximum(np.sum(delta * delta, axis=1), 1e-6)
            contribution = d1m * self._sample_kernel(wall, u, z, depth, tau)
            # ∇(c/d²) = −2 c (p − x)/d²  for c ∝ 1/d².
            total -= (2.0 * contribution / dist2)[:, None] * delta
        # A moving reading moves rigidly with its path: its gradient is the path's mean.
        mean = np.stack([self.reduce(total[:, axis]) for axis in range(3)], axis=1)
        return np.asarray(np.linalg.norm(mean, axis=1) * self.exposure, dtype=np.float64)

    def rates_and_jacobian(self, theta: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Expected counts and their derivatives (N, size) w.r.t. ``theta``.

        The amplitude and background derivatives are exact; geometry ones are central
        differences of the one kernel they affect (a source's parameters touch only its
        own term, so this costs one kernel per parameter, not one full model).
        """
        n = len(self.r.counts)
        jac = np.zeros((n, self.size))
        background = math.exp(float(theta[-1]))
        dose = np.full(n, background)
        jac[:, -1] = background * self.exposure
        for k, wall_id in enumerate(self.source_walls):
            wall = self.walls[wall_id]
            u, z, depth, d1m, tau = self.unpack(theta, k)
            kernel = self.kernel(wall, u, z, depth, tau)
            dose = dose + d1m * kernel
            base = self.per * k
            jac[:, base + 3] = d1m * kernel * self.exposure
            geometry = [0, 1, 2, 4] if self.free_tau else [0, 1, 2]
            for j in geometry:
                h = 1e-6 if j != 2 else 1e-7
                up = [u, z, depth, tau]
                down = [u, z, depth, tau]
                up[min(j, 3)] += h
                down[min(j, 3)] -= h
                if j == 2 and not self.free_tau:
                    # τ follows the depth when μ is known.
                    mu = self.cfg.attenuation_per_m or 0.0
                    up[3], down[3] = mu * up[2], mu * down[2]
                if j == 2 and down[2] < 0.0:
                    down = [u, z, depth, tau]
                    step = h
                else:
                    step = 2 * h
                diff = self.kernel(wall, *up) - self.kernel(wall, *down)
                jac[:, base + j] = d1m * diff / step * self.exposure
        return np.asarray(dose * self.exposure, dtype=np.float64), jac

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        lo: list[float] = []
        hi: list[float] = []
        for wall_id in self.source_walls:
            length = self.walls[wall_id].length
            lo += [-0.3, 0.0, 0.0, math.log(1e-4)]
            hi += [length + 0.3, self.cfg.max_height, self.cfg.max_depth, math.log(1e5)]
            if self.free_tau:
                lo.append(0.0)
                hi.append(5.0)
        lo.append(math.log(1e-6))
        hi.append(math.log(1e4))
        return np.array(lo), np.array(hi)


def model_exposure(readings: Readings, config: EstimatorConfig) -> FloatArray:
    """Counts per µSv/h of each reading: its live time (or its dwell) × the sensitivity."""
    time = readings.live_time_s if readings.live_time_s is not None else readings.dwell_s
    return np.asarray(time * config.sensitivity, dtype=np.float64)


def _deviance_residuals(counts: FloatArray, mean: FloatArray) -> FloatArray:
    lam = np.maximum(mean, 1e-12)
    with np.errstate(divide="ignore", invalid="ignore"):
        term = np.where(counts > 0, counts * np.log(counts / lam), 0.0) - (counts - lam)
    return np.asarray(
        np.sign(counts - lam) * np.sqrt(np.maximum(2.0 * term, 0.0)), dtype=np.float64
    )


def _nll(counts: FloatArray, mean: FloatArray) -> float:
    """Poisson negative log-likelihood without the ``ln n!`` constant."""
    lam = np.maximum(mean, 1e-12)
    return float(np.sum(lam - counts * np.log(lam)))


@dataclass
class PoissonMLEstimator:
    """Greedy maximum-likelihood source estimator (see the module docstring).

    With ``position_sigma`` and ``relative_sigma`` zero the likelihood is exactly Poisson.
    Otherwise each reading's variance is inflated by the error its *position* carries
    (the "effective variance" of errors-in-variables fits): a reading 10 cm from a source
    changes by ~20 % per cm, far more than its Poisson noise, so localisation and arm
    errors of a centimetre or two would otherwise be explained by extra, false sources.
    The fit is then iteratively reweighted least squares with
    ``V = λ + (σ_p |∇_p λ|)² + (σ_r λ)²``.
    """

    config: EstimatorConfig = field(default_factory=EstimatorConfig)

    @property
    def _poisson(self) -> bool:
        return self.config.position_sigma == 0.0 and self.config.relative_sigma == 0.0

    def estimate(self, readings: Readings, walls: Sequence[Wall]) -> Estimate:
        """Fit 0..max_sources sources; keep the order with the best BIC."""
        counts = np.asarray(readings.counts, dtype=np.float64)
        n = len(counts)
        walls_by_id = {w.wall_id: w for w in walls}
        if n == 0:
            return Estimate([], 0.0, math.inf, 0.0, 0.0)
        log_n = math.log(n)
        exposure = np.maximum(model_exposure(readings, self.config), 1e-12)
        background0 = max(float(np.percentile(counts / exposure, 10)), 1e-4)
        model = _Model(readings, walls_by_id, [], self.config)
        theta = self._refit(model, np.array([math.log(background0)]), counts)
        objective = self._objective(model, theta, counts)
        best = (objective + model.size * log_n, model, theta, objective)
        history = [best[0]]
        candidates = self._candidates(readings, walls_by_id)
        for _ in range(self.config.max_sources):
            current_model, current_theta = best[1], best[2]
            start = self._best_addition(current_model, current_theta, counts, candidates)
            if start is None:
                break
            wall_id, u, z, log_d = start
            new_model = _Model(
                readings, walls_by_id, [*current_model.source_walls, wall_id], self.config
            )
            init = [u, z, self.config.initial_depth, log_d]
            if new_model.free_tau:
                init.append(0.3)
            theta_new = np.concatenate([current_theta[:-1], init, current_theta[-1:]])
            theta_new = self._refit(new_model, theta_new, counts)
            objective_new = self._objective(new_model, theta_new, counts)
            bic_new = objective_new + new_model.size * log_n
            history.append(bic_new)
            if bic_new < best[0] - self.config.bic_margin:
                best = (bic_new, new_model, theta_new, objective_new)
            else:
                break
        best = self._eliminate(best, counts, log_n)
        return self._result(best[1], best[2], counts, best[3] / 2.0, best[0], history)

    def _eliminate(
        self, best: tuple[float, _Model, FloatArray, float], counts: FloatArray, log_n: float
    ) -> tuple[float, _Model, FloatArray, float]:
        """Backward step: drop any source whose removal (after a refit) does not cost
        ``bic_margin`` — a source added early can become redundant once later ones
        explain its counts (e.g. half of a source split in two)."""
        while len(best[1].source_walls) > 0:
            model, theta = best[1], best[2]
            support = self._support(model, theta)
            weakest = int(np.argmin(support))
            if support[weakest] < self.config.min_support:
                # Seen above the noise by too few readings: an outlier, not a source.
                best = self._without(model, theta, weakest, counts, log_n)
                continue
            spread = self._position_sigmas(model, theta)
            vaguest = int(np.argmax(spread))
            if spread[vaguest] > self.config.max_position_sigma:
                # The data do not localise it (e.g. one row of heights leaves z free).
                best = self._without(model, theta, vaguest, counts, log_n)
                continue
            trials = []
            for k in range(len(model.source_walls)):
                trials.append(self._without(model, theta, k, counts, log_n))
            candidate = min(trials, key=lambda t: t[0])
            if candidate[0] < best[0] + self.config.bic_margin:
                best = candidate
            else:
                break
        return best

    def _without(
        self, model: _Model, theta: FloatArray, k: int, counts: FloatArray, log_n: float
    ) -> tuple[float, _Model, FloatArray, float]:
        """The model refitted without source ``k``: (BIC, model, θ, objective)."""
        walls = model.source_walls[:k] + model.source_walls[k + 1 :]
        reduced = _Model(model.r, model.walls, walls, self.config)
        keep = np.concatenate([theta[: model.per * k], theta[model.per * (k + 1) :]])
        keep = self._refit(reduced, keep, counts)
        objective = self._objective(reduced, keep, counts)
        return (objective + reduced.size * log_n, reduced, keep, objective)

    def _position_sigmas(self, model: _Model, theta: FloatArray) -> FloatArray:
        """Per source: the 1σ radius of its position (m) from the inverse Fisher information."""
        cov = self._covariance(model, theta)
        out = np.zeros(len(model.source_walls))
        for k in range(len(model.source_walls)):
            block = cov[model.per * k : model.per * k + 3, model.per * k : model.per * k + 3]
            out[k] = math.sqrt(max(float(np.trace(block)), 0.0))
        return out

    def _support(self, model: _Model, theta: FloatArray) -> FloatArray:
        """Per source: how many readings it raises by more than 3σ of their noise."""
        sigma = np.sqrt(self._variance(model, theta))
        out = np.zeros(len(model.source_walls))
        for k, wall_id in enumerate(model.source_walls):
            u, z, depth, d1m, tau = model.unpack(theta, k)
            contribution = (
                d1m * model.kernel(model.walls[wall_id], u, z, depth, tau) * model.exposure
            )
            out[k] = float(np.sum(contribution > 3.0 * sigma))
        return out

    # ------------------------------------------------------------ likelihood

    def _variance(self, model: _Model, theta: FloatArray) -> FloatArray:
        """Per-reading variance of the counts, counts²."""
        lam = np.maximum(model.rates(theta), 1e-9)
        if self._poisson:
            return lam
        gradient = model.position_gradient(theta)
        cfg = self.config
        return np.asarray(
            lam + (cfg.position_sigma * gradient) ** 2 + (cfg.relative_sigma * lam) ** 2,
            dtype=np.float64,
        )

    def _objective(self, model: _Model, theta: FloatArray, counts: FloatArray) -> float:
        """Twice the negative log-likelihood (up to a constant)."""
        if self._poisson:
            return 2.0 * _nll(counts, model.rates(theta))
        lam = model.rates(theta)
        variance = self._variance(model, theta)
        return float(np.sum((counts - lam) ** 2 / variance + np.log(variance)))

    def _candidates(
        self, readings: Readings, walls: dict[int, Wall]
    ) -> list[tuple[int, float, float]]:
        """Start positions: the wall point each measured point faces."""
        out = []
        for p, wall_id in zip(readings.positions, readings.wall_ids, strict=True):
            wall = walls.get(int(wall_id))
            out.append(
                (int(wall_id), wall.along(p), float(p[2])) if wall is not None else (-1, 0.0, 0.0)
            )
        return out

    def _best_addition(
        self,
        model: _Model,
        theta: FloatArray,
        counts: FloatArray,
        candidates: list[tuple[int, float, float]],
    ) -> tuple[int, float, float, float] | None:
        """Candidate whose optimal amplitude (others fixed) explains the most residual.

        Weighted least squares with the current model's variances: for kernel ``g`` and
        residual ``r``, the best amplitude is ``Σgr/V / Σg²/V`` and the gain
        ``(Σgr/V)² / Σg²/V``.
        """
        base = model.rates(theta)
        weights = 1.0 / self._variance(model, theta)
        residual = counts - base
        order = np.argsort(-residual * np.sqrt(weights))
        tau0 = (
            0.3
            if model.free_tau
            else (self.config.attenuation_per_m or 0.0) * self.config.initial_depth
        )
        best: tuple[float, int, float, float, float] | None = None
        for index in order[: min(60, len(order))]:
            wall_id, u, z = candidates[int(index)]
            if wall_id < 0:
                continue
            g = (
                model.kernel(model.walls[wall_id], u, z, self.config.initial_depth, tau0)
                * model.exposure
            )
            projection = float(np.sum(g * residual * weights))
            norm = float(np.sum(g * g * weights))
            if projection <= 0 or norm <= 0:
                continue
            gain = projection * projection / norm
            if best is None or gain > best[0]:
                best = (gain, wall_id, u, z, projection / norm)
        if best is None:
            return None
        return best[1], best[2], best[3], math.log(max(best[4], 1e-4))

    def _refit(self, model: _Model, theta: FloatArray, counts: FloatArray) -> FloatArray:
        """Refit every parameter from ``theta``.

        Poisson: least squares on deviance residuals (exact maximum likelihood). Otherwise
        Orear's effective-variance least squares, ``Σ (n − λ)² / V(θ)`` with ``V``
        re-evaluated at every step (a fixed-weight IRLS oscillates: the weights move with
        the sources).
        """
        lo, hi = model.bounds()
        x0 = np.clip(theta, lo + 1e-9, hi - 1e-9)
        if self._poisson:

            def residuals(x: FloatArray) -> FloatArray:
                return _deviance_residuals(counts, model.rates(x))

            def jacobian(x: FloatArray) -> FloatArray:
                lam, dlam = model.rates_and_jacobian(x)
                lam = np.maximum(lam, 1e-12)
                r = _deviance_residuals(counts, lam)
                # d r / d λ = (1 − n/λ) / r, whose limit at r → 0 is −1/sqrt(λ).
                small = np.abs(r) < 1e-8
                safe_r = np.where(small, 1.0, r)
                drdlam = np.where(small, -1.0 / np.sqrt(lam), (1.0 - counts / lam) / safe_r)
                return np.asarray(drdlam[:, None] * dlam, dtype=np.float64)

        else:

            def residuals(x: FloatArray) -> FloatArray:
                return np.asarray(
                    (counts - model.rates(x)) / np.sqrt(self._variance(model, x)), dtype=np.float64
                )

            def jacobian(x: FloatArray) -> FloatArray:
                # Gauss–Newton part only (∂V/∂θ dropped); the solver accepts steps on the
                # true residuals, so this only affects the step direction.
                _, dlam = model.rates_and_jacobian(x)
                return np.asarray(
                    -dlam / np.sqrt(self._variance(model, x))[:, None], dtype=np.float64
                )

        solution = optimize.least_squares(
            residuals,
            x0,
            jac=jacobian,  # type: ignore[arg-type]
            bounds=(lo, hi),
            method="trf",
            x_scale="jac",
            max_nfev=60 + 10 * model.size,
        )
        return np.asarray(solution.x, dtype=np.float64)

    def _result(
        self,
        model: _Model,
        theta: FloatArray,
        counts: FloatArray,
        nll: float,
        bic: float,
        history: list[float],
    ) -> Estimate:
        cov = self._covariance(model, theta)
        sources = []
        for k, wall_id in enumerate(model.source_walls):
            wall = model.walls[wall_id]
            u, z, depth, d1m, tau = model.unpack(theta, k)
            xyz = model.source_xyz(wall, u, z, depth)
            base = model.per * k
            # d(x,y,z)/d(u,z,depth): along-wall direction, up, minus the normal.
            jac = np.zeros((3, model.size))
            jac[:2, base] = wall.direction
            jac[2, base + 1] = 1.0
            jac[:2, base + 2] = -wall.normal
            pos_cov = jac @ cov @ jac.T
            sigma_xyz = tuple(float(math.sqrt(max(v, 0.0))) for v in np.diag(pos_cov))
            # D1m = exp(log D1m): σ_D ≈ D σ_logD.
            sigma_d = d1m * math.sqrt(max(float(cov[base + 3, base + 3]), 0.0))
            sources.append(
                EstimatedSource(
                    wall_id=wall_id,
                    position=(float(xyz[0]), float(xyz[1]), float(xyz[2])),
                    u=u,
                    z=z,
                    depth=depth,
                    dose_rate_1m=d1m,
                    optical_depth=tau,
                    position_sigma=(sigma_xyz[0], sigma_xyz[1], sigma_xyz[2]),
                    dose_rate_1m_sigma=sigma_d,
                )
            )
        background = math.exp(float(theta[-1]))
        sigma_b = background * math.sqrt(max(float(cov[-1, -1]), 0.0))
        return Estimate(sources, background, sigma_b, nll, bic, history)

    def _covariance(self, model: _Model, theta: FloatArray) -> FloatArray:
        """Inverse Fisher information ``(Σ ∇λ ∇λᵀ / V)⁻¹`` at the optimum."""
        _, grads = model.rates_and_jacobian(theta)
        variance = self._variance(model, theta)
        fisher = grads.T @ (grads / variance[:, None])
        try:
            return np.asarray(np.linalg.inv(fisher), dtype=np.float64)
        except np.linalg.LinAlgError:
            return np.asarray(np.linalg.pinv(fisher), dtype=np.float64)


#: Optional path keys of a measured row (a sweep's window); see :func:`readings_from_rows`.
PATH_KEYS = ("start_x", "start_y", "start_z", "end_x", "end_y", "end_z")


def readings_from_rows(rows: Sequence[Mapping[str, Any]]) -> Readings:
    """:class:`Readings` from measured store rows.

    Keys: ``x, y, z, counts, dwell_s, wall_id`` (a point reading); optionally the
    detector path of the window, ``start_x, start_y, start_z, end_x, end_y, end_z`` (m,
    ``map``; a row without them, or with any of them ``None``, is a point at x, y, z),
    and ``live_time_s`` (s; missing or ``None`` in any measured row: the dwell is the
    exposure of every row).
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


SOURCE_ESTIMATORS: Registry[SourceEstimator] = Registry("source estimator")
"""Source estimator slot: factories ``(EstimatorConfig) -> SourceEstimator``."""
SOURCE_ESTIMATORS.register("poisson_ml", PoissonMLEstimator)
