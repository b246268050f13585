"""``report.html``: the mission report as one self-contained page (DESIGN §8 figures).

Written next to ``summary.json`` from the same summary dictionary, so the page and the
JSON never disagree. Every figure is embedded as a ``data:`` URI and the style sheet is
inline: the page opens from a USB stick or an e-mail attachment, with no network, and
fetches nothing (no scripts, fonts or images from elsewhere).

Sections: key figures, the sources table (position, strength, uncertainty), the top
view, the per-wall heatmaps, coverage per wall with the blocked parts and the points
that could not be measured (with their reasons), the time budget, the mission spec and,
when the run was scored against a world's ground truth, the evaluation block.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 2rem auto;
       max-width: 1100px; color: #1d2330; line-height: 1.4; padding: 0 1rem; }
h1 { font-size: 1.6rem; margin-bottom: 0.2rem; }
h2 { font-size: 1.2rem; border-bottom: 1px solid #ccd; padding-bottom: 0.2rem; margin-top: 2rem; }
table { border-collapse: collapse; margin: 0.5rem 0 1rem; font-size: 0.9rem; }
th, td { border: 1px solid #ccd; padding: 0.25rem 0.6rem; text-align: right; }
th { background: #eef0f5; }
td.text, th.text { text-align: left; }
.figures { display: flex; flex-wrap: wrap; gap: 1rem; }
figure { margin: 0; }
figure img { max-width: 100%; border: 1px solid #ccd; }
figcaption { font-size: 0.85rem; color: #556; }
.status-completed { color: #17702e; } .status-failed { color: #a01818; }
.note { color: #556; font-size: 0.9rem; }
.kpi { display: flex; gap: 1.5rem; flex-wrap: wrap; margin: 1rem 0; }
.kpi div { background: #f4f6fa; border: 1px solid #dde; padding: 0.5rem 0.9rem; }
.kpi b { display: block; font-size: 1.3rem; }
"""


def _e(value: object) -> str:
    return html.escape(str(value), quote=True)


def _num(value: object, digits: int = 3, unit: str = "") -> str:
    """A number for a table cell: fixed digits, "—" for missing or non-finite."""
    if value is None or not isinstance(value, int | float) or not math.isfinite(float(value)):
        return "—"
    text = f"{value:.{digits}f}" if isinstance(value, float) else str(value)
    return f"{text} {unit}".rstrip()


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], text_columns: set[int]) -> str:
    """An HTML table; cells are already escaped strings."""

    def cell(tag: str, index: int, content: str) -> str:
        css = ' class="text"' if index in text_columns else ""
        return f"<{tag}{css}>{content}</{tag}>"

    head = "".join(cell("th", i, _e(h)) for i, h in enumerate(header))
    body = "".join(
        "<tr>" + "".join(cell("td", i, c) for i, c in enumerate(row)) + "</tr>" for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def png_data_uri(path: Path) -> str:
    """A PNG file as a ``data:image/png;base64,...`` URI."""
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _figure(path: Path, caption: str) -> str:
    return (
        f'<figure><img alt="{_e(caption)}" src="{png_data_uri(path)}">'
        f"<figcaption>{_e(caption)}</figcaption></figure>"
    )


def _sources(summary: Mapping[str, Any]) -> str:
    sources = summary.get("sources") or []
    background = summary.get("background_usv_h")
    note = (
        f'<p class="note">Background {_num(background, 3, "µSv/h")}. Strength is the dose rate '
        "the source alone gives 1 m from it; σ are one-standard-deviation uncertainties "
        "from the estimator.</p>"
    )
    if not sources:
        return "<p>No source found above background.</p>" + note
    rows = []
    for index, source in enumerate(sources, start=1):
        position = source.get("position") or [None, None, None]
        uncertainty = source.get("uncertainty") or {}
        sigma = uncertainty.get("position_sigma_m") or [None, None, None]
        rows.append(
            [
                str(index),
                *(_num(v, 3) for v in position),
                " / ".join(_num(v, 3) for v in sigma),
                _num(uncertainty.get("position_m"), 3),
                _num(source.get("dose_rate_1m"), 3),
                _num(uncertainty.get("dose_rate_1m"), 3),
                _e(source.get("wall_id", "—")),
                _num(source.get("depth_m"), 3),
            ]
        )
    header = [
        "#",
        "x [m]",
        "y [m]",
        "z [m]",
        "σ x / y / z [m]",
        "position uncertainty [m]",
        "strength [µSv/h at 1 m]",
        "σ strength [µSv/h at 1 m]",
        "wall",
        "depth [m]",
    ]
    return _table(header, rows, set()) + note


def _coverage(summary: Mapping[str, Any], rows: Sequence[Mapping[str, Any]]) -> str:
    walls = summary.get("walls") or []
    # Area coverage (the share of the wall band within reach of a reading) where the
    # mission reports it, next to the along-wall coverage of the measured columns.
    has_area = any(w.get("area_coverage") is not None for w in walls)
    header = ["wall", "length [m]", "points measured", "coverage (along the wall)"]
    if has_area:
        header.append("area coverage")
    table_rows = []
    for w in walls:
        row = [
            _e(w.get("id")),
            _num(w.get("length"), 2),
            _e(w.get("points_measured", "—")),
            _num(100.0 * float(w.get("coverage", 0.0)), 1, "%"),
        ]
        if has_area:
            area = w.get("area_coverage")
            row.append(_num(100.0 * float(area), 1, "%") if area is not None else "—")
        table_rows.append(row)
    table = _table(header, table_rows, set())
    overall = summary.get("area_coverage")
    if isinstance(overall, Mapping) and overall.get("overall") is not None:
        table += (
            f'<p class="note">Area coverage of all walls: '
            f"{_num(100.0 * float(overall['overall']), 1, '%')}.</p>"
        )
    blocked = summary.get("blocked_parts") or []
    if blocked:
        blocked_html = _table(
            ["wall", "from u [m]", "to u [m]", "length [m]", "reason"],
            [
                [
                    _e(b.get("wall_id")),
                    _num(b.get("u_start"), 2),
                    _num(b.get("u_end"), 2),
                    _num(float(b.get("u_end", 0.0)) - float(b.get("u_start", 0.0)), 2),
                    _e(b.get("reason", "")),
                ]
                for b in blocked
            ],
            {4},
        )
    else:
        blocked_html = "<p>No wall part is blocked.</p>"
    failed = [r for r in rows if r.get("status") != "measured"]
    if failed:
        reasons = Counter((str(r.get("status")), str(r.get("reason") or "")) for r in failed)
        reasons_html = _table(
            ["status", "reason", "points"],
            [[_e(s), _e(reason), str(n)] for (s, reason), n in reasons.most_common()],
            {0, 1},
        )
        detail = _table(
            ["wall", "u [m]", "v [m]", "status", "reason"],
            [
                [
                    _e(r.get("wall_id")),
                    _num(r.get("u"), 2),
                    _num(r.get("v"), 2),
                    _e(r.get("status")),
                    _e(r.get("reason") or ""),
                ]
                for r in failed
            ],
            {3, 4},
        )
        failed_html = (
            reasons_html + f"<details><summary>All {len(failed)} points not measured</summary>"
            f"{detail}</details>"
        )
    else:
        failed_html = "<p>Every planned point was measured.</p>"
    return (
        table
        + "<h3>Blocked wall parts</h3>"
        + '<p class="note">Parts of a wall the map shows no collision-free base pose for '
        "(an obstacle in front of the wall): planned as skipped, never measured.</p>"
        + blocked_html
        + "<h3>Unreachable and skipped points</h3>"
        + failed_html
    )


def _time_budget(summary: Mapping[str, Any]) -> str:
    sim = summary.get("sim_duration_s")
    wall = summary.get("wall_duration_s")
    points = summary.get("points") or {}
    measured = int(points.get("measured") or 0)
    dwell = float((summary.get("spec") or {}).get("dwell") or 0.0)
    dwelling = measured * dwell
    rows = [
        ["mission duration, simulated time", _num(sim, 1, "s")],
        ["mission duration, wall-clock time", _num(wall, 1, "s")],
        [
            "real-time factor (sim / wall)",
            _num(float(sim) / float(wall), 2) if sim and wall else "—",
        ],
        ["points measured", str(measured)],
        ["detector dwell, total", _num(dwelling, 1, "s")],
        [
            "share of the mission spent dwelling",
            _num(100.0 * dwelling / float(sim), 1, "%") if sim else "—",
        ],
        [
            "simulated time per measured point",
            _num(float(sim) / measured, 2, "s") if sim and measured else "—",
        ],
    ]
    table = _table(["", "value"], rows, {0})
    # Sim seconds per activity, where the mission records them.
    budget = summary.get("time_budget_s") or summary.get("time_budget")
    if isinstance(budget, Mapping) and budget:
        total = sum(float(v) for v in budget.values() if isinstance(v, int | float))
        table += _table(
            ["activity", "simulated time [s]", "share"],
            [
                [
                    _e(name),
                    _num(float(seconds), 1),
                    _num(100.0 * float(seconds) / total, 1, "%") if total else "—",
                ]
                for name, seconds in sorted(budget.items(), key=lambda kv: -float(kv[1]))
                if isinstance(seconds, int | float)
            ],
            {0},
        )
    return table


def _followups(summary: Mapping[str, Any]) -> str:
    """The follow-up scans: where, how many readings, their state and sim time."""
    followups = summary.get("followups") or []
    if not followups:
        return "<p>No follow-up scans.</p>"
    total = summary.get("followup_sim_s")
    rows = [
        [
            f"F{int(f['followup']) + 1}",
            str(f["round"] + 1),
            str(f["wall_id"]),
            _num(f["u"], 3, "m"),
            _num(f["z"], 3, "m"),
            str(f["points"]),
            str(f["readings"]),
            _e(f["state"] + (f": {f['reason']}" if f.get("reason") else "")),
            _num(f["sim_s"], 1, "s"),
        ]
        for f in followups
    ]
    return (
        f"<p>Fine grids at two standoffs around the survey's candidates (outlined on the "
        f"heatmaps), {len(followups)} scans, {summary.get('followup_readings', 0)} readings, "
        f"{_num(total, 1, 's')} of simulated time added to the survey.</p>"
        + _table(
            ["", "round", "wall", "u", "height", "points", "readings", "state", "sim time"],
            rows,
            {0, 7},
        )
    )


def _key_values(mapping: Mapping[str, Any]) -> str:
    def show(value: Any) -> str:
        if isinstance(value, float):
            return _num(value, 4)
        if isinstance(value, list):
            return _e(
                ", ".join(
                    "—" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))
                    for v in value
                )
            )
        return _e("—" if value is None else value)

    return _table(["", "value"], [[_e(k), show(v)] for k, v in mapping.items()], {0, 1})


def write_report_html(
    path: Path,
    summary_json: Path,
    rows: Sequence[Mapping[str, Any]],
    *,
    top_view: Path,
    heatmaps: Sequence[Path],
) -> Path:
    """Write ``report.html`` from the summary.json just written (so the two agree)."""
    summary = json.loads(summary_json.read_text(encoding="utf-8"))
    path.write_text(
        render_report_html(summary, rows, top_view=top_view, heatmaps=heatmaps), encoding="utf-8"
    )
    return path


def _heatmap_caption(path: Path) -> str:
    """``wall_3.png`` → "wall 3: ..."; other names as they are."""
    stem = path.stem.replace("_", " ")
    return f"{stem}: dose rate over the wall (u along the wall, v height)"


def render_report_html(
    summary: Mapping[str, Any],
    rows: Sequence[Mapping[str, Any]],
    *,
    top_view: Path,
    heatmaps: Sequence[Path],
) -> str:
    """The report page for a mission summary (as written to summary.json).

    Args:
        summary: The summary dictionary (non-finite floats already replaced by None).
        rows: The stored measurement rows (for the unmeasured points and their reasons).
        top_view: PNG of the top view.
        heatmaps: PNGs of the wall heatmaps (``wall_<id>.png``).
    """
    points = summary.get("points") or {}
    walls = summary.get("walls") or []
    total_length = sum(float(w.get("length") or 0.0) for w in walls)
    covered = sum(float(w.get("length") or 0.0) * float(w.get("coverage") or 0.0) for w in walls)
    status = str(summary.get("status", ""))
    kpis = [
        ("status", status),
        ("points measured", f"{points.get('measured', 0)} / {points.get('planned', 0)}"),
        ("unreachable / skipped", f"{points.get('unreachable', 0)} / {points.get('skipped', 0)}"),
        ("wall length covered", f"{100.0 * covered / total_length:.1f} %" if total_length else "—"),
        ("sources found", str(len(summary.get("sources") or []))),
    ]
    kpi_html = "".join(f"<div>{_e(label)}<b>{_e(value)}</b></div>" for label, value in kpis)
    heatmap_html = "".join(_figure(path, _heatmap_caption(path)) for path in heatmaps)
    evaluation = summary.get("evaluation")
    evaluation_html = (
        '<h2 id="evaluation">Evaluation against ground truth</h2>'
        "<p class=\"note\">Scored against the world file's true sources and the simulator's "
        "true base pose (evaluation only: no part of the mission read them).</p>"
        + _key_values({k: v for k, v in evaluation.items() if k != "drive_detector_true"})
        if isinstance(evaluation, Mapping)
        else ""
    )
    title = f"Wall scan report — mission {summary.get('mission_id', '')}"
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_e(title)}</title><style>{STYLE}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        f"<p>World <b>{_e(summary.get('world') or '(not named)')}</b>, status "
        f'<b class="status-{_e(status)}">{_e(status)}</b>.</p>',
        f'<div class="kpi">{kpi_html}</div>',
        '<h2 id="sources">Sources</h2>',
        _sources(summary),
        '<h2 id="followups">Follow-up scans</h2>',
        _followups(summary),
        '<h2 id="top-view">Top view</h2>',
        '<div class="figures">'
        + _figure(top_view, "map, walls, base path, scan points and estimated sources")
        + "</div>",
        '<h2 id="heatmaps">Wall heatmaps</h2>',
        f'<div class="figures">{heatmap_html or "<p>No wall was scanned.</p>"}</div>',
        '<h2 id="coverage">Coverage</h2>',
        _coverage(summary, rows),
        '<h2 id="time-budget">Time budget</h2>',
        _time_budget(summary),
        '<h2 id="spec">Mission spec</h2>',
        _key_values(summary.get("spec") or {}),
        evaluation_html,
        "</body></html>",
    ]
    return "\n".join(parts) + "\n"
