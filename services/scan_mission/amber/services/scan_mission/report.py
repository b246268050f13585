"""Mission reports: summary.json, measurements.csv, wall heatmaps, top view.

Everything is derived from the results store (rows, plan, base poses) plus the map and
the source estimate; nothing is merged or split by hand. Heatmaps are split by the
``wall_id`` each row carries. Plots are drawn on :class:`matplotlib.figure.Figure`
objects rendered by the Agg canvas: no display, no pyplot global state (thread-safe
inside the node).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.ticker import LogFormatter
from scipy.interpolate import RBFInterpolator
from scipy.optimize import linear_sum_assignment

from amber.services.scan_mission.estimate import Estimate
from amber.services.scan_mission.report_html import write_report_html
from amber.services.scan_mission.scan_points import Wall
from amber.services.scan_mission.stations import GridMap, RoomPlan
from amber.services.scan_mission.store import ResultsStore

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

    truth = load_world(world_path).source_points()
    found = [s.position for s in estimate.sources] if estimate else []
    match = match_sources(found, truth, max_error=0.5)
    return {
        "sources_true": len(truth),
        "sources_found": len(found),
        "source_errors_m": match["errors_m"],
        "source_position_error_m_max": match["max_error_m"],
        "false_sources": match["false_sources"],
        "missed_sources": match["missed"],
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
    counts = store.counts(mission_id)
    spacing = header.spec.spacing
    sources = estimate.sources if estimate else []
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
            }
            for w in plan.walls
        ],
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
            "standoff": header.spec.standoff,
            "overlap": header.spec.overlap,
            "dwell": header.spec.dwell,
        },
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
    heatmaps = [
        _wall_heatmap(out / f"wall_{w.wall_id}.png", w, rows, plan, sources)
        for w in plan.walls
        if any(r["wall_id"] == w.wall_id for r in rows)
        or any(p.wall_id == w.wall_id for p in plan.points)
    ]
    top = _top_view(out / "top_view.png", plan, rows, store.base_poses(mission_id), grid, sources)
    page = write_report_html(
        out / "report.html", summary_path, rows, top_view=top, heatmaps=heatmaps
    )
    return ReportFiles(summary_path, csv_path, heatmaps, top, page)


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


def _wall_heatmap(
    path: Path,
    wall: Wall,
    rows: Sequence[Mapping[str, Any]],
    plan: RoomPlan,
    sources: Sequence[Any],
) -> Path:
    """Heatmap of one wall in (u, v): RBF-interpolated log dose, points overlaid."""
    mine = [r for r in rows if r["wall_id"] == wall.wall_id]
    measured = [r for r in mine if r["status"] == "measured"]
    unmeasured = [r for r in mine if r["status"] != "measured"]
    planned_ids = {int(r["point_id"]) for r in mine}
    pending = [
        p for p in plan.points if p.wall_id == wall.wall_id and p.point_id not in planned_ids
    ]
    fig = Figure(figsize=(max(6.0, min(16.0, wall.length * 2.0)), 3.8))
    ax = fig.subplots()
    heights = [p.v for p in plan.points if p.wall_id == wall.wall_id] or [0.0, 2.0]
    v_lo, v_hi = min(heights) - 0.15, max(heights) + 0.15
    if len(measured) >= 3:
        uv = np.array([[float(r["u"]), float(r["v"])] for r in measured])
        dose = np.array([max(float(r["dose_rate_usv_h"]), 1e-4) for r in measured])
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
        ax.scatter(
            uv[:, 0], uv[:, 1], s=6, c="white", edgecolors="black", linewidths=0.3, label="measured"
        )
    elif measured:
        ax.scatter(
            [float(r["u"]) for r in measured],
            [float(r["v"]) for r in measured],
            s=8,
            c="black",
            label="measured",
        )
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
    ax.set_title(f"wall {wall.wall_id}: {len(measured)} measured, {len(unmeasured)} not")
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    if unique:
        ax.legend(unique.values(), unique.keys(), loc="upper right", fontsize=7)
    # Fixed margins instead of tight_layout (which re-measures every tick label).
    fig.subplots_adjust(left=0.09, right=0.97, bottom=0.14, top=0.9)
    fig.savefig(path, dpi=110)
    return path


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
