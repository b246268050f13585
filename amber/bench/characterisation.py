"""Source characterisation on random rooms: recall, errors, calibration, follow-up time.

``amber bench characterisation [--n 200] [--seed0 0] [--jobs 2] [--mode sweep|stop]
[--no-followup] [--runs-out FILE [--resume]] [--from-runs FILE] [--json]``;
``amber bench characterisation --calibrate [--n 40] [--target 0.95] ...``

Each scenario (seeded) draws a room never seen before — a rectangle (convex corners
only) or an L (one reflex corner), 3–8 m sides, wall attenuation μ 5–20 /m, background
0.05–0.3 µSv/h — and 1–5 sources on one of its walls, 0–5 cm deep, 1–10 µSv/h at 1 m,
with, by chance, a close pair 15–40 cm apart, a weak source next to a strong one (1:8),
a source within 0.3 m of a wall end (a corner). The counts come from the sim's
realistic physics (:class:`amber.services.sim.radiation.RadiationField`: Berger
build-up, cylindrical crystal, angular efficiency, dead time); the estimator fits its
own model (:mod:`amber.services.scan_mission.estimate`) and never sees the truth.

Scan points are laid out exactly as the mission lays them out
(:func:`~amber.services.scan_mission.scan_points.layout_chain`, the default mission spec's
spacing, standoff and rows (:func:`~amber.services.scan_mission.stations.scan_heights`),
corners trimmed against the whole room) on the sources' wall and its two neighbours.
``--mode sweep`` (the mission's default): the detector moves along each row at the
spec's sweep speed, one reading per 0.1 s (the sim's radiation period) integrated along
its path, rows zig-zag top to bottom per station section; ``--mode stop``: one dwell per
point. Each station's readings carry a rigid localisation error (σ ``--station-sigma``
in x, y) and each reading an arm placement error (σ ``--point-sigma``). Then the
follow-ups of :mod:`amber.services.scan_mission.followup` run round after round, as the
mission runs them: swept rows at both standoffs (sweep mode), each round re-estimated,
as the runner decides, from the survey binned per cell plus the follow-ups' readings;
the final estimate fits every reading from the last one (as the service's report does).
``followup_sim_s`` is, in sweep mode, the rows' sweep time plus
``--followup-overhead-s`` per follow-up (drive, arm transit, planner waits: measured on
the real stack), in stop mode the point count times the configured cost per point.

Scoring (the world is read only here): estimates are matched to true sources one to
one (Hungarian on distance) within 5 cm. ``recall`` is the share of true sources
matched; ``false_per_scenario`` the unmatched estimates per scenario; position and
relative strength errors are over the matched sources; ``coverage_2sigma`` is the share
of true sources inside their estimate's 2σ position region (Mahalanobis radius of a
3-D Gaussian's 95.45 % region, 2.83) — unmatched sources count as outside.
The reported σ include the estimator's systematic floors
(``EstimatorConfig.systematic_position_sigma``, ``systematic_strength_rel``); each
source's record also keeps its Fisher part, so any floor can be scored afterwards.
Categories: ``close_pair`` (a partner within 0.40 m), ``deep_or_attenuating``
(depth ≥ 3 cm or μ ≥ 15 /m), ``corner`` (within 0.3 m of a wall end), ``weak`` (the
1:8 partner). ``close_pair_recall`` counts pairs 25 cm apart or more.

Calibration (``--calibrate``): the same scenarios, but from seed
:data:`CALIBRATION_SEED0` on (the scored runs refuse those seeds and the calibration
refuses the others, so the two sets never share a scenario); it prints the floors that
give ``--target`` 2σ coverage of the calibration set's found sources
(:func:`amber.bench.calibration.fit_floors`), and as a check the floors fitted on its
first half applied to its second. ``--from-runs FILE --calibrate`` fits them from an
earlier calibration's runs. The fitted values are the estimator's defaults
(``config/scan_mission.toml``, ``[estimator]``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from amber.bench.calibration import TARGET_COVERAGE, TWO_SIGMA_3D, coverage, fit_floors
from amber.common.messages.mission import MissionSpec
from amber.common.world import World, load_world, parse_world
from amber.services.scan_mission.estimate import (
    Estimate,
    EstimatorConfig,
    PoissonMLEstimator,
    Readings,
)
from amber.services.scan_mission.followup import FollowupConfig, plan_followups
from amber.services.scan_mission.report import match_sources
from amber.services.scan_mission.scan_points import ScanPoint, Wall, layout_chain, wall_ranges
from amber.services.scan_mission.stations import StationConfig, scan_heights
from amber.services.sim.radiation import RadiationField

#: Match radius of a found source, m.
MATCH_RADIUS = 0.05
#: First seed of the calibration set (:mod:`amber.bench.calibration`): the scored
#: scenarios use seeds below it, the floors are fitted on seeds from it on.
CALIBRATION_SEED0 = 1_000_000
#: Along-wall length one station measures (≈ the station planner's section), m.
SECTION_LENGTH = 1.1


@dataclass(frozen=True)
class Scenario:
    """A drawn room, its target wall and the true sources' categories."""

    world: World
    wall_id: int
    categories: list[set[str]]
    pair_separation: list[float]


def draw_scenario(seed: int) -> Scenario:
    """The scenario of ``seed`` (module docstring)."""
    rng = np.random.default_rng(seed)
    reflex = bool(rng.random() < 0.5)
    if reflex:
        w, h = rng.uniform(5.0, 8.0), rng.uniform(4.0, 7.0)
        nw, nh = rng.uniform(1.5, w - 2.5), rng.uniform(1.5, h - 2.5)
        outline = [(0.0, 0.0), (w, 0.0), (w, h - nh), (w - nw, h - nh), (w - nw, h), (0.0, h)]
        # Half the L rooms put the sources on a wall of the reflex corner.
        wall_id = int(rng.choice([2, 3])) if rng.random() < 0.5 else int(rng.integers(6))
    else:
        w, h = rng.uniform(3.0, 7.0), rng.uniform(3.0, 6.0)
        outline = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)]
        wall_id = int(rng.integers(4))
    mu = float(rng.uniform(5.0, 20.0))
    background = float(rng.uniform(0.05, 0.3))
    a = np.array(outline[wall_id])
    b = np.array(outline[(wall_id + 1) % len(outline)])
    length = float(np.linalg.norm(b - a))
    direction = (b - a) / length
    normal = np.array([-direction[1], direction[0]])
    reflex_ends = []
    if reflex:
        reflex_ends = [0.0] if wall_id == 3 else [length] if wall_id == 2 else []
    count = int(rng.integers(1, 6))
    placed: list[tuple[float, float]] = []
    categories: list[set[str]] = []
    strengths: list[float] = []
    separations: list[float] = []

    def free(u: float, z: float, gap: float = 0.5) -> bool:
        return all(math.hypot(u - pu, z - pz) >= gap for pu, pz in placed)

    def add(u: float, z: float, strength: float, tags: set[str], separation: float) -> None:
        placed.append((u, z))
        strengths.append(strength)
        categories.append(tags)
        separations.append(separation)

    tries = 0
    while len(placed) < count and tries < 200:
        tries += 1
        kind = rng.random()
        if kind < 0.25 and len(placed) + 2 <= count:
            # A close pair, equal-ish strengths.
            sep = float(rng.uniform(0.15, 0.40))
            angle = float(rng.uniform(-math.pi / 3, math.pi / 3))
            u = float(rng.uniform(0.4, length - 0.4))
            z = float(rng.uniform(0.5, 1.3))
            u2, z2 = u + sep * math.cos(angle), z + sep * math.sin(angle)
            if not (0.1 < u2 < length - 0.1 and 0.4 <= z2 <= 1.4):
                continue
            if not (free(u, z) and free(u2, z2)):
                continue
            s = float(rng.uniform(2.0, 8.0))
            add(u, z, s, {"close_pair"}, sep)
            add(u2, z2, s * float(rng.uniform(0.8, 1.25)), {"close_pair"}, sep)
        elif kind < 0.45 and len(placed) + 2 <= count:
            # A weak source next to a strong one (1:8).
            sep = float(rng.uniform(0.25, 0.45))
            u = float(rng.uniform(0.4, length - 0.4))
            z = float(rng.uniform(0.5, 1.3))
            angle = float(rng.uniform(0, 2 * math.pi))
            u2, z2 = u + sep * math.cos(angle), z + sep * math.sin(angle)
            if not (0.1 < u2 < length - 0.1 and 0.4 <= z2 <= 1.4):
                continue
            if not (free(u, z) and free(u2, z2)):
                continue
            s = float(rng.uniform(4.0, 10.0))
            add(u, z, s, {"strong"}, math.inf)
            add(u2, z2, s / 8.0, {"weak"}, math.inf)
        elif kind < 0.7:
            # Within 0.3 m of a wall end (a reflex one where the room has it).
            end = (
                float(rng.choice(reflex_ends))
                if reflex_ends and rng.random() < 0.7
                else float(rng.choice([0.0, length]))
            )
            offset = float(rng.uniform(0.05, 0.3))
            u = offset if end == 0.0 else length - offset
            z = float(rng.uniform(0.4, 1.4))
            if not free(u, z):
                continue
            add(u, z, float(rng.uniform(1.0, 10.0)), {"corner"}, math.inf)
        else:
            u = float(rng.uniform(0.3, length - 0.3))
            z = float(rng.uniform(0.4, 1.4))
            if not free(u, z):
                continue
            add(u, z, float(rng.uniform(1.0, 10.0)), set(), math.inf)
    sources = []
    for (u, z), strength, tags in zip(placed, strengths, categories, strict=True):
        depth = float(rng.uniform(0.0, 0.05))
        if depth >= 0.03 or mu >= 15.0:
            tags.add("deep_or_attenuating")
        if min(u, length - u) <= 0.3:
            tags.add("corner")
        face = a + u * direction
        sources.append(
            {
                "position": [float(face[0]), float(face[1]), z],
                "depth": depth,
                "dose_rate_1m": strength,
            }
        )
    del normal
    data: dict[str, Any] = {
        "name": f"characterisation_{seed}",
        "room": {
            "outline": [list(p) for p in outline],
            "wall_height": 2.0,
            "wall_thickness": 0.15,
            "attenuation_per_m": mu,
        },
        "sources": sources,
        "radiation": {"background": background},
    }
    world = parse_world(data, file=f"<scenario {seed}>")
    return Scenario(world, wall_id, categories, separations)


def _measure(
    field: RadiationField,
    points: Sequence[ScanPoint],
    dwell: float,
    rng: np.random.Generator,
    station_sigma: float,
    point_sigma: float,
    walls: Sequence[Wall],
) -> Readings:
    """Counts at the true points; reported positions with station and arm errors."""
    true_xyz = np.array([p.position for p in points], dtype=np.float64).reshape(-1, 3)
    axes = np.array([[p.into_wall[0], p.into_wall[1], 0.0] for p in points]).reshape(-1, 3)
    cps = field.count_rate(true_xyz, axes)
    counts = rng.poisson(cps * dwell).astype(np.float64)
    reported = true_xyz.copy()
    shifts: dict[tuple[int, int], np.ndarray] = {}
    for i, p in enumerate(points):
        key = (p.wall_id, int(p.u // SECTION_LENGTH))
        if key not in shifts:
            shifts[key] = rng.normal(0.0, station_sigma, 2)
        reported[i, :2] += shifts[key] + rng.normal(0.0, point_sigma, 2)
        reported[i, 2] += rng.normal(0.0, point_sigma)
    return Readings(
        reported,
        counts,
        np.full(len(points), dwell),
        np.array([p.wall_id for p in points], dtype=np.int64),
    )


#: Length of one detector reading (the sim's radiation publishing period), s.
READING_S = 0.1
#: Sub-samples of a reading's path the counts are averaged over (the field is smooth on
#: the ≤ 3.5 mm between them at the survey speed).
PATH_SUBSAMPLES = 5


def _sweep_rows(points: Sequence[ScanPoint]) -> list[list[ScanPoint]]:
    """A layout's points as the mission sweeps them: per wall and station section
    (``SECTION_LENGTH`` along the wall), each row (height) in column order, top row
    first, zig-zag (the U-turns between rows are left out: their readings fill no cell)."""
    sections: dict[tuple[int, int], dict[float, list[ScanPoint]]] = {}
    for p in points:
        key = (p.wall_id, int(p.u // SECTION_LENGTH))
        sections.setdefault(key, {}).setdefault(round(p.v, 6), []).append(p)
    rows: list[list[ScanPoint]] = []
    for key in sorted(sections):
        by_height = sections[key]
        for k, v in enumerate(sorted(by_height, reverse=True)):
            row = sorted(by_height[v], key=lambda q: q.u)
            rows.append(row if k % 2 == 0 else row[::-1])
    return rows


def _sweep(
    field: RadiationField,
    rows: Sequence[Sequence[ScanPoint]],
    speed: float,
    rng: np.random.Generator,
    station_sigma: float,
    point_sigma: float,
    shifts: dict[tuple[int, int], np.ndarray],
) -> tuple[Readings, Readings, float]:
    """Readings every ``READING_S`` along each row at ``speed`` m/s (the row's polyline
    through its points), counts from the field averaged over each reading's path; the
    reported path ends carry the station's rigid error (per wall section, kept in
    ``shifts``) and an arm error per reading. Returns the readings, the same binned per
    cell (the layout's points, as the runner stores them) and the time swept, s."""
    starts, ends, counts, walls, cells = [], [], [], [], []
    offset = 0
    swept = 0.0
    step = speed * READING_S
    for row in rows:
        if len(row) < 2:
            offset += len(row)
            continue
        xyz = np.array([p.position for p in row], dtype=np.float64)
        axis = np.array([row[0].into_wall[0], row[0].into_wall[1], 0.0])
        legs = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
        along = np.concatenate([[0.0], np.cumsum(legs)])
        length = float(along[-1])
        swept += length / speed
        n = int(length // step)
        if n == 0:
            offset += len(row)
            continue
        t = (np.arange(n)[:, None] + (np.arange(PATH_SUBSAMPLES) + 0.5) / PATH_SUBSAMPLES) * step
        samples = np.stack([np.interp(t, along, xyz[:, k]) for k in range(3)], axis=-1)
        cps = field.count_rate(samples.reshape(-1, 3), np.tile(axis, (samples.size // 3, 1)))
        mean = cps.reshape(n, PATH_SUBSAMPLES).mean(axis=1)
        counts.append(rng.poisson(mean * READING_S).astype(np.float64))
        edges = np.stack(
            [np.interp(np.arange(n + 1) * step, along, xyz[:, k]) for k in range(3)], -1
        )
        key = (row[0].wall_id, int(row[0].u // SECTION_LENGTH))
        if key not in shifts:
            shifts[key] = rng.normal(0.0, station_sigma, 2)
        edges[:, :2] += shifts[key]
        edges += rng.normal(0.0, point_sigma, edges.shape)
        starts.append(edges[:-1])
        ends.append(edges[1:])
        walls.append(np.full(n, row[0].wall_id, dtype=np.int64))
        # The runner's binning: each reading fills the cell of the row's point nearest
        # its path midpoint (along the row).
        mid = (np.arange(n) + 0.5) * step
        cells.append(offset + np.abs(mid[:, None] - along[None, :]).argmin(axis=1))
        offset += len(row)
    if not counts:
        empty = np.zeros((0, 3))
        nothing = Readings.from_paths(empty, empty, np.zeros(0), np.zeros(0), np.zeros(0, np.int64))
        return nothing, nothing, swept
    readings = Readings.from_paths(
        np.concatenate(starts),
        np.concatenate(ends),
        np.concatenate(counts),
        np.full(sum(len(c) for c in counts), READING_S),
        np.concatenate(walls),
    )
    return readings, _binned(readings, np.concatenate(cells)), swept


def _binned(readings: Readings, cell: np.ndarray) -> Readings:
    """``readings`` binned per cell as the runner stores a sweep's point rows: summed
    counts and time, at the mean of the readings' midpoints (static, no path)."""
    cells, index = np.unique(cell, return_inverse=True)
    weight = np.bincount(index)
    positions = np.stack(
        [np.bincount(index, readings.positions[:, k]) / weight for k in range(3)], axis=-1
    )
    walls = np.zeros(len(cells), dtype=np.int64)
    walls[index] = readings.wall_ids
    return Readings(
        positions,
        np.asarray(np.bincount(index, readings.counts), dtype=np.float64),
        np.asarray(np.bincount(index, readings.dwell_s), dtype=np.float64),
        walls,
    )


#: Sim time a swept follow-up costs beyond its rows (base drive, arm transit, planner
#: waits), s: the first real-stack check with follow-ups (default_room wall 1, five
#: follow-ups in 322 sim s, of which ≈ 16 s of rows each) spent ≈ 48 s per follow-up.
FOLLOWUP_OVERHEAD_S = 48.0


def _followup_rows(points: Sequence[ScanPoint], wall: Wall) -> list[list[ScanPoint]]:
    """A follow-up grid swept as the runner sweeps it: each standoff's rows top to bottom,
    zig-zag, one standoff after the other (nearest first)."""
    by: dict[float, dict[float, list[ScanPoint]]] = {}
    for p in points:
        standoff = round(abs(wall.distance(np.asarray(p.position))), 4)
        by.setdefault(standoff, {}).setdefault(round(p.v, 6), []).append(p)
    rows: list[list[ScanPoint]] = []
    for standoff in by:
        for k, v in enumerate(sorted(by[standoff], reverse=True)):
            row = sorted(by[standoff][v], key=lambda q: q.u)
            rows.append(row if k % 2 == 0 else row[::-1])
    return rows


def run_scenario(
    seed: int,
    *,
    followup: bool = True,
    station_sigma: float = 0.002,
    point_sigma: float = 0.001,
    estimator: EstimatorConfig | None = None,
    followup_config: FollowupConfig | None = None,
    heights: Sequence[float] | None = None,
    mode: str = "sweep",
    followup_overhead_s: float | None = None,
) -> dict[str, Any]:
    """Simulate, estimate (with follow-ups) and score one random scenario: its sources'
    wall and both neighbours are scanned (``heights``: the spec's explicit rows, m;
    ``mode``: ``sweep`` or ``stop``)."""
    scenario = draw_scenario(seed)
    n = len(scenario.world.room.outline)
    chosen = [(scenario.wall_id - 1) % n, scenario.wall_id, (scenario.wall_id + 1) % n]
    out = run_world(
        scenario.world,
        chosen,
        seed=10_000 + seed,
        followup=followup,
        station_sigma=station_sigma,
        point_sigma=point_sigma,
        estimator=estimator,
        followup_config=followup_config,
        categories=scenario.categories,
        separations=scenario.pair_separation,
        heights=heights,
        mode=mode,
        followup_overhead_s=(
            FOLLOWUP_OVERHEAD_S if followup_overhead_s is None else followup_overhead_s
        ),
    )
    out["seed"] = seed
    return out


def run_world(
    world: World,
    chosen: Sequence[int] | None = None,
    *,
    seed: int = 0,
    followup: bool = True,
    station_sigma: float = 0.002,
    point_sigma: float = 0.001,
    estimator: EstimatorConfig | None = None,
    followup_config: FollowupConfig | None = None,
    categories: Sequence[set[str]] | None = None,
    separations: Sequence[float] | None = None,
    heights: Sequence[float] | None = None,
    mode: str = "sweep",
    followup_overhead_s: float = FOLLOWUP_OVERHEAD_S,
) -> dict[str, Any]:
    """Scan walls ``chosen`` (default all) of ``world`` as the mission lays them out
    (``mode``: ``sweep``, readings along the rows, or ``stop``), estimate, follow up, and
    score against the world's sources."""
    spec = MissionSpec(mode=mode, heights=list(heights) if heights else None)  # type: ignore[arg-type]
    heights, _ = scan_heights(spec, StationConfig())
    rng = np.random.default_rng(seed)
    field = RadiationField(world)
    walls = [Wall(i, a, b) for i, (a, b) in enumerate(world.room.walls())]
    ranges = wall_ranges(walls, spec.standoff, closed=True)
    chosen = list(chosen) if chosen is not None else list(range(len(walls)))
    layout = layout_chain(
        [walls[i] for i in chosen],
        spacing=spec.spacing,
        heights=heights,
        standoff=spec.standoff,
        closed=len(chosen) == len(walls),
        ranges=[ranges[i] for i in chosen],
    )
    shifts: dict[tuple[int, int], np.ndarray] = {}
    if spec.mode == "sweep":
        readings, binned, survey_s = _sweep(
            field,
            _sweep_rows(layout.points),
            spec.sweep_speed,
            rng,
            station_sigma,
            point_sigma,
            shifts,
        )
    else:
        readings = _measure(
            field, layout.points, spec.dwell, rng, station_sigma, point_sigma, walls
        )
        binned = readings
        survey_s = len(readings) * spec.dwell
    survey_points = len(readings)
    survey_cells = len(binned)
    estimator_ = PoissonMLEstimator(estimator or EstimatorConfig())
    started = time.perf_counter()
    # As the runner decides its follow-ups: on the survey binned per cell plus the
    # follow-ups' own readings; the report then fits every reading from that estimate.
    estimate = estimator_.estimate(binned, walls)
    fcfg = followup_config or FollowupConfig()
    spent = 0.0
    followup_points = 0
    survey_sources = len(estimate.sources)
    if followup:
        by_range = dict(enumerate(ranges))
        rounds = 0
        while rounds < fcfg.rounds:
            # The candidates of each round are the latest estimate's; each gets the
            # round's grid and an equal share of what the scenario spent so far.
            share = spent / max(len(estimate.sources), 1)
            plans = plan_followups(
                estimate.sources,
                walls,
                fcfg,
                spent_s=[share] * len(estimate.sources),
                rounds_done=[rounds] * len(estimate.sources),
                ranges=by_range,
            )
            if not plans:
                break
            points = [p for plan in plans for p in plan.points]
            followup_points += len(points)
            if spec.mode == "sweep":
                # Swept as the runner sweeps them; the follow-up's base pose is a station
                # of its own (its own rigid error).
                for plan in plans:
                    rows = _followup_rows(plan.points, walls[plan.wall_id])
                    extra, _, seconds = _sweep(
                        field, rows, fcfg.sweep_speed, rng, station_sigma, point_sigma, {}
                    )
                    spent += seconds + followup_overhead_s
                    readings = readings.concat(extra)
                    binned = binned.concat(extra)
            else:
                spent += sum(plan.cost_s(fcfg) for plan in plans)
                extra = _measure(field, points, spec.dwell, rng, station_sigma, point_sigma, walls)
                readings = readings.concat(extra)
                binned = binned.concat(extra)
            estimate = estimator_.estimate(binned, walls, start=estimate)
            rounds += 1
    decided_s = time.perf_counter() - started
    if binned is not readings:
        estimate = estimator_.estimate(readings, walls, start=estimate)
    seconds = time.perf_counter() - started
    per_source, false = score_estimate(estimate, world, categories, separations)
    return {
        "sources": per_source,
        "survey_points": survey_points,
        "survey_cells": survey_cells,
        "survey_sweep_s": survey_s,
        "decision_fit_s": decided_s,
        "false": false,
        "survey_sources": survey_sources,
        "followup_points": followup_points,
        "followup_sim_s": spent,
        "attenuation_true": world.room.attenuation_per_m,
        "attenuation_fit": estimate.attenuation_per_m,
        "fit_s": seconds,
        "floors": {
            "systematic_position_sigma": estimator_.config.systematic_position_sigma,
            "systematic_strength_rel": estimator_.config.systematic_strength_rel,
        },
    }


def score_estimate(
    estimate: Estimate,
    world: World,
    categories: Sequence[set[str]] | None = None,
    separations: Sequence[float] | None = None,
) -> tuple[list[dict[str, Any]], int]:
    """Per true source of ``world`` (the only place the truth is read): whether it was
    found (one-to-one match within :data:`MATCH_RADIUS`), its errors, whether it lies
    inside its 2σ regions, and the Fisher covariance a calibration needs; and the count
    of false sources."""
    categories = list(categories) if categories is not None else [set() for _ in world.sources]
    separations = (
        list(separations) if separations is not None else [math.inf for _ in world.sources]
    )
    truth = world.source_points()
    found = [s.position for s in estimate.sources]
    match = match_sources(found, truth, max_error=MATCH_RADIUS)
    per_source = []
    cost = np.array([[math.dist(e, t) for t in truth] for e in found]) if found else None
    for j, (true_xyz, source) in enumerate(zip(truth, world.sources, strict=True)):
        error = match["errors_m"][j]
        record: dict[str, Any] = {
            "categories": sorted(categories[j]),
            "pair_separation_m": separations[j] if math.isfinite(separations[j]) else None,
            "found": error is not None,
            "position_error_m": error,
            "strength_error_rel": None,
            "inside_2sigma": False,
            "strength_inside_2sigma": False,
            "depth": source.depth,
            "strength": source.dose_rate_1m,
            "true_position": list(true_xyz),
        }
        if error is not None and cost is not None:
            i = int(np.argmin(np.where(np.isclose(cost[:, j], error), 0.0, np.inf)))
            est = estimate.sources[i]
            record["strength_error_rel"] = abs(est.dose_rate_1m / source.dose_rate_1m - 1.0)
            record["inside_2sigma"] = est.mahalanobis(true_xyz) <= TWO_SIGMA_3D
            record["strength_inside_2sigma"] = (
                abs(est.dose_rate_1m - source.dose_rate_1m) <= 2.0 * est.dose_rate_1m_sigma
            )
            record["position_sigma_m"] = est.position_uncertainty
            record["strength_rel_sigma"] = est.strength_rel_sigma
            # What a calibration needs to score any floor: the Fisher part alone.
            record["position_covariance_fisher"] = est.statistical_position_covariance().tolist()
            record["strength_rel_sigma_fisher"] = est.statistical_strength_rel_sigma
            record["estimate"] = {
                "position": list(est.position),
                "depth": est.depth,
                "dose_rate_1m": est.dose_rate_1m,
            }
        per_source.append(record)
    return per_source, int(match["false_sources"])


def _quantile(values: list[float], q: float) -> float | None:
    return float(np.quantile(values, q)) if values else None


def summarise(runs: Sequence[dict[str, Any]], subset: str | None = None) -> dict[str, Any]:
    """The figures over all true sources (or those of category ``subset``)."""
    sources = [s for r in runs for s in r["sources"] if subset is None or subset in s["categories"]]
    found = [s for s in sources if s["found"]]
    pos = [float(s["position_error_m"]) for s in found]
    strength = [float(s["strength_error_rel"]) for s in found]
    out: dict[str, Any] = {
        "sources": len(sources),
        "recall": len(found) / len(sources) if sources else None,
        "position_error_m_p50": _quantile(pos, 0.5),
        "position_error_m_p95": _quantile(pos, 0.95),
        "strength_error_rel_p50": _quantile(strength, 0.5),
        "strength_error_rel_p95": _quantile(strength, 0.95),
        "coverage_2sigma": (
            sum(bool(s["inside_2sigma"]) for s in sources) / len(sources) if sources else None
        ),
        "coverage_2sigma_found": (
            sum(bool(s["inside_2sigma"]) for s in found) / len(found) if found else None
        ),
        "strength_coverage_2sigma_found": (
            sum(bool(s["strength_inside_2sigma"]) for s in found) / len(found) if found else None
        ),
    }
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="amber bench characterisation", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--n", type=int, default=None, help="scenarios (200; --calibrate 40)")
    parser.add_argument(
        "--seed0",
        type=int,
        default=None,
        help=f"first scenario seed (0; --calibrate {CALIBRATION_SEED0}: scored seeds lie "
        f"below {CALIBRATION_SEED0}, calibration seeds from it on)",
    )
    parser.add_argument(
        "--calibrate",
        action="store_true",
        help="run (or, with --from-runs, read) calibration scenarios and fit the "
        "estimator's systematic floors to 2σ coverage --target on them",
    )
    parser.add_argument(
        "--target", type=float, default=TARGET_COVERAGE, help="--calibrate's 2σ coverage"
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="with --runs-out: skip the seeds already in that file, report over all of them",
    )
    parser.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--no-followup", action="store_true", help="survey only")
    parser.add_argument(
        "--mode", choices=("sweep", "stop"), default="sweep", help="the survey's reading layout"
    )
    parser.add_argument(
        "--followup-overhead-s",
        type=float,
        default=FOLLOWUP_OVERHEAD_S,
        help="sim s a swept follow-up costs beyond its rows",
    )
    parser.add_argument("--station-sigma", type=float, default=0.002, help="m")
    parser.add_argument("--point-sigma", type=float, default=0.001, help="m")
    parser.add_argument(
        "--world", nargs="+", default=None, help="score these world files (all walls) instead"
    )
    parser.add_argument(
        "--heights", type=float, nargs="+", default=None, help="the spec's rows, m (default: band)"
    )
    parser.add_argument(
        "--runs-out", default=None, help="append each scenario's result as a JSON line here"
    )
    parser.add_argument(
        "--from-runs", default=None, help="summarise the JSON lines of an earlier --runs-out"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(list(argv) if argv is not None else None)
    if args.n is None:
        args.n = 40 if args.calibrate else 200
    if args.seed0 is None:
        args.seed0 = CALIBRATION_SEED0 if args.calibrate else 0
    if args.from_runs:
        done = _load_runs(args.from_runs)
        _check_seeds(parser, [r["seed"] for r in done], args.calibrate)
        return _report(done, args, math.nan)
    if args.world:
        worlds = {}
        for path in args.world:
            one = run_world(
                load_world(path),
                seed=args.seed0,
                followup=not args.no_followup,
                station_sigma=args.station_sigma,
                point_sigma=args.point_sigma,
                heights=args.heights,
                mode=args.mode,
                followup_overhead_s=args.followup_overhead_s,
            )
            one["followup_sim_s_per_source"] = one["followup_sim_s"] / max(len(one["sources"]), 1)
            worlds[path] = one
        print(json.dumps(worlds, indent=None if args.json else 2))
        return 0
    seeds = list(range(args.seed0, args.seed0 + args.n))
    _check_seeds(parser, seeds, args.calibrate)
    runs: list[dict[str, Any]] = []
    if args.resume:
        if not args.runs_out:
            parser.error("--resume needs --runs-out")
        wanted = set(seeds)
        runs = [r for r in _load_runs(args.runs_out) if r["seed"] in wanted]
        have = {r["seed"] for r in runs}
        seeds = [s for s in seeds if s not in have]
    started = time.perf_counter()
    kwargs = {
        "followup": not args.no_followup,
        "station_sigma": args.station_sigma,
        "point_sigma": args.point_sigma,
        "heights": args.heights,
        "mode": args.mode,
        "followup_overhead_s": args.followup_overhead_s,
    }
    jobs = [(seed, kwargs) for seed in seeds]
    log = open(args.runs_out, "a", encoding="utf-8") if args.runs_out else None  # noqa: SIM115
    try:
        if args.jobs > 1:
            with ProcessPoolExecutor(args.jobs) as pool:
                for run in pool.map(_run_one, jobs):
                    runs.append(run)
                    if log:
                        log.write(json.dumps(run) + "\n")
                        log.flush()
        else:
            for job in jobs:
                runs.append(_run_one(job))
                if log:
                    log.write(json.dumps(runs[-1]) + "\n")
                    log.flush()
    finally:
        if log:
            log.close()
    return _report(runs, args, time.perf_counter() - started)


def _load_runs(path: str) -> list[dict[str, Any]]:
    """The runs of a ``--runs-out`` file (a seed's last line if it ran twice)."""
    by_seed: dict[int, dict[str, Any]] = {}
    if os.path.exists(path):
        with open(path, encoding="utf-8") as lines:
            for line in lines:
                if line.strip():
                    run = json.loads(line)
                    by_seed[int(run["seed"])] = run
    return [by_seed[k] for k in sorted(by_seed)]


def _check_seeds(parser: argparse.ArgumentParser, seeds: Sequence[int], calibrate: bool) -> None:
    """Keep the calibration and scored sets apart."""
    if calibrate and any(s < CALIBRATION_SEED0 for s in seeds):
        parser.error(f"calibration seeds start at {CALIBRATION_SEED0} (the scored set's lie below)")
    if not calibrate and any(s >= CALIBRATION_SEED0 for s in seeds):
        parser.error(f"seeds from {CALIBRATION_SEED0} on are the calibration set: use --calibrate")


def calibration(runs: Sequence[dict[str, Any]], target: float) -> dict[str, Any]:
    """The floors fitted on every run's sources, and as a check, fitted on the first half
    of the seeds and applied to the second."""
    sources = [s for r in runs for s in r["sources"]]
    fitted = fit_floors(sources, target)
    ordered = sorted(runs, key=lambda r: r["seed"])
    half = len(ordered) // 2
    if half:
        first = [s for r in ordered[:half] for s in r["sources"]]
        second = [s for r in ordered[half:] for s in r["sources"]]
        on_first = fit_floors(first, target)
        fitted["split_check"] = {
            "fit_seeds": [ordered[0]["seed"], ordered[half - 1]["seed"]],
            "check_seeds": [ordered[half]["seed"], ordered[-1]["seed"]],
            "systematic_position_sigma": on_first["systematic_position_sigma"],
            "systematic_strength_rel": on_first["systematic_strength_rel"],
            "check": coverage(
                second,
                on_first["systematic_position_sigma"],
                on_first["systematic_strength_rel"],
            ),
        }
    return fitted


def _report(runs: list[dict[str, Any]], args: argparse.Namespace, total: float) -> int:
    """Print the figures of ``runs``."""
    sources = [s for r in runs for s in r["sources"]]
    pairs = [
        s
        for s in sources
        if "close_pair" in s["categories"] and (s["pair_separation_m"] or 0.0) >= 0.25
    ]
    per_source_followup = [r["followup_sim_s"] / max(len(r["sources"]), 1) for r in runs]
    result: dict[str, Any] = {
        "scenarios": len(runs),
        "mode": getattr(args, "mode", None),
        "followup": not args.no_followup,
        "seeds": [min(r["seed"] for r in runs), max(r["seed"] for r in runs)],
        "overall": summarise(runs),
        "false_per_scenario": sum(r["false"] for r in runs) / len(runs),
        "close_pair_recall": (sum(bool(s["found"]) for s in pairs) / len(pairs) if pairs else None),
        "close_pair_sources_25cm_plus": len(pairs),
        "followup_sim_s_per_source_p50": statistics.median(per_source_followup),
        "followup_sim_s_per_source_mean": statistics.fmean(per_source_followup),
        "by_category": {
            name: summarise(runs, name)
            for name in ("close_pair", "deep_or_attenuating", "corner", "weak")
        },
        "fit_s_median": statistics.median(r["fit_s"] for r in runs),
        "wall_s": total,
        "floors": [
            json.loads(f)
            for f in sorted({json.dumps(r.get("floors"), sort_keys=True) for r in runs})
        ],
        "runs": runs,
    }
    if all("position_covariance_fisher" in s for s in sources if s["found"]):
        # The same sources scored by their Fisher covariance alone (no floors).
        result["without_floors"] = coverage(sources, 0.0, 0.0)
    if getattr(args, "calibrate", False):
        result["calibration"] = calibration(runs, args.target)
    if args.json:
        print(json.dumps(result))
    else:
        brief = {k: v for k, v in result.items() if k != "runs"}
        print(json.dumps(brief, indent=2))
    return 0


def _run_one(job: tuple[int, dict[str, Any]]) -> dict[str, Any]:
    seed, kwargs = job
    return run_scenario(seed, **kwargs)


if __name__ == "__main__":
    raise SystemExit(main())
