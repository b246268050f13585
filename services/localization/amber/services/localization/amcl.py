"""Adaptive Monte Carlo localisation (AMCL) on an occupancy map, plus scan refinement.

The filter (all numpy-vectorised over particles and beams):

* **Motion**: the odometry motion model with α1–α4 (:mod:`.motion`; Probabilistic
  Robotics, Thrun et al. 2005, table 5.6) applied to the ``odom`` increment since the
  last update, plus a small Gaussian roughening (Gordon et al. 1993) on every update.
  The roughening is what lets the filter keep correcting while the base stands still:
  with zero odometry the model adds no noise, so repeated resampling would collapse the
  cloud onto a few (possibly wrong) particles; the seed's filter updated only on motion
  and drifted to ±8° at stations instead.
* **Sensor**: the likelihood field (:mod:`.likelihood`) over ``beams`` beams subsampled
  evenly from the valid returns. Every scan is used, moving or not.
* **Resampling**: only when the effective sample size ``1/Σw²`` drops below
  ``resample_ess_fraction`` × N (Liu 1996), by low-variance (systematic) resampling whose
  size is chosen by **KLD-sampling** (Fox 2003): the smallest n with
  ``n ≥ (k−1)/(2ε) · (1 − 2/(9(k−1)) + √(2/(9(k−1))) z₁₋δ)³`` where k is the number of
  histogram bins occupied by the first n samples, bounded by ``min_particles`` and
  ``max_particles``.
* **Recovery** (off by default): augmented MCL (Probabilistic Robotics table 8.3): short-
  and long-term averages ``w_fast``, ``w_slow`` of the measurement likelihood; when
  resampling, each sample is replaced by a pose drawn uniformly over free space with
  probability ``max(0, 1 − w_fast/w_slow)``. The average likelihood is the per-beam
  geometric mean ``exp(log p(z|x)/B)`` so it does not depend on the number of beams.
  It is off (``alpha_slow = alpha_fast = 0``, as in ROS and Nav2 AMCL) because it cannot
  tell a lost filter from a scan that is partly occluded: the arm reaching through the
  scan plane at a station lowers the likelihood of every particle alike, injection
  spreads the cloud, and a uniform particle refined into a look-alike place wins (a
  4.95 m, 145° jump at one l_room station; multi-metre jumps in 6 of 8 seeds with 20–60 %
  of the beams occluded in the unit test, none with it off). A lost robot is re-localised
  by a global-localisation request (``localization/srv/set_pose`` with ``global``).
* **Global localisation / recovery**: while the cloud is spread out (position std dev >
  ``anneal_spread``), the ``mode_seeking`` most likely particles are moved to their local
  optimum by batched Gauss–Newton on the distance field (:meth:`Amcl._seek_modes`) and the
  likelihood is tempered to keep the ESS at ``anneal_ess_fraction`` × N
  (:meth:`Amcl._temperature`): from a uniform prior the peaked likelihood would otherwise
  lock onto whichever mode a random particle happened to fit best.
* **Estimate**: the weighted mean and covariance of the dominant cluster (the histogram
  bin with most weight and the particles around it), so a multi-modal cloud during global
  localisation reports its best hypothesis instead of a meaningless average.
* **Refinement**: Gauss–Newton alignment of the full scan to the distance field with the
  cluster estimate as prior (:mod:`.refine`, which explains the choice). The published
  pose is the refined one when the refinement passes its checks, else the cluster mean.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np
from numpy.typing import NDArray
from scipy.stats import norm

from amber.common.geometry import SE2, wrap_angle
from amber.common.occupancy import OccupancyMap
from amber.common.params import require
from amber.services.localization.errors import InvalidPoseError, NotLocalizedError
from amber.services.localization.likelihood import LikelihoodField, LikelihoodParams
from amber.services.localization.motion import OdometryDelta, OdometryMotionModel
from amber.services.localization.refine import RefineParams, RefineResult, refine_pose, refine_poses

FloatArray = NDArray[np.float64]


class AmclConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Filter parameters (m, rad, counts).

    Attributes:
        min_particles, max_particles: KLD-sampling bounds on the particle count.
        initial_particles: Particles drawn around an initial pose.
        global_particles: Particles drawn uniformly for global localisation.
        kld_err: KLD bound ε between the sample and true posterior.
        kld_delta: Probability 1 − δ that the bound holds (δ here).
        bin_xy, bin_yaw: KLD histogram bin size (m, rad).
        beams: Lidar beams per update (evenly subsampled).
        resample_ess_fraction: Resample when ESS < this × N.
        alpha_slow, alpha_fast: Averaging rates (per update) of augmented MCL's likelihood
            (0 < slow ≪ fast; random particles are injected when fast falls below slow);
            0 and 0 disable the injection (the default: see the module docstring; 0.001
            and 0.1 are Probabilistic Robotics' and ROS AMCL's suggested values).
        anneal_spread: Cloud spread (m) above which the likelihood is tempered
            (see :meth:`Amcl._temperature`).
        mode_seeking: Particles moved to their local optimum per update while the
            cloud is spread (see :meth:`Amcl._seek_modes`); 0 disables.
        anneal_ess_fraction: Effective sample size kept by tempering, fraction of N.
        jitter_xy, jitter_yaw: Roughening std dev added on every update (m, rad).
        likelihood: The likelihood-field sensor model.
        motion: The odometry motion model (Thrun et al., Probabilistic Robotics, §5.4).
        refine: Gauss–Newton refinement settings; None disables it.
        refine_points: Scan points used by the refinement (evenly subsampled).
        covariance_floor_xy, covariance_floor_yaw: Std dev floor of the published
            covariance (m, rad): the Gauss–Newton information treats beams as
            independent, which the map's 5 cm cells make optimistic.
    """

    min_particles: int = 300
    max_particles: int = 3000
    initial_particles: int = 1000
    global_particles: int = 6000
    kld_err: float = 0.02
    kld_delta: float = 0.01
    bin_xy: float = 0.25
    bin_yaw: float = math.radians(10.0)
    beams: int = 60
    resample_ess_fraction: float = 0.5
    alpha_slow: float = 0.0
    alpha_fast: float = 0.0
    anneal_spread: float = 0.25
    mode_seeking: int = 200
    anneal_ess_fraction: float = 0.3
    jitter_xy: float = 0.004
    jitter_yaw: float = 0.002
    likelihood: LikelihoodParams = msgspec.field(default_factory=LikelihoodParams)
    motion: OdometryMotionModel = msgspec.field(default_factory=OdometryMotionModel)
    refine: RefineParams | None = msgspec.field(default_factory=RefineParams)
    refine_points: int = 360
    covariance_floor_xy: float = 0.005
    covariance_floor_yaw: float = 0.002

    def __post_init__(self) -> None:
        require(self.min_particles >= 1, "min_particles", "must be >= 1")
        require(
            self.max_particles >= self.min_particles, "max_particles", "must be >= min_particles"
        )
        require(self.initial_particles >= 1, "initial_particles", "must be >= 1")
        require(self.global_particles >= 1, "global_particles", "must be >= 1")
        require(0 < self.kld_err < 1, "kld_err", "must be in (0, 1)")
        require(0 < self.kld_delta < 1, "kld_delta", "must be in (0, 1)")
        require(self.bin_xy > 0 and self.bin_yaw > 0, "bin_xy", "and bin_yaw must be > 0")
        require(self.beams >= 1, "beams", "must be >= 1")
        require(0 < self.resample_ess_fraction <= 1, "resample_ess_fraction", "must be in (0, 1]")
        require(
            0 <= self.alpha_slow <= self.alpha_fast <= 1,
            "alpha_slow",
            "must satisfy 0 <= alpha_slow <= alpha_fast <= 1",
        )
        require(0 < self.anneal_ess_fraction <= 1, "anneal_ess_fraction", "must be in (0, 1]")
        require(self.mode_seeking >= 0, "mode_seeking", "must be >= 0")
        require(
            self.jitter_xy >= 0 and self.jitter_yaw >= 0, "jitter_xy", "and jitter_yaw must be >= 0"
        )
        require(self.refine_points >= 3, "refine_points", "must be >= 3")


@dataclass(frozen=True)
class ScanData:
    """A planar scan reduced to what the filter needs.

    Attributes:
        ranges: (B,) ranges, m (inf/NaN or outside [range_min, range_max) = no return).
        angles: (B,) beam angles in the sensor frame, rad.
        range_min, range_max: Sensor limits, m.
    """

    ranges: FloatArray
    angles: FloatArray
    range_min: float
    range_max: float

    @classmethod
    def from_laser_scan(
        cls,
        angle_min: float,
        angle_increment: float,
        ranges: list[float],
        range_min: float,
        range_max: float,
    ) -> ScanData:
        """From ``sensor_msgs/LaserScan`` fields."""
        r = np.asarray(ranges, dtype=np.float64)
        angles = angle_min + angle_increment * np.arange(len(r), dtype=np.float64)
        return cls(r, np.asarray(angles, dtype=np.float64), range_min, range_max)

    def valid(self) -> NDArray[np.bool_]:
        """Beams with a return inside the sensor's limits."""
        r = self.ranges
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r > self.range_min) & (r < self.range_max)


@dataclass(frozen=True)
class Estimate:
    """A localisation result.

    Attributes:
        pose: Base pose in ``map``.
        covariance: 3×3 covariance of (x, y, yaw).
        refined: Whether the scan refinement was applied.
        particles: Number of particles after the update.
        ess: Effective sample size after the update.
        cluster_pose: The particle filter's own (cluster-mean) estimate.
    """

    pose: SE2
    covariance: FloatArray
    refined: bool
    particles: int
    ess: float
    cluster_pose: SE2

    def covariance6(self) -> list[float]:
        """Row-major 6×6 covariance over (x, y, z, roll, pitch, yaw) for ROS messages."""
        out = np.zeros((6, 6))
        idx = [0, 1, 5]
        for i in range(3):
            for j in range(3):
                out[idx[i], idx[j]] = self.covariance[i, j]
        return [float(v) for v in out.ravel()]


def kld_sample_count(k: NDArray[np.int64] | int, err: float, z: float) -> NDArray[np.float64]:
    """Fox's KLD bound on the number of samples for ``k`` occupied bins (Wilson–Hilferty)."""
    k_arr = np.maximum(np.asarray(k, dtype=np.float64) - 1.0, 1.0)
    a = 2.0 / (9.0 * k_arr)
    return np.asarray(k_arr / (2.0 * err) * (1.0 - a + np.sqrt(a) * z) ** 3, dtype=np.float64)


class Amcl:
    """The particle filter. Not thread-safe: call from one thread.

    Args:
        grid: The map.
        config: Parameters.
        sensor_pose: Lidar pose (x, y, yaw) in ``base_link``.
        range_max: Lidar range limit, m (for the uniform term of the sensor model).
        seed: RNG seed (fixed seeds make runs reproducible).
    """

    def __init__(
        self,
        grid: OccupancyMap,
        config: AmclConfig | None = None,
        *,
        sensor_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        range_max: float = 10.0,
        seed: int | None = 0,
    ) -> None:
        self.grid = grid
        self.config = config or AmclConfig()
        self.sensor_pose = sensor_pose
        self.rng = np.random.default_rng(seed)
        self.model = LikelihoodField(grid, self.config.likelihood, range_max)
        self._free_cells = np.flatnonzero(grid.free().ravel())
        if len(self._free_cells) == 0:
            raise InvalidPoseError("the map has no free cells to localise in")
        self._kld_z = float(norm.ppf(1.0 - self.config.kld_delta))
        self.particles = np.zeros((0, 3))
        self.weights = np.zeros(0)
        self.w_slow = 0.0
        self.w_fast = 0.0
        self._last_odom: SE2 | None = None
        self.last_estimate: Estimate | None = None
        self.updates = 0
        self.resamples = 0
        self.temperature = 1.0

    # ---- initialisation -------------------------------------------------------------

    @property
    def initialized(self) -> bool:
        """True once a pose or global localisation has been set."""
        return len(self.particles) > 0

    def set_pose(self, pose: SE2, covariance: FloatArray) -> None:
        """Draw ``initial_particles`` from N(pose, covariance) (3×3 over x, y, yaw).

        Raises:
            InvalidPoseError: covariance not symmetric positive semi-definite, or the pose
                is off the map.
        """
        cov = np.asarray(covariance, dtype=np.float64)
        if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
            raise InvalidPoseError("covariance must be a finite 3x3 matrix over (x, y, yaw)")
        if not np.allclose(cov, cov.T, atol=1e-9):
            raise InvalidPoseError("covariance must be symmetric")
        eigenvalues = np.linalg.eigvalsh(cov)
        if eigenvalues.min() < -1e-12:
            raise InvalidPoseError(
                f"covariance must be positive semi-definite (eigenvalue {eigenvalues.min():.3g})"
            )
        if not (math.isfinite(pose.x) and math.isfinite(pose.y) and math.isfinite(pose.yaw)):
            raise InvalidPoseError("pose must be finite")
        cell = self.grid.world_to_grid(np.array([[pose.x, pose.y]]))[0]
        if not (0 <= cell[0] < self.grid.width and 0 <= cell[1] < self.grid.height):
            raise InvalidPoseError(f"pose ({pose.x:.2f}, {pose.y:.2f}) is outside the map")
        n = self.config.initial_particles
        # Cholesky of a PSD matrix via eigh (works for singular covariances too).
        root = (
            np.linalg.cholesky(cov + 1e-12 * np.eye(3)) if eigenvalues.min() > 0 else _psd_root(cov)
        )
        noise = self.rng.standard_normal((n, 3)) @ root.T
        self.particles = np.array([pose.x, pose.y, pose.yaw]) + noise
        self.particles[:, 2] = _wrap(self.particles[:, 2])
        self.weights = np.full(n, 1.0 / n)
        self._reset_averages()
        self.last_estimate = None

    def set_global(self) -> None:
        """Global localisation: ``global_particles`` uniform over the free cells."""
        n = self.config.global_particles
        self.particles = self._uniform_poses(n)
        self.weights = np.full(n, 1.0 / n)
        self._reset_averages()
        self.last_estimate = None

    def _reset_averages(self) -> None:
        self.w_slow = 0.0
        self.w_fast = 0.0

    def _uniform_poses(self, n: int) -> FloatArray:
        cells = self.rng.choice(self._free_cells, size=n)
        rows, cols = np.divmod(cells, self.grid.width)
        grid_xy = np.column_stack([cols + self.rng.random(n), rows + self.rng.random(n)])
        xy = self.grid.grid_to_world(grid_xy)
        yaw = _wrap(self.rng.uniform(-math.pi, math.pi, n) + 0.0)
        return np.column_stack([xy, yaw])

    # ---- update ---------------------------------------------------------------------

    def predict(self, odom: SE2) -> None:
        """Apply the odometry increment since the previous call, plus roughening."""
        if self._last_odom is None:
            self._last_odom = odom
            return
        delta = OdometryDelta.between(self._last_odom, odom)
        self._last_odom = odom
        if not self.initialized:
            return
        cfg = self.config
        self.particles = cfg.motion.sample(self.particles, delta, self.rng)
        n = len(self.particles)
        self.particles[:, 0:2] += self.rng.normal(0.0, cfg.jitter_xy, (n, 2))
        self.particles[:, 2] = _wrap(self.particles[:, 2] + self.rng.normal(0.0, cfg.jitter_yaw, n))

    def reset_odometry(self) -> None:
        """Forget the last odometry pose (e.g. after the sim was reset)."""
        self._last_odom = None

    def _beams(self, scan: ScanData, count: int) -> tuple[FloatArray, FloatArray]:
        valid = np.flatnonzero(scan.valid())
        if len(valid) > count:
            pick = np.round(np.linspace(0, len(valid) - 1, count)).astype(np.int64)
            valid = valid[pick]
        return scan.ranges[valid], scan.angles[valid]

    def correct(self, scan: ScanData) -> None:
        """Weight particles by the scan; resample (KLD, with random injection) on low ESS."""
        if not self.initialized:
            raise NotLocalizedError("no initial pose: call set_pose or set_global first")
        ranges, angles = self._beams(scan, self.config.beams)
        self.updates += 1
        if len(ranges) == 0:
            return
        cfg = self.config
        loglik = self.model.log_likelihood(self.particles, self.sensor_pose, ranges, angles)
        if cfg.mode_seeking > 0 and self._spread() > cfg.anneal_spread:
            loglik = self._seek_modes(loglik, ranges, angles)
        per_beam = np.exp(loglik / len(ranges))
        w_avg = float(np.dot(self.weights, per_beam))
        if self.w_slow == 0.0:
            self.w_slow = self.w_fast = w_avg
        else:
            self.w_slow += cfg.alpha_slow * (w_avg - self.w_slow)
            self.w_fast += cfg.alpha_fast * (w_avg - self.w_fast)
        prior = np.log(np.maximum(self.weights, 1e-300))
        self.temperature = self._temperature(prior, loglik)
        self.weights = _normalised(prior + loglik / self.temperature)
        ess = 1.0 / float(np.sum(self.weights**2))
        if ess < cfg.resample_ess_fraction * len(self.weights):
            self._resample()

    def _spread(self) -> float:
        """Weighted position std dev of the whole cloud, m."""
        w = self.weights
        mx = float(np.dot(w, self.particles[:, 0]))
        my = float(np.dot(w, self.particles[:, 1]))
        return math.sqrt(
            float(np.dot(w, (self.particles[:, 0] - mx) ** 2 + (self.particles[:, 1] - my) ** 2))
        )

    def _seek_modes(self, loglik: FloatArray, ranges: FloatArray, angles: FloatArray) -> FloatArray:
        """Move the ``mode_seeking`` most likely particles to their local optimum
        (:func:`~.refine.refine_poses`) and rescore them; only while the cloud is spread.

        This is a scan-matched proposal in the spirit of GMapping's improved proposal
        (Grisetti et al. 2007): from a uniform prior almost no particle lies within the
        few centimetres of the true pose that a peaked likelihood demands, so without it
        the filter picks whichever mode a random particle happened to fit best.
        """
        k = min(self.config.mode_seeking, len(loglik))
        best = np.argpartition(-loglik, k - 1)[:k]
        sx, sy, syaw = self.sensor_pose
        points = np.column_stack(
            [sx + ranges * np.cos(angles + syaw), sy + ranges * np.sin(angles + syaw)]
        )
        moved = refine_poses(self.model.field, self.particles[best], points)
        self.particles[best] = moved
        out = loglik.copy()
        out[best] = self.model.log_likelihood(moved, self.sensor_pose, ranges, angles)
        return out

    def _temperature(self, prior: FloatArray, loglik: FloatArray) -> float:
        """Likelihood tempering (annealing) while the cloud is spread out.

        The end-point model treats the beams as independent, which makes the posterior
        very peaked: right for tracking, but from a uniform prior the first scan would keep
        only the few particles that happen to lie closest to *some* mode — in a near-
        symmetric room often a mirror image of the true pose — and resampling would wipe
        out the rest. While the weighted position spread of the cloud exceeds
        ``anneal_spread``, the likelihood is raised to the power 1/T with the smallest
        T ≥ 1 that keeps the effective sample size at ``anneal_ess_fraction`` × N
        (adaptive tempering as in annealed / SMC samplers; found by bisection on log T).
        Every mode then keeps particles until motion and the asymmetric parts of the map
        (obstacles) have decided between them over several scans. A tight cloud is
        weighted with T = 1, the model as is.
        """
        cfg = self.config
        w = self.weights
        if self._spread() <= cfg.anneal_spread:
            return 1.0
        target = cfg.anneal_ess_fraction * len(w)

        def ess_at(temperature: float) -> float:
            weights = _normalised(prior + loglik / temperature)
            return 1.0 / float(np.sum(weights**2))

        if ess_at(1.0) >= target:
            return 1.0
        low, high = 0.0, math.log(1e6)
        for _ in range(20):
            mid = 0.5 * (low + high)
            if ess_at(math.exp(mid)) >= target:
                high = mid
            else:
                low = mid
        return math.exp(high)

    def _resample(self) -> None:
        cfg = self.config
        m = cfg.max_particles
        # Systematic (low-variance) draw of the maximum size, then shuffled so that any
        # prefix is a fair sample for the KLD stopping rule.
        positions = (self.rng.random() + np.arange(m)) / m
        cumulative = np.cumsum(self.weights)
        cumulative[-1] = 1.0
        index = np.searchsorted(cumulative, positions)
        self.rng.shuffle(index)
        candidates = self.particles[index].copy()
        p_inject = max(0.0, 1.0 - self.w_fast / self.w_slow) if self.w_slow > 0 else 0.0
        if p_inject > 0:
            inject = self.rng.random(m) < p_inject
            count = int(inject.sum())
            if count:
                candidates[inject] = self._uniform_poses(count)
        keys = self._bin_keys(candidates)
        _, first = np.unique(keys, return_index=True)
        is_first = np.zeros(m, dtype=np.int64)
        is_first[first] = 1
        bins_so_far = np.cumsum(is_first)
        needed = np.maximum(
            kld_sample_count(bins_so_far, cfg.kld_err, self._kld_z), cfg.min_particles
        )
        enough = np.flatnonzero(np.arange(1, m + 1) >= needed)
        n = int(enough[0]) + 1 if len(enough) else m
        self.particles = candidates[:n]
        self.weights = np.full(n, 1.0 / n)
        self.resamples += 1
        # No reset of w_slow/w_fast after injecting (ROS AMCL resets both to 0, after which
        # they restart at the current, poor average and injection stops while the filter
        # is still lost). As in Probabilistic Robotics table 8.3, injection goes on until
        # the short-term likelihood has recovered to the long-term level.

    def _bin_keys(self, poses: FloatArray) -> NDArray[np.int64]:
        cfg = self.config
        bx = np.floor(poses[:, 0] / cfg.bin_xy).astype(np.int64)
        by = np.floor(poses[:, 1] / cfg.bin_xy).astype(np.int64)
        bt = np.floor((poses[:, 2] + math.pi) / cfg.bin_yaw).astype(np.int64)
        return np.asarray((bx * 1_000_003 + by) * 1009 + bt, dtype=np.int64)

    # ---- estimate -------------------------------------------------------------------

    @property
    def ess(self) -> float:
        """Effective sample size of the current weights."""
        return 1.0 / float(np.sum(self.weights**2)) if len(self.weights) else 0.0

    def cluster_estimate(self) -> tuple[SE2, FloatArray]:
        """Weighted mean and 3×3 covariance of the dominant particle cluster."""
        if not self.initialized:
            raise NotLocalizedError("no particles")
        keys = self._bin_keys(self.particles)
        unique, inverse = np.unique(keys, return_inverse=True)
        mass = np.bincount(inverse, weights=self.weights, minlength=len(unique))
        in_best = inverse == int(np.argmax(mass))
        seed = _weighted_mean(self.particles[in_best], self.weights[in_best])
        dxy = np.hypot(self.particles[:, 0] - seed[0], self.particles[:, 1] - seed[1])
        dyaw = np.abs(_wrap(self.particles[:, 2] - seed[2]))
        near = (dxy < 0.5) & (dyaw < 0.5)
        mean = _weighted_mean(self.particles[near], self.weights[near])
        w = self.weights[near] / self.weights[near].sum()
        diff = self.particles[near] - mean
        diff[:, 2] = _wrap(diff[:, 2])
        cov = (diff * w[:, None]).T @ diff
        return SE2(float(mean[0]), float(mean[1]), wrap_angle(float(mean[2]))), cov

    def scan_points(self, scan: ScanData) -> FloatArray:
        """End points (M, 2) in ``base_link`` of up to ``refine_points`` valid beams."""
        ranges, angles = self._beams(scan, self.config.refine_points)
        sx, sy, syaw = self.sensor_pose
        return np.column_stack(
            [sx + ranges * np.cos(angles + syaw), sy + ranges * np.sin(angles + syaw)]
        )

    def update(self, odom: SE2, scan: ScanData) -> Estimate:
        """One full step for a scan: predict with ``odom`` (pose at the scan's stamp),
        correct, resample if needed, estimate, refine."""
        self.predict(odom)
        self.correct(scan)
        pose, cov = self.cluster_estimate()
        cluster_pose = pose
        refined = False
        cfg = self.config
        if cfg.refine is not None:
            result: RefineResult = refine_pose(
                self.model.field, pose, self.scan_points(scan), cov, cfg.refine
            )
            if result.accepted:
                pose, cov, refined = result.pose, result.covariance, True
        floor = np.diag(
            [cfg.covariance_floor_xy**2, cfg.covariance_floor_xy**2, cfg.covariance_floor_yaw**2]
        )
        estimate = Estimate(pose, cov + floor, refined, len(self.particles), self.ess, cluster_pose)
        self.last_estimate = estimate
        return estimate


def _normalised(logw: FloatArray) -> FloatArray:
    w = np.exp(logw - logw.max())
    return np.asarray(w / w.sum(), dtype=np.float64)


def _wrap(angles: FloatArray) -> FloatArray:
    return np.asarray((angles + np.pi) % (2.0 * np.pi) - np.pi, dtype=np.float64)


def _weighted_mean(poses: FloatArray, weights: FloatArray) -> FloatArray:
    w = weights / weights.sum()
    x = float(np.dot(w, poses[:, 0]))
    y = float(np.dot(w, poses[:, 1]))
    yaw = math.atan2(float(np.dot(w, np.sin(poses[:, 2]))), float(np.dot(w, np.cos(poses[:, 2]))))
    return np.array([x, y, yaw])


def _psd_root(cov: FloatArray) -> FloatArray:
    values, vectors = np.linalg.eigh(cov)
    return np.asarray(vectors @ np.diag(np.sqrt(np.clip(values, 0.0, None))), dtype=np.float64)
