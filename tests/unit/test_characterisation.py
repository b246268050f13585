"""The characterisation bench's scenarios: what the issue asks of them, and its scoring."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.bench.characterisation import draw_scenario, summarise
from amber.common.world import point_in_polygon


@given(st.integers(0, 100_000))
@settings(max_examples=40, deadline=None)
def test_scenarios_are_the_issues_cases(seed: int) -> None:
    scenario = draw_scenario(seed)
    world = scenario.world
    assert 1 <= len(world.sources) <= 5
    assert 5.0 <= world.room.attenuation_per_m <= 20.0
    assert 0.05 <= world.background <= 0.3
    a, b = world.room.walls()[scenario.wall_id]
    length = math.dist(a, b)
    points = world.source_points()
    for source, tags, separation in zip(
        world.sources, scenario.categories, scenario.pair_separation, strict=True
    ):
        assert 0.0 <= source.depth <= 0.05
        # On the scenario's wall, within it.
        along = np.dot(np.subtract(source.position[:2], a), np.subtract(b, a)) / length
        assert -1e-9 <= along <= length + 1e-9
        if "close_pair" in tags:
            assert 0.15 - 1e-9 <= separation <= 0.40 + 1e-9
        if "corner" in tags:
            assert min(along, length - along) <= 0.3 + 1e-9
    # Sources lie behind the face (outside the room's floor polygon).
    assert not any(point_in_polygon(p[:2], world.room.outline) for p in points)
    pairs = [
        s
        for t, s in zip(scenario.categories, scenario.pair_separation, strict=True)
        if "close_pair" in t
    ]
    assert len(pairs) % 2 == 0


def test_summary_counts_misses_as_outside_and_errors_over_found() -> None:
    runs = [
        {
            "sources": [
                {
                    "categories": ["corner"],
                    "found": True,
                    "position_error_m": 0.01,
                    "strength_error_rel": 0.05,
                    "inside_2sigma": True,
                    "strength_inside_2sigma": True,
                },
                {
                    "categories": [],
                    "found": False,
                    "position_error_m": None,
                    "strength_error_rel": None,
                    "inside_2sigma": False,
                    "strength_inside_2sigma": False,
                },
            ]
        }
    ]
    overall = summarise(runs)
    assert overall["recall"] == 0.5
    assert overall["coverage_2sigma"] == 0.5 and overall["coverage_2sigma_found"] == 1.0
    assert overall["position_error_m_p95"] == 0.01
    assert summarise(runs, "corner")["recall"] == 1.0


def test_a_sweep_survey_reads_along_the_rows_and_bins_as_the_runner() -> None:
    """The sweep layout: readings every 0.1 s along each row at the spec's speed, paths
    end to end along the row, binned one cell per layout point with every count kept."""
    from amber.bench.characterisation import READING_S, _sweep, _sweep_rows
    from amber.common.world import parse_world
    from amber.services.scan_mission.scan_points import Wall, layout_chain
    from amber.services.sim.radiation import RadiationField

    world = parse_world(
        {
            "name": "t",
            "room": {"outline": [[0, 0], [3, 0], [3, 2], [0, 2]], "wall_height": 2.0},
            "sources": [{"position": [1.5, 0.0, 0.9], "dose_rate_1m": 4.0}],
        },
        file="<test>",
    )
    walls = [Wall(i, a, b) for i, (a, b) in enumerate(world.room.walls())]
    layout = layout_chain([walls[0]], spacing=0.1, heights=[0.6, 0.9], standoff=0.12, closed=False)
    rows = _sweep_rows(layout.points)
    assert len(rows) == 2 * len({int(p.u // 1.1) for p in layout.points})
    speed = 0.1
    readings, binned, seconds = _sweep(
        RadiationField(world), rows, speed, np.random.default_rng(0), 0.0, 0.0, {}
    )
    lengths = [abs(row[-1].u - row[0].u) for row in rows]
    assert seconds == pytest.approx(sum(lengths) / speed)
    assert readings.path_start is not None and readings.path_end is not None
    steps = np.linalg.norm(readings.path_end - readings.path_start, axis=1)
    assert np.allclose(steps, speed * READING_S)
    assert np.allclose(readings.dwell_s, READING_S)
    # Every reading in one cell, every cell a layout point's, no count lost.
    assert binned.counts.sum() == readings.counts.sum()
    assert binned.dwell_s.sum() == pytest.approx(readings.dwell_s.sum())
    assert len(binned) <= len(layout.points)
    assert binned.dwell_s.max() <= 0.1 / speed + READING_S + 1e-9
    # Counts peak in front of the source.
    peak = binned.positions[int(np.argmax(binned.counts))]
    assert abs(peak[0] - 1.5) <= 0.1 and abs(peak[2] - 0.9) <= 0.2
