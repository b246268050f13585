"""report.html: one self-contained page with every figure and the required sections."""

from __future__ import annotations

import base64
import json
import re
from html.parser import HTMLParser
from pathlib import Path

from amber.common.geometry import SE2
from amber.common.messages.mission import MissionSpec
from amber.services.scan_mission.estimate import PoissonMLEstimator, readings_from_rows
from amber.services.scan_mission.report import write_report
from amber.services.scan_mission.report_html import render_report_html
from amber.services.scan_mission.runner import MissionRunner
from amber.services.scan_mission.stations import plan_room
from amber.services.scan_mission.store import ResultsStore
from amber.services.sim.radiation import PointSource

from .fakes import FakeRobot, fakes
from .synthetic import rasterise

ROOM = [(0.0, 0.0), (3.0, 0.0), (3.0, 2.4), (0.0, 2.4)]
SOURCE = (3.03, 1.2, 0.9)


class Page(HTMLParser):
    """Collects tags, every URL-bearing attribute, images and section ids of a page."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[str] = []
        self.urls: list[str] = []
        self.images: list[str] = []
        self.ids: set[str] = set()
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)
        values = dict(attrs)
        for name in ("src", "href", "srcset", "action", "data", "poster"):
            if values.get(name):
                self.urls.append(str(values[name]))
        if tag == "img":
            self.images.append(str(values.get("src")))
        if values.get("id"):
            self.ids.add(str(values["id"]))

    def handle_data(self, data: str) -> None:
        self.text.append(data)


def finished_mission(tmp_path: Path) -> tuple[ResultsStore, PoissonMLEstimator, object]:
    grid = rasterise(ROOM)
    spec = MissionSpec(spacing=0.15, heights=[0.6, 1.1], standoff=0.08)
    store = ResultsStore(tmp_path / "r.sqlite")
    store.create_mission("rep", spec, plan_room(grid, spec, SE2(1.5, 1.2, 0.0)))
    robot = FakeRobot(
        outline=ROOM,
        sources=[PointSource(SOURCE, 5.0)],
        pose=SE2(1.5, 1.2, 0.0),
        arm_refuses=lambda p: bool(p[1] > 2.2 and p[2] > 1.0),  # high points on the north wall
    )
    assert MissionRunner(store, "rep", **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    return store, PoissonMLEstimator(), grid


def test_report_html_is_self_contained_and_holds_every_section(tmp_path: Path) -> None:
    store, estimator, grid = finished_mission(tmp_path)
    plan, rows = store.plan("rep"), store.rows("rep")
    estimate = estimator.estimate(readings_from_rows(rows), plan.walls)
    evaluation = {"sources_true": 1, "source_position_error_m_max": 0.012}
    files = write_report(
        store,
        "rep",
        tmp_path / "out",
        grid=grid,  # type: ignore[arg-type]
        estimate=estimate,
        world="test_room",
        evaluation=evaluation,
    )
    assert files.html == tmp_path / "out" / "report.html"
    text = files.html.read_text(encoding="utf-8")
    page = Page()
    page.feed(text)

    # Nothing fetched from anywhere: no scripts, style sheets or frames, every URL a data URI.
    assert not {"script", "link", "iframe", "object", "embed"} & set(page.tags)
    assert page.urls and all(url.startswith("data:image/png;base64,") for url in page.urls)
    assert not re.search(r"https?://|//[a-z0-9.-]+\.[a-z]{2,}/|url\(", text, re.IGNORECASE)

    # Every figure of the report folder is embedded, byte for byte.
    embedded = {base64.b64decode(src.split(",", 1)[1]) for src in page.images}
    figures = [files.top_view, *files.heatmaps]
    assert len(page.images) == len(figures) == 1 + len(plan.walls)
    assert {p.read_bytes() for p in figures} == embedded

    assert {"sources", "top-view", "heatmaps", "coverage", "time-budget", "spec"} <= page.ids
    assert "evaluation" in page.ids
    summary = json.loads(files.summary.read_text())
    words = " ".join(page.text)
    # The sources table: position, strength and uncertainty of the estimate.
    source = summary["sources"][0]
    for value in (*source["position"], source["dose_rate_1m"]):
        assert f"{value:.3f}" in words
    assert f"{source['uncertainty']['position_m']:.3f}" in words
    # Coverage per wall, and the points that could not be measured with their reasons.
    for wall in summary["walls"]:
        assert f"{100 * wall['coverage']:.1f} %" in words
    unreachable = [r for r in rows if r["status"] == "unreachable"]
    assert unreachable and all(str(r["reason"]) in words for r in unreachable)
    assert f"{summary['sim_duration_s']:.1f} s" in words  # the time budget
    assert "0.150" in words  # the spec's spacing
    assert "source_position_error_m_max" in words and "0.0120" in words


def test_blocked_parts_and_a_run_without_evaluation(tmp_path: Path) -> None:
    store, _estimator, grid = finished_mission(tmp_path)
    files = write_report(store, "rep", tmp_path / "out", grid=grid)  # type: ignore[arg-type]
    summary = json.loads(files.summary.read_text())
    summary.pop("evaluation", None)
    summary["blocked_parts"] = [
        {"wall_id": 2, "u_start": 0.5, "u_end": 1.25, "reason": "cabinet <in front>"}
    ]
    text = render_report_html(
        summary, store.rows("rep"), top_view=files.top_view, heatmaps=files.heatmaps
    )
    page = Page()
    page.feed(text)
    words = " ".join(page.text)
    assert "evaluation" not in page.ids
    assert "cabinet <in front>" in words  # escaped in the HTML, shown as written
    assert "<in front>" not in text
    assert "0.75" in words  # the blocked length
    assert "No source found" in words or "sources" in page.ids


def test_time_budget_and_area_coverage_when_the_summary_has_them(tmp_path: Path) -> None:
    store, _estimator, grid = finished_mission(tmp_path)
    files = write_report(store, "rep", tmp_path / "out", grid=grid)  # type: ignore[arg-type]
    summary = json.loads(files.summary.read_text())
    summary["time_budget_s"] = {"drive": 120.0, "dwell": 60.0, "arm": 20.0}
    summary["walls"][0]["area_coverage"] = 0.875
    summary["area_coverage"] = {"overall": 0.5}
    page = Page()
    page.feed(
        render_report_html(
            summary, store.rows("rep"), top_view=files.top_view, heatmaps=files.heatmaps
        )
    )
    words = " ".join(page.text)
    assert "drive" in words and "120.0" in words and "60.0 %" in words  # 120 of 200 s
    assert "87.5 %" in words and "50.0 %" in words
