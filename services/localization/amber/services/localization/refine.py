"""Scan-to-map refinement: Gauss–Newton alignment of scan points to the distance field.

Why this one. The particle filter is robust (multi-modal, recovers from kidnapping) but
its estimate is a weighted mean of a finite cloud with deliberately wide noise, so it
jitters by a few centimetres and a degree or so — the seed's ±8° at stations came from a
filter that also stopped updating when the base stood still. To reach centimetres we align
*all* beams of the current scan (not the 60 subsampled for the filter) to the map, starting
at the filter's estimate:

    minimise  Σ_i ρ(d(T(x) p_i))²/σ²  +  (x − x_pf)ᵀ Σ_pf⁻¹ (x − x_pf)

where ``d`` is the bilinearly interpolated distance field of :mod:`.likelihood` (the same
map model the filter scores with), ``p_i`` the scan end points in ``base_link``, ``ρ`` a
Huber weight with a hard outlier cut, and the second term keeps the particle filter's
estimate as a Gaussian prior. Gauss–Newton on a distance field (as in Hector-SLAM's
map-gradient matching and Cartographer's Ceres scan matcher) was chosen over ICP because
the field is already built for the sensor model, needs no nearest-neighbour search or
correspondence step (one vectorised lookup per iteration, ~0.2 ms for 360 points), and has
a smooth, exact gradient; over correlative matching because that is a brute-force search
whose accuracy is limited to its grid step, while Gauss–Newton converges to sub-cell
precision in 3–6 iterations from the filter's centimetre-level start. The prior term makes
the solution well posed when the scan constrains a direction poorly (a long corridor): that
direction stays with the filter instead of sliding freely.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np
from numpy.typing import NDArray

from amber.common.geometry import SE2, wrap_angle
from amber.common.params import require
from amber.services.localization.likelihood import DistanceField

FloatArray = NDArray[np.float64]


class RefineParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Gauss–Newton settings.

    Attributes:
        iterations: Maximum iterations.
        point_sigma: Std dev of a point's distance to the map, m (weights the scan term).
        huber: Residual beyond which a point's weight falls as 1/|r|, m.
        outlier_distance: Points farther than this from the map are ignored, m.
        max_correction: A solution farther than this from the start (m, or 0.2 rad) is
            rejected as a wrong basin.
        min_inlier_fraction: Fewer inliers than this reject the refinement.
        tolerance: Stop when a step is smaller than this (m and rad).
        prior_floor_xy, prior_floor_yaw: Std dev added to the prior's (m, rad).
    """

    iterations: int = 10
    point_sigma: float = 0.03
    huber: float = 0.03
    outlier_distance: float = 0.25
    max_correction: float = 0.3
    min_inlier_fraction: float = 0.5
    tolerance: float = 1e-4
    prior_floor_xy: float = 0.05
    prior_floor_yaw: float = 0.03

    def __post_init__(self) -> None:
        require(self.iterations >= 1, "iterations", "must be >= 1")
        require(self.point_sigma > 0, "point_sigma", "must be > 0")
        require(self.huber > 0, "huber", "must be > 0")
        require(0 <= self.min_inlier_fraction <= 1, "min_inlier_fraction", "must be in [0, 1]")


@dataclass(frozen=True)
class RefineResult:
    """Outcome of :func:`refine_pose`.

    Attributes:
        pose: Refined base pose in ``map``.
        covariance: 3×3 covariance of (x, y, yaw) (inverse of the Gauss–Newton information).
        inlier_fraction: Share of points within ``outlier_distance`` of the map.
        rms: RMS distance of the inliers to the map, m.
        iterations: Iterations run.
        accepted: False if the result failed a sanity check (then ``pose`` is the start).
    """

    pose: SE2
    covariance: FloatArray
    inlier_fraction: float
    rms: float
    iterations: int
    accepted: bool


def refine_pose(
    field: DistanceField,
    start: SE2,
    points: FloatArray,
    prior_covariance: FloatArray | None = None,
    params: RefineParams | None = None,
) -> RefineResult:
    """Align scan end points ``points`` (M, 2, ``base_link``) to the map from ``start``.

    Args:
        field: Distance field of the map.
        start: Initial base pose in ``map`` (the filter's estimate).
        points: Scan end points in ``base_link``, m.
        prior_covariance: 3×3 covariance of ``start``; None means no prior.
        params: Settings.
    """
    p = params or RefineParams()
    x = np.array([start.x, start.y, start.yaw], dtype=np.float64)
    x0 = x.copy()
    prior_info: FloatArray = np.zeros((3, 3))
    if prior_covariance is not None:
        # Widen the prior so an over-confident cloud cannot veto the scan: the cloud's
        # spread is only a few centimetres, but when odometry lies (wheel slip against a
        # wall) the cloud is dragged along by more than that, and a tight prior would hold
        # the refined pose halfway. The prior only has to pin directions the scan leaves
        # free (a corridor), for which a wide one suffices.
        floor = np.diag([p.prior_floor_xy**2, p.prior_floor_xy**2, p.prior_floor_yaw**2])
        cov = np.asarray(prior_covariance, dtype=np.float64) + floor
        try:
            prior_info = np.asarray(np.linalg.inv(cov), dtype=np.float64)
        except np.linalg.LinAlgError:
            prior_info = np.zeros((3, 3))
    inv_var = 1.0 / p.point_sigma**2
    if len(points) < 3:
        return RefineResult(start, np.diag([1.0, 1.0, 1.0]), 0.0, math.inf, 0, False)
    information: FloatArray = np.eye(3)
    residual = np.zeros(len(points))
    inliers = np.zeros(len(points), dtype=bool)
    iterations = 0
    for iterations in range(1, p.iterations + 1):  # noqa: B007
        c, s = math.cos(x[2]), math.sin(x[2])
        rx = c * points[:, 0] - s * points[:, 1]
        ry = s * points[:, 0] + c * points[:, 1]
        world = np.column_stack([x[0] + rx, x[1] + ry])
        residual, grad = field.interpolate(world)
        inliers = residual < p.outlier_distance
        weight = np.where(residual <= p.huber, 1.0, p.huber / np.maximum(residual, 1e-12))
        weight = weight * inliers
        jac = np.column_stack([grad[:, 0], grad[:, 1], -grad[:, 0] * ry + grad[:, 1] * rx])
        wj = jac * weight[:, None]
        information = inv_var * (wj.T @ jac) + prior_info
        diff = x - x0
        diff[2] = wrap_angle(float(diff[2]))
        gradient = inv_var * (wj.T @ residual) + prior_info @ diff
        try:
            step = -np.linalg.solve(information + 1e-9 * np.eye(3), gradient)
        except np.linalg.LinAlgError:
            break
        x = x + step
        if abs(step[0]) < p.tolerance and abs(step[1]) < p.tolerance and abs(step[2]) < p.tolerance:
            break
    pose = SE2(float(x[0]), float(x[1]), wrap_angle(float(x[2])))
    inlier_fraction = float(inliers.mean())
    rms = float(np.sqrt(np.mean(residual[inliers] ** 2))) if inliers.any() else math.inf
    try:
        covariance: FloatArray = np.asarray(np.linalg.inv(information), dtype=np.float64)
    except np.linalg.LinAlgError:
        covariance = np.diag([1.0, 1.0, 1.0])
    accepted = (
        inlier_fraction >= p.min_inlier_fraction
        and pose.distance(start) <= p.max_correction
        and abs(wrap_angle(pose.yaw - start.yaw)) <= 0.2
        and bool(np.all(np.isfinite(covariance)))
    )
    if not accepted:
        return RefineResult(start, covariance, inlier_fraction, rms, iterations, False)
    return RefineResult(pose, covariance, inlier_fraction, rms, iterations, True)


def refine_poses(
    field: DistanceField,
    poses: FloatArray,
    points: FloatArray,
    *,
    iterations: int = 6,
    huber: float = 0.05,
    outlier_distance: float = 0.5,
    max_step: float = 0.2,
) -> FloatArray:
    """Batched Gauss–Newton (no prior) of many poses (K, 3) against the same scan points
    (M, 2, ``base_link``); returns the moved poses (K, 3).

    Used as a mode-seeking move during global localisation: each hypothesis slides into
    the bottom of its own basin, so hypotheses compete on how well their basin explains
    the scan rather than on how close a random particle happened to fall. Steps are
    clipped to ``max_step`` (m and rad) per iteration for robustness far from a basin.
    """
    x = np.array(poses, dtype=np.float64, copy=True)
    k, m = len(x), len(points)
    if k == 0 or m < 3:
        return x
    for _ in range(iterations):
        c = np.cos(x[:, 2])[:, None]
        s = np.sin(x[:, 2])[:, None]
        rx = c * points[None, :, 0] - s * points[None, :, 1]
        ry = s * points[None, :, 0] + c * points[None, :, 1]
        world = np.column_stack([(x[:, 0:1] + rx).ravel(), (x[:, 1:2] + ry).ravel()])
        residual, grad = field.interpolate(world)
        residual = residual.reshape(k, m)
        gx = grad[:, 0].reshape(k, m)
        gy = grad[:, 1].reshape(k, m)
        weight = np.where(residual <= huber, 1.0, huber / np.maximum(residual, 1e-12)) * (
            residual < outlier_distance
        )
        jt = -gx * ry + gy * rx
        jac = np.stack([gx, gy, jt], axis=2)  # (K, M, 3)
        wj = jac * weight[:, :, None]
        hessian = np.einsum("kmi,kmj->kij", wj, jac) + 1e-6 * np.eye(3)[None]
        gradient = np.einsum("kmi,km->ki", wj, residual)
        step = -np.linalg.solve(hessian, gradient[:, :, None])[:, :, 0]
        np.clip(step, -max_step, max_step, out=step)
        x += step
    x[:, 2] = (x[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return x
