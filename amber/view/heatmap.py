"""A wall heatmap drawn from the measurement rows seen so far (live views).

The report's heatmaps (``amber.services.scan_mission.report``) interpolate over the
whole planned wall; a live view has only the rows published so far, so it draws each
measured point as its own cell on the (u, v) wall grid — nothing is extrapolated beyond
what was measured — and marks points that could not be measured. Rendered with the Agg
canvas on a :class:`~matplotlib.figure.Figure` (no pyplot state: safe off the main thread).
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


def _step(values: Sequence[float], default: float) -> float:
    """Smallest spacing between distinct values (m), or ``default`` for one value."""
    distinct = np.unique(np.round(np.asarray(values, dtype=float), 3))
    if distinct.size < 2:
        return default
    return float(np.min(np.diff(distinct)))


def wall_heatmap_png(rows: Sequence[Mapping[str, Any]], wall_id: int, *, dpi: int = 90) -> bytes:
    """PNG of the rows of one wall: measured cells coloured by dose (log scale, µSv/h),
    unmeasured points as red crosses, follow-up readings (``kind`` ``followup``) as small
    dots in the same colours ringed green, u along the wall and v the height (m)."""
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    on_wall = [r for r in rows if int(r.get("wall_id", -1)) == wall_id]
    followups = [r for r in on_wall if r.get("kind") == "followup"]
    mine = [r for r in on_wall if r.get("kind") != "followup"]
    measured = [r for r in mine if r.get("status") == "measured"]
    failed = [r for r in mine if r.get("status") != "measured"]
    fig = Figure(figsize=(8.0, 3.0))
    ax = fig.subplots()
    if mine:
        us = [float(r["u"]) for r in mine]
        vs = [float(r["v"]) for r in mine]
        du, dv = _step(us, 0.2), _step(vs, 0.2)
        ax.set_xlim(min(us) - du, max(us) + du)
        ax.set_ylim(min(vs) - dv, max(vs) + dv)
    if measured or followups:
        doses = np.array([max(float(r["dose_rate_usv_h"]), 1e-4) for r in measured])
        everything = np.array(
            [max(float(r["dose_rate_usv_h"]), 1e-4) for r in measured + followups]
        )
        lo, hi = float(everything.min()), float(everything.max())
        norm = LogNorm(vmin=lo, vmax=hi if hi > lo else lo * 10.0)
        cmap = fig.colorbar(
            ax.scatter([], [], c=[], cmap="inferno", norm=norm), ax=ax, label="dose rate µSv/h"
        ).cmap
        for r, dose in zip(measured, doses, strict=True):
            ax.add_patch(
                Rectangle(
                    (float(r["u"]) - du / 2, float(r["v"]) - dv / 2),
                    du,
                    dv,
                    facecolor=cmap(norm(dose)),
                    edgecolor="none",
                )
            )
        if followups:
            ax.scatter(
                [float(r["u"]) for r in followups],
                [float(r["v"]) for r in followups],
                c=[cmap(norm(max(float(r["dose_rate_usv_h"]), 1e-4))) for r in followups],
                s=4,
                edgecolors="lime",
                linewidths=0.3,
                label="follow-up readings",
            )
    if failed or followups:
        ax.scatter(
            [float(r["u"]) for r in failed],
            [float(r["v"]) for r in failed],
            marker="x",
            c="red",
            s=30,
            label="unreachable / skipped",
        )
        ax.legend(loc="upper right", fontsize=7)
    ax.set_xlabel(f"along wall {wall_id} [m]")
    ax.set_ylabel("height [m]")
    ax.set_title(
        f"wall {wall_id}: {len(measured)} measured, {len(failed)} not"
        + (f", {len(followups)} follow-up readings" if followups else "")
    )
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.17, top=0.88)
    out = io.BytesIO()
    fig.savefig(out, format="png", dpi=dpi)
    return out.getvalue()
