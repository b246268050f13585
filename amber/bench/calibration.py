"""Calibrating the source estimator's systematic floors from scored sources.

The estimator's covariance is the inverse Fisher information of the counts
(:mod:`amber.services.scan_mission.estimate`). It holds for the estimator's own model
only; against richer physics (and a map or localisation that is a few mm off) the errors
are larger. The estimator adds a floor in quadrature for that part:
``systematic_position_sigma`` ``f`` (m, on each axis: covariance ``C + f² I``) and
``systematic_strength_rel`` ``s`` (1, on the relative strength σ:
``σ_D / D = sqrt(r² + s²)``). The floors are fitted here on a *calibration* set of
scenarios whose seeds are apart from the scored ones
(:data:`~amber.bench.characterisation.CALIBRATION_SEED0`), so the scored coverage is a
held-out check and not the fit.

Per found source the smallest floor that puts the truth inside its 2σ region is exact:

* position: the smallest ``f ≥ 0`` with ``δᵀ (C + f² I)⁻¹ δ ≤ k²``, ``δ`` the error and
  ``k`` the 2σ Mahalanobis radius of a 3-D Gaussian (:data:`TWO_SIGMA_3D`); the left side
  falls monotonically with ``f`` (in ``C``'s eigenbasis it is ``Σ wᵢ / (λᵢ + f²)``), so one
  root finding gives it, bracketed by ``f = |δ| / k``;
* strength: ``|D̂ − D| ≤ 2 D̂ sqrt(r² + s²)`` gives ``s = sqrt(max((|D̂ − D| / 2D̂)² − r², 0))``.

The share of sources covered at floor ``f`` is the share whose own smallest floor is
``≤ f``, so the smallest floor meeting a target coverage is an order statistic of those
per-source floors (rounded up to ``step``). The target is the middle of the issue's
0.90–0.98 band. Coverage is over the *found* sources (a missed source has no region
that any floor could widen; the bench's ``coverage_2sigma`` counts misses as outside,
i.e. is this times the recall).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy import optimize

#: Mahalanobis radius holding 95.45 % of a 3-D Gaussian (χ²₃ quantile 8.03).
TWO_SIGMA_3D = math.sqrt(8.0249)
#: Coverage the floors are fitted to: the middle of the issue's 0.90–0.98.
TARGET_COVERAGE = 0.95
#: Floors are rounded up to these steps (m, 1).
POSITION_STEP = 1e-4
STRENGTH_STEP = 1e-3


def position_floor_needed(
    error: Sequence[float], covariance: Sequence[Sequence[float]], radius: float = TWO_SIGMA_3D
) -> float:
    """Smallest isotropic floor ``f`` (m) with ``δᵀ (C + f² I)⁻¹ δ ≤ radius²``.

    Args:
        error: Estimate − truth ``δ``, (3,), m.
        covariance: The Fisher covariance ``C`` (3×3, m²), without floor.
    """
    delta = np.asarray(error, dtype=np.float64)
    eigenvalues, vectors = np.linalg.eigh(np.asarray(covariance, dtype=np.float64))
    eigenvalues = np.maximum(eigenvalues, 0.0)
    weights = (vectors.T @ delta) ** 2
    limit = radius * radius

    def excess(f2: float) -> float:
        # (A zero eigenvalue with no floor: an error along it is never inside.)
        return float(np.sum(weights / np.maximum(eigenvalues + f2, 1e-300))) - limit

    if excess(0.0) <= 0.0:
        return 0.0
    high = float(delta @ delta) / limit  # there Σ wᵢ/(λᵢ + f²) ≤ |δ|²/f² = radius²
    if excess(high) > 0.0:  # rounding at the bracket's end
        return math.sqrt(high)
    return math.sqrt(float(optimize.brentq(excess, 0.0, high, xtol=1e-14, rtol=1e-12)))


def strength_floor_needed(
    estimate: float, truth: float, rel_sigma: float, sigmas: float = 2.0
) -> float:
    """Smallest relative floor ``s`` (1) with ``|D̂ − D| ≤ sigmas · D̂ · sqrt(r² + s²)``.

    Args:
        estimate, truth: Estimated and true strength ``D̂``, ``D`` (any one unit).
        rel_sigma: The Fisher relative σ ``r`` of the estimate, without floor, 1.
    """
    if estimate <= 0.0:
        return math.inf
    need = abs(estimate - truth) / (sigmas * estimate)
    return math.sqrt(max(need * need - rel_sigma * rel_sigma, 0.0))


def smallest_floor(needed: Sequence[float], target: float, step: float) -> float:
    """Smallest floor (a multiple of ``step``) at which a share ``≥ target`` of the
    sources whose smallest floors are ``needed`` is covered."""
    if not needed:
        raise ValueError("no sources to calibrate on")
    ordered = sorted(needed)
    value = ordered[max(math.ceil(target * len(ordered) - 1e-9) - 1, 0)]
    if not math.isfinite(value):
        return math.inf
    return round(math.ceil(value / step - 1e-9) * step, 12)


def needed_floors(sources: Sequence[Mapping[str, Any]]) -> tuple[list[float], list[float]]:
    """Per found source of bench records (:func:`amber.bench.characterisation.run_world`),
    the smallest position and strength floors that cover it."""
    position, strength = [], []
    for s in sources:
        if not s.get("found"):
            continue
        est = s["estimate"]
        delta = np.subtract(est["position"], s["true_position"])
        position.append(position_floor_needed(delta, s["position_covariance_fisher"]))
        strength.append(
            strength_floor_needed(
                float(est["dose_rate_1m"]), float(s["strength"]), s["strength_rel_sigma_fisher"]
            )
        )
    return position, strength


def coverage(
    sources: Sequence[Mapping[str, Any]], position_floor: float, strength_floor: float
) -> dict[str, float | int | None]:
    """2σ coverage of found bench records with these floors: position and strength."""
    position, strength = needed_floors(sources)
    n = len(position)
    return {
        "sources_found": n,
        "coverage_2sigma_found": (sum(f <= position_floor for f in position) / n if n else None),
        "strength_coverage_2sigma_found": (
            sum(f <= strength_floor for f in strength) / n if n else None
        ),
    }


def fit_floors(
    sources: Sequence[Mapping[str, Any]], target: float = TARGET_COVERAGE
) -> dict[str, Any]:
    """The smallest floors giving ``target`` 2σ coverage of the found ``sources``, and the
    coverage with no floor and with them."""
    position, strength = needed_floors(sources)
    floors = {
        "systematic_position_sigma": smallest_floor(position, target, POSITION_STEP),
        "systematic_strength_rel": smallest_floor(strength, target, STRENGTH_STEP),
    }
    return {
        **floors,
        "target": target,
        "without_floors": coverage(sources, 0.0, 0.0),
        "with_floors": coverage(
            sources, floors["systematic_position_sigma"], floors["systematic_strength_rel"]
        ),
    }
