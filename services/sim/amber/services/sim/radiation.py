"""The sim's radiation physics: dose rate and detector counts of the world's sources.

Only the sim (and evaluation tools) use this module; the mission's source estimator has
a model of its own (``amber.services.scan_mission.estimate``) and never imports it, so
the estimator is not fitted to the physics that generated its data.

Two models, chosen per world (``[radiation] model``, :attr:`amber.common.world.World.radiation_model`):

**simple** (the narrow-beam point kernel; lengths m, dose rates µSv/h, frame ``map``):

* *Finite detector.* The detector's sensitive volume is a sphere of radius ``a``
  (:data:`amber.common.robot.MOUNTS.detector_radius`) centred on the ``detector`` frame.
  Its reading is the source's inverse-square field averaged over that volume. For a
  point source at distance ``d`` from the sphere centre the volume average of ``1/r²`` is
  (derivation: the shell theorem gives the mean of ``1/r²`` over a spherical shell of
  radius ``ρ`` as ``ln((d+ρ)/|d−ρ|) / (2ρd)``; averaging the shells over the ball with
  weight ``3ρ²/a³`` and integrating by parts gives)::

      <1/r²> = 3 / (2 a³ d) · [ a d + (a² − d²)/2 · ln((d + a) / |d − a|) ]

  It tends to ``1/d²`` far away, equals ``3/(2a²)`` at contact and ``3/a²`` with the
  source at the centre (Knoll, *Radiation Detection and Measurement*, 4th ed., §4).
* *Attenuation.* Beer–Lambert along the straight line from the source to the detector
  centre: ``exp(−μ ℓ)`` with ``ℓ`` the chord inside the union of the wall slabs
  (:mod:`amber.common.slabs`). No build-up (narrow beam).
* *Dose rate.* ``D = Σ_s D1m_s · <1/r²>_s · exp(−μ ℓ_s) + background``.
* *Counts.* ``N ~ Poisson(S · D · T)`` for dwell ``T`` and sensitivity ``S``.

**realistic** (the default) — what a real survey adds to that:

* *Build-up.* Photons scattered in the wall still reach the detector: the transmission
  is ``B(μℓ) exp(−μℓ)`` with the Berger form ``B(x) = 1 + C x exp(D x)`` at ``x`` mean
  free paths (M. J. Berger 1956; the form and its fitted coefficients per material and
  energy: ANSI/ANS-6.4.3-1991, Shultis & Faw, *Radiation Shielding*, 2000). The default
  ``C = 1, D = 0.08`` gives ``B ≈ 2`` at 1 mfp, the order of the tabulated exposure
  build-up of ordinary concrete near 0.66 MeV; they are parameters
  (:class:`RealisticPhysics`), not a claim of a datasheet value.
* *A cylindrical crystal.* The sensitive volume is a 2″ × 2″ cylinder (Ø 50.8 mm,
  50.8 mm long, the common NaI(Tl) size; Knoll §8) coaxial with the detector's +z,
  its ``1/r²`` average taken by Gauss quadrature (36 nodes).
* *Angular efficiency.* A source at ``θ`` from the detector axis is seen with relative
  efficiency ``1 − c (1 − cos θ)/2`` (the probe housing and electronics shade the back;
  ``c = 0.3`` is a plausible figure for a side-on probe, a parameter again).
* *Dead time.* The recorded rate of a non-paralysable detector is ``m = n/(1 + nτ)``
  (Knoll §4.VII) with ``τ`` the datasheet dead time (:data:`amber.common.detector.DETECTOR`).
* *Disc sources.* A source with a ``radius`` is a uniform disc parallel to its wall face,
  integrated by an area-weighted ring quadrature.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

from amber.common.detector import DETECTOR, counts_to_dose_rate
from amber.common.robot import MOUNTS
from amber.common.slabs import (
    WallSlab,
    path_length_in_slabs_scalar,
    path_lengths_in_slabs,
    wall_slabs,
)
from amber.common.world import World, wall_normal_at

FloatArray = NDArray[np.float64]

__all__ = [
    "PointSource",
    "RadiationField",
    "RealisticPhysics",
    "WallSlab",
    "angular_efficiency",
    "berger_buildup",
    "counts_to_dose_rate",
    "dose_rate",
    "dose_rate_at",
    "mean_inverse_square",
    "non_paralysable",
    "path_lengths_in_slabs",
    "sample_counts",
    "sources_of",
    "wall_slabs",
    "world_dose_rate",
]


@dataclass(frozen=True)
class PointSource:
    """An isotropic point source: ``position`` (m, ``map``) and ``dose_rate_1m`` (µSv/h at 1 m)."""

    position: tuple[float, float, float]
    dose_rate_1m: float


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
    sensitivity_cps_per_usv_h: float = DETECTOR.sensitivity_cps_per_usv_h,
) -> int:
    """Detector counts over ``dwell_s`` s: ``Poisson(sensitivity · rate · dwell)``."""
    mean = max(0.0, sensitivity_cps_per_usv_h * rate_usv_h * dwell_s)
    return int(rng.poisson(mean))


# --------------------------------------------------------------------------- realistic


class RealisticPhysics(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of the sim's realistic detector physics (module docstring).

    Attributes:
        buildup_c: Berger build-up coefficient ``C`` of the wall material, 1.
        buildup_d: Berger build-up coefficient ``D`` of the wall material, 1.
        angular_contrast: Front-to-back loss of the detector's efficiency, 1: a source
            at ``θ`` from the detector's +z axis is seen with efficiency
            ``1 − contrast · (1 − cos θ) / 2`` (1 on axis, ``1 − contrast`` from behind).
        dead_time_s: Non-paralysable dead time per recorded count, s.
        crystal_radius: Radius of the cylindrical crystal, m (coaxial with +z).
        crystal_half_length: Half its length along +z, m.
        disc_rings: Rings of a disc source's quadrature (ring ``k`` has ``6k`` points).
    """

    buildup_c: float = 1.0
    buildup_d: float = 0.08
    angular_contrast: float = 0.3
    dead_time_s: float = DETECTOR.dead_time_s
    crystal_radius: float = 0.0254
    crystal_half_length: float = 0.0254
    disc_rings: int = 3


def berger_buildup(mfp: ArrayLike, c: float, d: float) -> FloatArray:
    """Berger build-up factor ``B = 1 + C x exp(D x)`` at ``x`` mean free paths, 1."""
    x = np.asarray(mfp, dtype=np.float64)
    return np.asarray(1.0 + c * x * np.exp(d * x), dtype=np.float64)


def angular_efficiency(cos_theta: ArrayLike, contrast: float) -> FloatArray:
    """Relative efficiency for a source at ``θ`` from the detector axis, 1 (1 on axis)."""
    c = np.clip(np.asarray(cos_theta, dtype=np.float64), -1.0, 1.0)
    return np.asarray(1.0 - contrast * (1.0 - c) / 2.0, dtype=np.float64)


def non_paralysable(true_cps: ArrayLike, dead_time_s: float) -> FloatArray:
    """Recorded count rate of a non-paralysable detector, ``m = n / (1 + n τ)``, cps
    (Knoll, *Radiation Detection and Measurement*, 4th ed., §4.VII)."""
    n = np.asarray(true_cps, dtype=np.float64)
    return np.asarray(n / (1.0 + n * dead_time_s), dtype=np.float64)


@lru_cache(maxsize=8)
def crystal_nodes(radius: float, half_length: float) -> tuple[FloatArray, FloatArray]:
    """Quadrature nodes (K, 3) in the detector frame and weights (K,) over a cylinder
    (axis +z): Gauss–Legendre in z (3 nodes) and in ``ρ²`` (2 nodes, so the area weight
    ``ρ dρ`` is exact), 6 azimuths; the weights sum to 1."""
    gz, wz = np.polynomial.legendre.leggauss(3)
    gr, wr = np.polynomial.legendre.leggauss(2)
    rho = radius * np.sqrt((gr + 1.0) / 2.0)
    nodes, weights = [], []
    for z, w_z in zip(gz * half_length, wz / 2.0, strict=True):
        for r, w_r in zip(rho, wr / 2.0, strict=True):
            for j in range(6):
                phi = 2.0 * math.pi * (j + 0.5) / 6.0
                nodes.append((r * math.cos(phi), r * math.sin(phi), z))
                weights.append(w_z * w_r / 6.0)
    return np.array(nodes), np.array(weights)


def disc_points(
    centre: Sequence[float], normal: Sequence[float], radius: float, rings: int
) -> tuple[FloatArray, FloatArray]:
    """Quadrature of a uniform disc of ``radius`` m in the vertical plane across the
    horizontal ``normal``: points (K, 3) and area weights (K,) summing to 1. A centre
    disc of radius ``R/(2 rings)`` and ``rings`` annuli of equal width, ring ``k`` with
    ``6k`` points at its area-centroid radius. Radius 0: the centre alone."""
    c = np.asarray(centre, dtype=np.float64).reshape(3)
    if radius <= 0.0 or rings < 1:
        return c.reshape(1, 3), np.ones(1)
    n = np.array([normal[0], normal[1], 0.0], dtype=np.float64)
    n /= np.linalg.norm(n)
    along = np.array([-n[1], n[0], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    inner = radius / (2 * rings)
    edges = np.concatenate([[inner], np.linspace(inner, radius, rings + 1)[1:]])
    points = [c]
    weights = [inner**2 / radius**2]
    lower = inner
    for k in range(1, rings + 1):
        upper = float(edges[k])
        r = math.sqrt((lower * lower + upper * upper) / 2.0)
        share = (upper * upper - lower * lower) / radius**2
        count = 6 * k
        for j in range(count):
            a = 2.0 * math.pi * (j + 0.5 * (k % 2)) / count
            points.append(c + r * (math.cos(a) * along + math.sin(a) * up))
            weights.append(share / count)
        lower = upper
    return np.array(points), np.array(weights)


RadiationModelName = Literal["simple", "realistic"]


class RadiationField:
    """The world's sources through its walls, as the detector records them.

    ``model`` ``"simple"`` is the narrow-beam model of :func:`dose_rate` (Poisson counts
    of ``S · dose rate``); ``"realistic"`` (the default of a world) adds the Berger
    build-up in the walls, a cylindrical crystal, the detector's angular efficiency, a
    non-paralysable dead time and disc sources (module docstring).

    Args:
        world: The world (sources, walls, background, ``radiation_model``).
        physics: Realistic-model parameters.
        sensitivity: Counts per second per µSv/h on the detector axis.
        detector_radius: Radius of the simple model's spherical detector, m.
        model: Overrides the world's ``radiation_model``.
    """

    def __init__(
        self,
        world: World,
        *,
        physics: RealisticPhysics | None = None,
        sensitivity: float = DETECTOR.sensitivity_cps_per_usv_h,
        detector_radius: float = MOUNTS.detector_radius,
        model: RadiationModelName | None = None,
    ) -> None:
        self.world = world
        self.model: RadiationModelName = model or world.radiation_model
        self.physics = physics or RealisticPhysics()
        self.sensitivity = sensitivity
        self.detector_radius = detector_radius
        self.mu = world.room.attenuation_per_m
        self.background = world.background
        self.slabs = tuple(wall_slabs(world.room))
        self.sources = sources_of(world)
        points, strengths = [], []
        for source, point in zip(world.sources, world.source_points(), strict=True):
            normal = wall_normal_at(world.room, source.position[:2])
            radius = source.radius if self.model == "realistic" else 0.0
            quad, weights = disc_points(point, normal, radius, self.physics.disc_rings)
            points.append(quad)
            strengths.append(source.dose_rate_1m * weights)
        self._points = np.concatenate(points) if points else np.zeros((0, 3))
        self._strengths = np.concatenate(strengths) if strengths else np.zeros(0)

    def dose_rate(self, points: ArrayLike) -> FloatArray:
        """Ambient dose rate at ``points`` ((N, 3), m, ``map``), µSv/h: point detector, the
        realistic model's build-up and disc sources included (evaluation and tests)."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if self.model == "simple":
            return dose_rate(
                p,
                self.sources,
                slabs=self.slabs,
                attenuation_per_m=self.mu,
                background=self.background,
            )
        geometric, transmission, _ = self._pairs(p, None)
        return np.asarray(
            self.background + (geometric * transmission) @ self._strengths, dtype=np.float64
        )

    def _pairs(
        self, p: FloatArray, axes: FloatArray | None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Per (detector, source point): mean 1/r² (1/m²), transmission with build-up and
        angular efficiency (1 where ``axes`` is None). Shapes (N, K)."""
        n, k = len(p), len(self._points)
        starts = np.repeat(p, k, axis=0)
        ends = np.tile(self._points, (n, 1))
        mfp = self.mu * path_lengths_in_slabs(starts, ends, self.slabs) if self.mu > 0 else 0.0
        phys = self.physics
        transmission = np.exp(-mfp) * berger_buildup(mfp, phys.buildup_c, phys.buildup_d)
        transmission = np.broadcast_to(transmission, (n * k,)).reshape(n, k)
        toward = self._points[None, :, :] - p[:, None, :]  # (N, K, 3)
        distance = np.maximum(np.linalg.norm(toward, axis=2), 1e-9)
        if axes is None:
            geometric = 1.0 / np.square(distance)
            return geometric, transmission, np.ones((n, k))
        cos = np.einsum("nkj,nj->nk", toward, axes) / distance
        efficiency = angular_efficiency(cos, phys.angular_contrast)
        nodes, weights = crystal_nodes(phys.crystal_radius, phys.crystal_half_length)
        frames = _frames(axes)  # (N, 3, 3): columns x, y, z of each detector
        offsets = np.einsum("nij,qj->nqi", frames, nodes)  # (N, Q, 3)
        rel = toward[:, :, None, :] - offsets[:, None, :, :]  # (N, K, Q, 3)
        geometric = np.einsum("nkq,q->nk", 1.0 / np.sum(rel * rel, axis=3), weights)
        return geometric, transmission, efficiency

    def count_rate(self, points: ArrayLike, axes: ArrayLike) -> FloatArray:
        """Recorded count rate (cps) of detectors at ``points`` ((N, 3), m) whose +z axes
        are ``axes`` ((N, 3) unit, ``map``)."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if self.model == "simple":
            return np.asarray(
                self.sensitivity
                * dose_rate(
                    p,
                    self.sources,
                    slabs=self.slabs,
                    attenuation_per_m=self.mu,
                    background=self.background,
                    detector_radius=self.detector_radius,
                ),
                dtype=np.float64,
            )
        z = np.atleast_2d(np.asarray(axes, dtype=np.float64))
        z = z / np.linalg.norm(z, axis=1, keepdims=True)
        geometric, transmission, efficiency = self._pairs(p, z)
        # Calibrated on the axis; an isotropic background sees the mean efficiency.
        mean_efficiency = 1.0 - self.physics.angular_contrast / 2.0
        dose = (
            self.background * mean_efficiency
            + (geometric * transmission * efficiency) @ self._strengths
        )
        return non_paralysable(self.sensitivity * dose, self.physics.dead_time_s)

    def sample(self, mean_cps: float, dwell_s: float, rng: np.random.Generator) -> int:
        """Recorded counts over ``dwell_s`` at a mean recorded rate ``mean_cps``: Poisson
        (the dead time's sub-Poisson narrowing of the variance is not modelled)."""
        return int(rng.poisson(max(0.0, mean_cps * dwell_s)))


def _frames(axes: FloatArray) -> FloatArray:
    """Orthonormal frames (N, 3, 3) whose third column is ``axes`` (the roll about the
    axis does not matter: the crystal is a cylinder about it)."""
    z = axes
    helper = np.where(np.abs(z[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0, 0]]))
    x = np.cross(helper, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=2)
