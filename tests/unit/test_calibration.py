"""Calibration of the source covariance: the systematic floors fitted on one seeded set
bring the 2σ coverage of another into the issue's 0.90–0.98, where the Fisher
covariance alone is overconfident under a model the estimator does not share."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amber.bench.calibration import (
    TWO_SIGMA_3D,
    coverage,
    fit_floors,
    position_floor_needed,
    strength_floor_needed,
)

#: The issue's band for the 2σ coverage.
BAND = (0.90, 0.98)


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


def _gaussian_records(seed: int, n: int) -> list[dict]:
    """Found sources whose errors are the Fisher covariance's plus a mismatch it does not
    hold: 4 mm (1σ) along one random axis per source, 1 mm on the others; strengths off
    by their Fisher σ plus 4 % (1σ)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        r = _rotation(rng)
        fisher = r @ np.diag(rng.uniform(0.001, 0.003, 3) ** 2) @ r.T
        axes = _rotation(rng)
        mismatch = axes @ np.diag([0.004, 0.001, 0.001]) ** 2 @ axes.T
        error = rng.multivariate_normal(np.zeros(3), fisher + mismatch)
        truth = rng.uniform(0.0, 5.0, 3)
        rel = float(rng.uniform(0.005, 0.02))
        strength = float(rng.uniform(1.0, 10.0))
        estimate = strength * (1.0 + rng.normal(0.0, math.hypot(rel, 0.04)))
        out.append(
            {
                "found": True,
                "true_position": list(truth),
                "strength": strength,
                "estimate": {"position": list(truth + error), "dose_rate_1m": estimate},
                "position_covariance_fisher": fisher.tolist(),
                "strength_rel_sigma_fisher": rel,
            }
        )
    return out


def test_the_needed_floor_is_where_the_truth_enters_the_2sigma_region() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        r = _rotation(rng)
        cov = r @ np.diag(rng.uniform(0.0005, 0.003, 3) ** 2) @ r.T
        delta = rng.normal(0.0, 0.006, 3)
        f = position_floor_needed(delta, cov)

        def distance(floor: float, cov: np.ndarray = cov, delta: np.ndarray = delta) -> float:
            return float(np.sqrt(delta @ np.linalg.solve(cov + np.eye(3) * floor**2, delta)))

        if f == 0.0:
            assert distance(0.0) <= TWO_SIGMA_3D
        else:
            assert distance(f * 1.001) <= TWO_SIGMA_3D < distance(f * 0.999)
    # Strength: |D̂ − D| = 2 D̂ sqrt(r² + s²) at the floor.
    s = strength_floor_needed(5.5, 5.0, 0.01)
    assert abs(5.5 - 5.0) == pytest.approx(2 * 5.5 * math.hypot(0.01, s))
    assert strength_floor_needed(5.05, 5.0, 0.01) == 0.0


def test_floors_fitted_on_one_set_calibrate_a_held_out_one() -> None:
    calibration = _gaussian_records(seed=1, n=300)
    held_out = _gaussian_records(seed=2, n=1000)
    bare = coverage(held_out, 0.0, 0.0)
    # The Fisher covariance alone is overconfident here.
    assert bare["coverage_2sigma_found"] < BAND[0]
    assert bare["strength_coverage_2sigma_found"] < BAND[0]
    fitted = fit_floors(calibration, target=0.95)
    f, s = fitted["systematic_position_sigma"], fitted["systematic_strength_rel"]
    on_calibration = fitted["with_floors"]
    assert on_calibration["coverage_2sigma_found"] >= 0.95
    assert on_calibration["strength_coverage_2sigma_found"] >= 0.95
    # The smallest floors doing it: one step less misses the target.
    assert coverage(calibration, f - 1e-4, s)["coverage_2sigma_found"] < 0.95
    assert coverage(calibration, f, s - 1e-3)["strength_coverage_2sigma_found"] < 0.95
    checked = coverage(held_out, f, s)
    assert BAND[0] <= checked["coverage_2sigma_found"] <= BAND[1]
    assert BAND[0] <= checked["strength_coverage_2sigma_found"] <= BAND[1]


def test_the_bench_keeps_the_calibration_seeds_apart_from_the_scored_ones() -> None:
    from amber.bench.characterisation import CALIBRATION_SEED0, main

    with pytest.raises(SystemExit):
        main(["--calibrate", "--seed0", "0", "--n", "1"])
    with pytest.raises(SystemExit):
        main(["--seed0", str(CALIBRATION_SEED0 - 1), "--n", "2"])


def test_a_calibration_reports_its_floors_and_a_split_check() -> None:
    from amber.bench.characterisation import calibration

    records = _gaussian_records(seed=4, n=120)
    runs = [{"seed": 1_000_000 + i, "sources": records[3 * i : 3 * i + 3]} for i in range(40)]
    out = calibration(runs, 0.95)
    assert out["systematic_position_sigma"] > 0.0 and out["systematic_strength_rel"] > 0.0
    assert out["with_floors"]["coverage_2sigma_found"] >= 0.95
    split = out["split_check"]
    assert split["fit_seeds"] == [1_000_000, 1_000_019]
    assert split["check_seeds"] == [1_000_020, 1_000_039]
    assert split["check"]["sources_found"] == 60
