"""Mission reports: summary.json, measurements.csv, wall heatmaps, top view.

Everything is derived from the results store (rows, plan, base poses) plus the map and
the source estimate; nothing is merged or split by hand. Heatmaps are split by the
``wall_id`` each row carries. Plots are drawn on :class:`matplotlib.figure.Figure`
objects rendered by the Agg canvas: no display, no pyplot global state (thread-safe
inside the node).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.ticker import LogFormatter
from numpy.typing import NDArray
from scipy.interpolate import RBFInterpolator
from scipy.optimize import linear_sum_assignment

from amber.services.scan_mission.estimate import Estimate
from amber.services.scan_mission.report_html import write_report_html
from amber.services.scan_mission.scan_points import Wall
from amber.services.scan_mission.stations import GridMap, RoomPlan
from amber.services.scan_mission.store import ResultsStore

FloatArray = NDArray[np.float64]

CSV_COLUMNS = (
    "seq",
    "wall_id",
    "x",
    "y",
    "z",
    "u",
    "v",
    "dose_rate_usv_h",
    "counts",
    "dwell_s",
    "stamp",
    "status",
    "reason",
)
"""measurements.csv columns: the documented columns plus ``reason`` (why a point is not measured)."""


@dataclass(frozen=True)
class ReportFiles:
    """Paths of the written report files."""

    summary: Path
    measurements: Path
    heatmaps: list[Path]
    top_view: Path
    html: Path | None = None
    readings: Path | None = None


def wall_coverage(
    rows: Sequence[Mapping[str, Any]], wall: Wall, spacing: float, standoff: float = 0.0
) -> float:
    """Share of the wall's length a measured column covers (0–1).

    A column covers ``max(spacing / 2, standoff)`` either side: half the way to its
    neighbours, and at least the strip the detector sees at ≥ half its on-axis response
    (``1/(s² + x²)`` halves at ``x = s``) — which includes the corner strips the
    detector cannot face squarely.
    """
    us = sorted(
        {float(r["u"]) for r in rows if r["wall_id"] == wall.wall_id and r["status"] == "measured"}
    )
    if not us or wall.length <= 0:
        return 0.0
    covered = 0.0
    half = max(spacing / 2, standoff)
    start, end = max(0.0, us[0] - half), min(wall.length, us[0] + half)
    for u in us[1:]:
        lo, hi = max(0.0, u - half), min(wall.length, u + half)
        if lo <= end:
            end = max(end, hi)
        else:
            covered += end - start
            start, end = lo, hi
    covered += end - start
    return min(1.0, covered / wall.length)


@dataclass(frozen=True)
class WallSamples:
    """Measurements seen on one wall, projected onto its face (the seed's eq. 4.10: the
    detector centre's along-wall coordinate and height; the distance from the face is
    kept to tell wall readings from others).

    Attributes:
        u0, v0, u1, v1: Projected start and end of each reading's path (equal for a
            stop-and-measure reading), m.
        distance: Distance of the reading's mid-point from the face, m (+ into the room).
        dose: Dose rate of the reading, µSv/h.
    """

    u0: FloatArray
    v0: FloatArray
    u1: FloatArray
    v1: FloatArray
    distance: FloatArray
    dose: FloatArray

    @property
    def u(self) -> FloatArray:
        """Mid-window along-wall coordinate, m."""
        return np.asarray(0.5 * (self.u0 + self.u1), dtype=np.float64)

    @property
    def v(self) -> FloatArray:
        """Mid-window height, m."""
        return np.asarray(0.5 * (self.v0 + self.v1), dtype=np.float64)

    def __len__(self) -> int:
        return len(self.dose)


def measured_paths(
    rows: Sequence[Mapping[str, Any]], readings: Sequence[Mapping[str, Any]]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Start and end detector positions (N, 3) in ``map`` and the dose of every measurement:
    the sweep readings if there are any, else the measured point rows (start = end)."""
    if readings:
        start = np.array([[r["x0"], r["y0"], r["z0"]] for r in readings], dtype=np.float64)
        end = np.array([[r["x1"], r["y1"], r["z1"]] for r in readings], dtype=np.float64)
        dose = np.array([r["dose_rate_usv_h"] for r in readings], dtype=np.float64)
        return start, end, dose
    measured = [r for r in rows if r["status"] == "measured"]
    xyz = np.array([[r["x"], r["y"], r["z"]] for r in measured], dtype=np.float64).reshape(-1, 3)
    dose = np.array([r["dose_rate_usv_h"] for r in measured], dtype=np.float64)
    return xyz, xyz.copy(), dose


def wall_samples(
    wall: Wall,
    start: FloatArray,
    end: FloatArray,
    dose: FloatArray,
    *,
    max_distance: float,
    margin: float = 0.10,
) -> WallSamples:
    """The measurements (paths ``start`` → ``end``, ``map``) that see ``wall`` squarely:
    mid-point between the face and ``max_distance`` m in front of it and within ``margin``
    of its ends, projected onto the face."""
    start = np.asarray(start, dtype=np.float64).reshape(-1, 3)
    end = np.asarray(end, dtype=np.float64).reshape(-1, 3)
    origin = np.asarray(wall.start)

    def project(p: FloatArray) -> tuple[FloatArray, FloatArray]:
        rel = p[:, :2] - origin
        return rel @ wall.direction, rel @ wall.normal

    u0, d0 = project(start)
    u1, d1 = project(end)
    um, dm = 0.5 * (u0 + u1), 0.5 * (d0 + d1)
    keep = (dm >= -0.02) & (dm <= max_distance) & (um >= -margin) & (um <= wall.length + margin)
    return WallSamples(
        u0[keep], start[keep, 2], u1[keep], end[keep, 2], dm[keep], np.asarray(dose)[keep]
    )


def coverage_cells(
    length: float, band: tuple[float, float], cell: float
) -> tuple[FloatArray, FloatArray]:
    """Centres (u, v) of the ≈ ``cell``-sized cells tiling a wall's length × the band, m."""
    nu = max(1, round(length / cell))
    nv = max(1, round((band[1] - band[0]) / cell))
    us = (np.arange(nu) + 0.5) * length / nu
    vs = band[0] + (np.arange(nv) + 0.5) * (band[1] - band[0]) / nv
    gu, gv = np.meshgrid(us, vs)
    return gu.ravel(), gv.ravel()


def covered_cells(
    samples: WallSamples, cu: FloatArray, cv: FloatArray, radius: float
) -> NDArray[np.bool_]:
    """Per cell centre: some measurement's projected path passes within ``radius`` m."""
    out = np.zeros(len(cu), dtype=bool)
    if not len(samples) or not len(cu):
        return out
    a = np.column_stack([samples.u0, samples.v0])
    ab = np.column_stack([samples.u1, samples.v1]) - a
    length2 = np.maximum(np.sum(ab * ab, axis=1), 1e-18)
    # Cells against samples in chunks: a whole wall is a few thousand of each.
    for lo in range(0, len(cu), 256):
        c = np.column_stack([cu[lo : lo + 256], cv[lo : lo + 256]])
        ac = c[:, None, :] - a[None, :, :]
        t = np.clip(np.sum(ac * ab[None], axis=2) / length2[None], 0.0, 1.0)
        nearest = a[None] + t[:, :, None] * ab[None]
        d2 = np.sum((c[:, None, :] - nearest) ** 2, axis=2)
        out[lo : lo + 256] = np.any(d2 <= radius * radius, axis=1)
    return out


def area_coverage(
    samples: WallSamples,
    length: float,
    band: tuple[float, float],
    *,
    cell: float = 0.10,
    radius: float = 0.075,
) -> tuple[int, int]:
    """(covered, total) cells of ``cell`` × ``cell`` m over the wall's length and the band:
    a cell is covered if a measurement (its path, for a sweep reading) passes within
    ``radius`` of its centre."""
    cu, cv = coverage_cells(length, band, cell)
    return int(np.count_nonzero(covered_cells(samples, cu, cv, radius))), len(cu)


def section_gaps(rows: Sequence[Mapping[str, Any]], plan: RoomPlan) -> float:
    """Largest along-wall gap between measured columns of consecutive stations, m.

    A gap over points that were skipped or unreachable is not a section gap (those are
    reported as such); only measured neighbours from different stations count.
    """
    station_of = {pid: s.index for s in plan.stations for pid in s.point_ids}
    worst = 0.0
    for wall in plan.walls:
        mine = sorted(
            (float(r["u"]), r["status"] == "measured", station_of.get(int(r["point_id"]), -1))
            for r in rows
            if r["wall_id"] == wall.wall_id
        )
        previous: tuple[float, int] | None = None
        for u, measured, station in mine:
            if not measured:
                previous = None
                continue
            if previous is not None and previous[1] != station:
                worst = max(worst, u - previous[0])
            previous = (u, station)
    return worst


def match_sources(
    estimated: Sequence[tuple[float, float, float]],
    true: Sequence[tuple[float, float, float]],
    *,
    max_error: float = 0.5,
) -> dict[str, Any]:
    """Pair estimated with true source positions (Hungarian on distance).

    Returns errors per true source (``None`` if unmatched within ``max_error`` m), the
    number of false sources (estimates paired with nothing) and the worst error.
    """
    if not true:
        return {"errors_m": [], "false_sources": len(estimated), "missed": 0, "max_error_m": 0.0}
    if not estimated:
        return {
            "errors_m": [None] * len(true),
            "false_sources": 0,
            "missed": len(true),
            "max_error_m": math.inf,
        }
    cost = np.array([[math.dist(e, t) for t in true] for e in estimated])
    rows, cols = linear_sum_assignment(cost)
    errors: list[float | None] = [None] * len(true)
    used = set()
    for r, c in zip(rows, cols, strict=True):
        if cost[r, c] <= max_error:
            errors[c] = float(cost[r, c])
            used.add(int(r))
    found = [e for e in errors if e is not None]
    return {
        "errors_m": errors,
        "false_sources": len(estimated) - len(used),
        "missed": errors.count(None),
        "max_error_m": max(found) if found and len(found) == len(true) else math.inf,
    }


def evaluate_sources(estimate: Estimate | None, world_path: str | Path) -> dict[str, Any]:
    """Score an estimate against a world file's true sources (evaluation only: the
    pipeline never reads sources; this is what the demo and the benchmark report)."""
    from amber.common.world import load_world

    world = load_world(world_path)
    truth = world.source_points()
    found = [s.position for s in estimate.sources] if estimate else []
    match = match_sources(found, truth, max_error=0.5)
    # Strength of the estimate matched to each true source (the nearest within the match).
    strength: list[float | None] = []
    for error, true_xyz, source in zip(match["errors_m"], truth, world.sources, strict=True):
        if error is None or estimate is None:
            strength.append(None)
            continue
        near = min(estimate.sources, key=lambda s: abs(math.dist(s.position, true_xyz) - error))
        strength.append(near.dose_rate_1m / source.dose_rate_1m - 1.0)
    known = [abs(v) for v in strength if v is not None]
    return {
        "sources_true": len(truth),
        "sources_found": len(found),
        "source_errors_m": match["errors_m"],
        "source_position_error_m_max": match["max_error_m"],
        "source_strength_errors_rel": strength,
        "source_strength_error_rel_max": max(known) if known and len(known) == len(truth) else None,
        "false_sources": match["false_sources"],
        "missed_sources": match["missed"],
    }


def drive_standoff_errors(
    positions: Sequence[Sequence[float]], world_path: str | Path, standoff: float
) -> dict[str, Any]:
    """Detector standoff error while driving against the world's TRUE wall faces
    (evaluation only): the distance of each true detector position from the nearest face,
    minus the spec's standoff."""
    from amber.common.world import load_world

    faces = load_world(world_path).room.walls()
    if not positions:
        return {}
    xy = np.asarray(positions, dtype=np.float64)[:, :2]
    nearest = np.full(len(xy), np.inf)
    for a, b in faces:
        a_, b_ = np.asarray(a), np.asarray(b)
        ab = b_ - a_
        t = np.clip(((xy - a_) @ ab) / float(ab @ ab), 0.0, 1.0)
        nearest = np.minimum(nearest, np.linalg.norm(xy - (a_ + t[:, None] * ab), axis=1))
    errors = np.abs(nearest - standoff)
    return {
        "drive_samples": len(errors),
        "drive_standoff_error_m_p95": float(np.percentile(errors, 95)),
        "drive_standoff_error_m_max": float(np.max(errors)),
    }


def localisation_errors(base_poses: Sequence[Mapping[str, Any]]) -> dict[str, Any] | None:
    """Localised vs true base pose at the stations (when the sim's ground truth was seen)."""
    pairs = [p for p in base_poses if p.get("true_x") is not None]
    if not pairs:
        return None
    position = [
        math.hypot(float(p["x"]) - float(p["true_x"]), float(p["y"]) - float(p["true_y"]))
        for p in pairs
    ]
    yaw = [abs(math.remainder(float(p["yaw"]) - float(p["true_yaw"]), 2 * math.pi)) for p in pairs]
    return {
        "stations_with_truth": len(pairs),
        "station_position_error_m": max(position),
        "station_position_error_m_median": float(np.median(position)),
        "station_yaw_error_rad": max(yaw),
    }


def write_report(
    store: ResultsStore,
    mission_id: str,
    out_dir: str | Path,
    *,
    grid: GridMap | None = None,
    estimate: Estimate | None = None,
    world: str = "",
    evaluation: Mapping[str, Any] | None = None,
) -> ReportFiles:
    """Write every report file of a mission into ``out_dir`` (created)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    header = store.mission(mission_id)
    plan = store.plan(mission_id)
    rows = store.rows(mission_id)
    readings = store.readings(mission_id)
    followups = store.followups(mission_id)
    counts = store.counts(mission_id)
    spacing = header.spec.spacing
    sources = estimate.sources if estimate else []
    band = plan.band or _band_of(plan)
    # The survey's readings make the heatmaps and the coverage; the follow-ups' (closer
    # and farther than the standoff) are drawn on top, not mixed into the surface.
    survey = [r for r in readings if r.get("followup") is None]
    extra = [r for r in readings if r.get("followup") is not None]
    start, end, dose = measured_paths(rows, survey)
    near = header.spec.standoff + SAMPLE_DISTANCE_MARGIN
    samples = {w.wall_id: wall_samples(w, start, end, dose, max_distance=near) for w in plan.walls}
    f_start, f_end, f_dose = measured_paths([], extra)
    followup_samples = {
        w.wall_id: wall_samples(w, f_start, f_end, f_dose, max_distance=FOLLOWUP_MAX_DISTANCE)
        for w in plan.walls
    }
    scanned = _scanned_walls(plan, header.spec.walls)
    area = {
        w.wall_id: area_coverage(samples[w.wall_id], w.length, band)
        for w in plan.walls
        if w.wall_id in scanned
    }
    covered_total = sum(c for c, _ in area.values())
    cells_total = sum(n for _, n in area.values())
    summary: dict[str, Any] = {
        "mission_id": mission_id,
        "world": world or header.spec.world,
        "status": header.state,
        "points": {
            "planned": counts.planned,
            "measured": counts.measured,
            "unreachable": counts.unreachable,
            "skipped": counts.skipped,
        },
        "walls": [
            {
                "id": w.wall_id,
                "start": list(w.start),
                "end": list(w.end),
                "length": w.length,
                "points_measured": sum(
                    1 for r in rows if r["wall_id"] == w.wall_id and r["status"] == "measured"
                ),
                "coverage": wall_coverage(rows, w, spacing, header.spec.standoff),
                "area_coverage": (area[w.wall_id][0] / area[w.wall_id][1])
                if w.wall_id in area
                else None,
            }
            for w in plan.walls
        ],
        "area_coverage": {
            "overall": covered_total / cells_total if cells_total else 0.0,
            "per_wall": {
                str(wid): covered / total if total else 0.0
                for wid, (covered, total) in area.items()
            },
            "cell_m": 0.10,
            "radius_m": 0.075,
            "band": list(band),
            "area_m2": sum(w.length for w in plan.walls if w.wall_id in scanned)
            * (band[1] - band[0]),
        },
        "band": list(band),
        "heights": list(plan.heights) or sorted({p.v for p in plan.points}),
        "readings": len(readings),
        "blocked_parts": [
            {"wall_id": b.wall_id, "u_start": b.u_start, "u_end": b.u_end, "reason": b.reason}
            for b in plan.blocked_parts
        ],
        "sources": [
            {
                "position": list(s.position),
                "dose_rate_1m": s.dose_rate_1m,
                "uncertainty": {
                    "position_sigma_m": list(s.position_sigma),
                    "position_m": s.position_uncertainty,
                    "dose_rate_1m": s.dose_rate_1m_sigma,
                },
                "wall_id": s.wall_id,
                "depth_m": s.depth,
            }
            for s in sources
        ],
        "background_usv_h": estimate.background if estimate else None,
        "section_gap_m_max": section_gaps(rows, plan),
        "sim_duration_s": header.sim_elapsed,
        "wall_duration_s": header.wall_elapsed,
        "spec": {
            "walls": header.spec.walls,
            "goal": header.spec.goal,
            "spacing": spacing,
            "heights": header.spec.heights,
            "row_pitch": header.spec.row_pitch,
            "band": header.spec.band,
            "mode": header.spec.mode,
            "sweep_speed": header.spec.sweep_speed,
            "standoff": header.spec.standoff,
            "overlap": header.spec.overlap,
            "dwell": header.spec.dwell,
            "followups": header.spec.followups,
        },
        "time_budget_s": store.time_budget(mission_id),
        "followups": [
            {
                "followup": int(f["followup"]),
                "round": int(f["round"]),
                "wall_id": int(f["wall_id"]),
                "u": float(f["u"]),
                "z": float(f["z"]),
                "points": int(f["points"]),
                "readings": int(f["readings"]),
                "state": str(f["state"]),
                "reason": str(f["reason"]),
                "sim_s": float(f["sim_s"]),
            }
            for f in followups
        ],
        "followup_sim_s": sum(
            v for k, v in store.time_budget(mission_id).items() if k.startswith("followup_")
        ),
        "followup_readings": sum(1 for r in readings if r.get("followup") is not None),
    }
    localisation = localisation_errors(store.base_poses(mission_id))
    if evaluation is not None or localisation is not None:
        summary["evaluation"] = {**(localisation or {}), **(dict(evaluation) if evaluation else {})}
    summary_path = out / "summary.json"
    summary_path.write_text(
        json.dumps(_finite(summary), indent=2, default=_json_default) + "\n", encoding="utf-8"
    )
    csv_path = out / "measurements.csv"
    with csv_path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_COLUMNS)
        for r in rows:
            writer.writerow(["" if r[c] is None else r[c] for c in CSV_COLUMNS])
    readings_path: Path | None = None
    if readings:
        readings_path = out / "readings.csv"
        with readings_path.open("w", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            writer.writerow(READINGS_COLUMNS)
            for r in readings:
                writer.writerow(
                    [json.dumps(r[c]) if isinstance(r[c], list) else r[c] for c in READINGS_COLUMNS]
                )
    heatmaps = [
        wall_heatmap(
            out / f"wall_{w.wall_id}.png",
            w,
            samples[w.wall_id],
            rows,
            plan,
            sources,
            band,
            followups,
            followup_samples[w.wall_id],
        )
        for w in plan.walls
        if any(r["wall_id"] == w.wall_id for r in rows)
        or any(p.wall_id == w.wall_id for p in plan.points)
    ]
    top = _top_view(out / "top_view.png", plan, rows, store.base_poses(mission_id), grid, sources)
    page = write_report_html(
        out / "report.html", summary_path, rows, top_view=top, heatmaps=heatmaps
    )
    return ReportFiles(summary_path, csv_path, heatmaps, top, page, readings_path)


#: Follow-up readings up to this far from a wall are drawn on its heatmap, m.
FOLLOWUP_MAX_DISTANCE = 0.35

#: Half side of a follow-up's outline on the heatmaps, m (the default grid's half width).
FOLLOWUP_OUTLINE_HALF_WIDTH = 0.08

#: Measurements up to this far beyond the standoff count as seeing a wall squarely, m.
SAMPLE_DISTANCE_MARGIN = 0.10

READINGS_COLUMNS = (
    "seq",
    "station",
    "wall_id",
    "stamp",
    "dwell_s",
    "counts",
    "dose_rate_usv_h",
    "x0",
    "y0",
    "z0",
    "x1",
    "y1",
    "z1",
    "qx",
    "qy",
    "qz",
    "qw",
    "joints0",
    "joints1",
    "base_x",
    "base_y",
    "base_yaw",
)
"""readings.csv columns: each sweep reading with the detector's path over its window
(start ``x0 y0 z0``, end ``x1 y1 z1``, ``map``), its orientation (quaternion) and the
measured joints at both ends (JSON lists, rad)."""


def _band_of(plan: RoomPlan) -> tuple[float, float]:
    """The band of a plan stored before bands existed: its rows ± half a row gap."""
    heights = sorted({p.v for p in plan.points}) or [0.0]
    gaps = [b - a for a, b in itertools.pairwise(heights)]
    half = (min(gaps) if gaps else 0.10) / 2
    return heights[0] - half, heights[-1] + half


def _scanned_walls(plan: RoomPlan, walls: Any) -> set[int]:
    """Ids of the walls a mission set out to scan."""
    if walls == "all":
        return {w.wall_id for w in plan.walls}
    return {int(w) for w in walls}


def _finite(value: Any) -> Any:
    """``value`` with every non-finite float replaced by ``None`` (JSON has no inf/NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _json_default(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def wall_heatmap_figure(
    wall: Wall,
    samples: WallSamples,
    rows: Sequence[Mapping[str, Any]],
    plan: RoomPlan,
    sources: Sequence[Any],
    band: tuple[float, float] | None = None,
    followups: Sequence[Mapping[str, Any]] = (),
    followup_samples: WallSamples | None = None,
) -> Figure:
    """Heatmap of one wall in (u, v) from the measured detector positions projected on
    the face: RBF-interpolated log dose, the measurements (survey and follow-up), the
    follow-up scans' grids (outlined, numbered), the points not measured (planned
    positions) and the estimated sources. Reusable (e.g. an HTML report)."""
    mine = [r for r in rows if r["wall_id"] == wall.wall_id]
    unmeasured = [r for r in mine if r["status"] != "measured"]
    planned_ids = {int(r["point_id"]) for r in mine}
    pending = [
        p for p in plan.points if p.wall_id == wall.wall_id and p.point_id not in planned_ids
    ]
    fig = Figure(figsize=(max(6.0, min(16.0, wall.length * 2.0)), 3.8))
    ax = fig.subplots()
    heights = [p.v for p in plan.points if p.wall_id == wall.wall_id] or [0.0, 2.0]
    lo = min([*heights, *(band or ())])
    hi = max([*heights, *(band or ())])
    v_lo, v_hi = lo - 0.10, hi + 0.10
    uv, dose = _binned(samples)
    if len(uv) >= 3:
        gu, gv = np.meshgrid(np.linspace(0.0, wall.length, 300), np.linspace(v_lo, v_hi, 80))
        grid_points = np.column_stack([gu.ravel(), gv.ravel()])
        # Interpolate log dose (µSv/h spans decades); thin-plate RBF as in the seed, with
        # light smoothing for the Poisson noise. Neighbour-limited for large walls.
        kwargs: dict[str, Any] = {"kernel": "thin_plate_spline", "smoothing": 1e-3}
        if len(uv) > 400:
            kwargs["neighbors"] = 60
        # One measured row (or column) is degenerate in 2D: interpolate along the other axis.
        axes = [k for k in (0, 1) if np.ptp(uv[:, k]) > 1e-9]
        try:
            values = RBFInterpolator(uv[:, axes], np.log10(dose), **kwargs)(
                grid_points[:, axes]
            ).reshape(gu.shape)
            image = 10.0**values
            mesh = ax.pcolormesh(
                gu,
                gv,
                image,
                shading="auto",
                cmap="inferno",
                norm=LogNorm(vmin=max(dose.min(), 1e-3), vmax=dose.max()),
            )
            # Plain-number log ticks: the default 10^x labels go through mathtext (slow).
            bar = fig.colorbar(mesh, ax=ax, label="dose rate µSv/h")
            bar.ax.yaxis.set_major_formatter(LogFormatter(labelOnlyBase=False))
            bar.ax.yaxis.set_minor_formatter(
                LogFormatter(labelOnlyBase=False, minor_thresholds=(2, 0.5))
            )
        except (np.linalg.LinAlgError, ValueError):
            pass  # degenerate layout (e.g. one column): points only
    if len(samples):
        ax.scatter(
            samples.u,
            samples.v,
            s=6 if len(samples) < 1000 else 1,
            c="white",
            edgecolors="black" if len(samples) < 1000 else "none",
            linewidths=0.3,
            label="measured (detector position)",
        )
    if band is not None:
        for edge in band:
            ax.axhline(edge, color="tab:cyan", lw=0.8, ls="--")
    if unmeasured:
        ax.scatter(
            [float(r["u"]) for r in unmeasured],
            [float(r["v"]) for r in unmeasured],
            marker="x",
            s=30,
            c="red",
            label="unreachable / skipped",
        )
    if pending:
        ax.scatter(
            [p.u for p in pending],
            [p.v for p in pending],
            marker="o",
            s=12,
            facecolors="none",
            edgecolors="gray",
            label="not yet measured",
        )
    if followup_samples is not None and len(followup_samples):
        ax.scatter(
            followup_samples.u,
            followup_samples.v,
            s=1,
            c="lime",
            label="follow-up readings",
        )
    for f in followups:
        if int(f["wall_id"]) != wall.wall_id:
            continue
        half = FOLLOWUP_OUTLINE_HALF_WIDTH
        ax.add_patch(
            Rectangle(
                (float(f["u"]) - half, float(f["z"]) - half),
                2 * half,
                2 * half,
                fill=False,
                edgecolor="lime",
                lw=1.0,
                ls="-" if f["state"] == "done" else ":",
                label="follow-up scan",
            )
        )
        ax.annotate(
            f"F{int(f['followup']) + 1}",
            (float(f["u"]) - half, float(f["z"]) + half),
            textcoords="offset points",
            xytext=(0, 2),
            fontsize=6,
            color="lime",
        )
    for s in sources:
        if s.wall_id == wall.wall_id:
            ax.scatter(
                [s.u],
                [s.z],
                marker="*",
                s=160,
                c="cyan",
                edgecolors="black",
                label="estimated source",
            )
            ax.annotate(
                f"{s.dose_rate_1m:.2f} µSv/h@1m",
                (s.u, s.z),
                textcoords="offset points",
                xytext=(6, 6),
                fontsize=7,
                color="cyan",
            )
    ax.set_xlim(0.0, wall.length)
    ax.set_ylim(v_lo, v_hi)
    ax.set_xlabel(f"along wall {wall.wall_id} from ({wall.start[0]:.2f}, {wall.start[1]:.2f}) [m]")
    ax.set_ylabel("height [m]")
    ax.set_title(
        f"wall {wall.wall_id}: {len(samples)} measurements, {len(unmeasured)} points not measured"
    )
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    if unique:
        ax.legend(unique.values(), unique.keys(), loc="upper right", fontsize=7)
    # Fixed margins instead of tight_layout (which re-measures every tick label).
    fig.subplots_adjust(left=0.09, right=0.97, bottom=0.14, top=0.9)
    return fig


def wall_heatmap(
    path: Path,
    wall: Wall,
    samples: WallSamples,
    rows: Sequence[Mapping[str, Any]],
    plan: RoomPlan,
    sources: Sequence[Any],
    band: tuple[float, float] | None = None,
    followups: Sequence[Mapping[str, Any]] = (),
    followup_samples: WallSamples | None = None,
) -> Path:
    """:func:`wall_heatmap_figure` saved as a PNG at ``path``."""
    figure = wall_heatmap_figure(
        wall, samples, rows, plan, sources, band, followups, followup_samples
    )
    figure.savefig(path, dpi=110)
    return path


def _binned(samples: WallSamples, cell: float = 0.04) -> tuple[FloatArray, FloatArray]:
    """Mid positions and doses averaged (in log) over ``cell``-sized bins: thousands of
    sweep readings cost the RBF fit far more than they add to a picture at this scale."""
    if not len(samples):
        return np.zeros((0, 2)), np.zeros(0)
    uv = np.column_stack([samples.u, samples.v])
    log_dose = np.log10(np.maximum(samples.dose, 1e-4))
    keys = np.floor(uv / cell).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, np.column_stack([uv, log_dose]))
    mean = sums / counts[:, None]
    return mean[:, :2], 10.0 ** mean[:, 2]


def _top_view(
    path: Path,
    plan: RoomPlan,
    rows: Sequence[Mapping[str, Any]],
    base_poses: Sequence[Mapping[str, Any]],
    grid: GridMap | None,
    sources: Sequence[Any],
) -> Path:
    """Map, walls, base path, scan points and estimated sources seen from above."""
    fig = Figure(figsize=(8, 7))
    ax = fig.subplots()
    if grid is not None:
        h, w = grid.cells.shape
        shade = np.where(grid.cells < 0, 0.8, 1.0 - np.clip(grid.cells, 0, 100) / 100.0)
        o = grid.origin
        # Axis-aligned origin assumed for drawing (rotated map origins are rare).
        ax.imshow(
            shade,
            cmap="gray",
            vmin=0,
            vmax=1,
            origin="lower",
            extent=(o.x, o.x + w * grid.resolution, o.y, o.y + h * grid.resolution),
        )
    for wall in plan.walls:
        ax.plot([wall.start[0], wall.end[0]], [wall.start[1], wall.end[1]], color="tab:blue", lw=2)
        mid = (np.asarray(wall.start) + np.asarray(wall.end)) / 2 + 0.15 * wall.normal
        ax.annotate(str(wall.wall_id), mid, color="tab:blue", fontsize=9, ha="center")
    if base_poses:
        xs = [float(p["x"]) for p in base_poses]
        ys = [float(p["y"]) for p in base_poses]
        ax.plot(xs, ys, "-o", color="tab:green", ms=3, lw=1, label="base path (stations)")
        for p in base_poses:
            ax.arrow(
                float(p["x"]),
                float(p["y"]),
                0.2 * math.cos(float(p["yaw"])),
                0.2 * math.sin(float(p["yaw"])),
                head_width=0.05,
                color="tab:green",
            )
    else:
        ax.plot(
            [s.pose.x for s in plan.stations],
            [s.pose.y for s in plan.stations],
            "--",
            color="tab:green",
            lw=1,
            label="planned stations",
        )
    measured = [r for r in rows if r["status"] == "measured"]
    failed = [r for r in rows if r["status"] != "measured"]
    if measured:
        ax.scatter(
            [float(r["x"]) for r in measured],
            [float(r["y"]) for r in measured],
            s=3,
            c="tab:orange",
            label="measured points",
        )
    if failed:
        ax.scatter(
            [float(r["x"]) for r in failed],
            [float(r["y"]) for r in failed],
            s=14,
            marker="x",
            c="red",
            label="unreachable / skipped",
        )
    for s in sources:
        ax.scatter(
            [s.position[0]],
            [s.position[1]],
            marker="*",
            s=200,
            c="magenta",
            edgecolors="black",
            zorder=5,
        )
        ax.annotate(
            f"{s.dose_rate_1m:.2f}",
            (s.position[0], s.position[1]),
            textcoords="offset points",
            xytext=(6, -10),
            fontsize=8,
            color="magenta",
        )
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (map)")
    ax.set_ylabel("y [m] (map)")
    ax.set_title("top view")
    ax.legend(loc="best", fontsize=7)
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.08, top=0.94)
    fig.savefig(path, dpi=110)
    return path
