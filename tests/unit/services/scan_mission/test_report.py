"""Reports from a mission run with the fakes: summary, CSV, per-wall heatmaps, top view."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import matplotlib.image as mpimg

from amber.common.geometry import SE2
from amber.common.messages.mission import MissionSpec
from amber.services.scan_mission.estimate import PoissonMLEstimator, readings_from_rows
from amber.services.scan_mission.report import (
    CSV_COLUMNS,
    match_sources,
    wall_coverage,
    write_report,
)
from amber.services.scan_mission.runner import MissionRunner
from amber.services.scan_mission.scan_points import Wall
from amber.services.scan_mission.stations import plan_room
from amber.services.scan_mission.store import ResultsStore
from amber.services.sim.radiation import PointSource

from .fakes import FakeRobot, fakes
from .synthetic import rasterise

ROOM = [(0.0, 0.0), (3.0, 0.0), (3.0, 2.4), (0.0, 2.4)]
SOURCE = (3.03, 1.2, 0.9)


def test_report_files_from_a_finished_mission(tmp_path: Path) -> None:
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
    plan = store.plan("rep")
    rows = store.rows("rep")
    estimate = PoissonMLEstimator().estimate(readings_from_rows(rows), plan.walls)
    files = write_report(
        store, "rep", tmp_path / "out", grid=grid, estimate=estimate, world="test_room"
    )

    summary = json.loads(files.summary.read_text())
    assert (
        summary["mission_id"] == "rep"
        and summary["status"] == "completed"
        and summary["world"] == "test_room"
    )
    assert summary["points"]["planned"] == len(plan.points)
    assert summary["points"]["measured"] + summary["points"]["unreachable"] == len(plan.points)
    assert summary["points"]["unreachable"] > 0
    assert [w["id"] for w in summary["walls"]] == [w.wall_id for w in plan.walls]
    assert all(w["coverage"] > 0.999 for w in summary["walls"])
    assert len(summary["sources"]) == 1
    assert match_sources([tuple(summary["sources"][0]["position"])], [SOURCE])["max_error_m"] < 0.05
    assert summary["sources"][0]["uncertainty"]["position_m"] > 0
    assert summary["section_gap_m_max"] <= spec.spacing + 1e-9

    with files.measurements.open() as handle:
        table = list(csv.DictReader(handle))
    assert tuple(table[0].keys()) == CSV_COLUMNS
    assert len(table) == len(plan.points)
    for line in table:
        if line["status"] == "unreachable":
            assert line["dose_rate_usv_h"] == "" and line["counts"] == "" and line["reason"]
        else:
            assert float(line["dose_rate_usv_h"]) > 0

    assert sorted(p.name for p in files.heatmaps) == sorted(
        f"wall_{w.wall_id}.png" for w in plan.walls
    )
    for image in [*files.heatmaps, files.top_view]:
        pixels = mpimg.imread(image)
        assert pixels.shape[0] > 200 and pixels.shape[1] > 200
        assert pixels.std() > 0.01  # not blank


def test_coverage_and_source_matching() -> None:
    wall = Wall(0, (0.0, 0.0), (1.0, 0.0))
    rows = [{"wall_id": 0, "u": u, "status": "measured"} for u in (0.05, 0.15, 0.25, 0.75)]
    assert abs(wall_coverage(rows, wall, 0.1) - 0.4) < 1e-9
    # With a standoff above half the spacing, each column covers ± the standoff.
    assert abs(wall_coverage(rows, wall, 0.1, standoff=0.08) - 0.49) < 1e-9
    result = match_sources([(0.0, 0.0, 0.0), (5.0, 5.0, 0.0)], [(0.03, 0.0, 0.0)])
    assert result["false_sources"] == 1 and abs(result["max_error_m"] - 0.03) < 1e-9
    assert match_sources([], [(0.0, 0.0, 0.0)])["missed"] == 1
