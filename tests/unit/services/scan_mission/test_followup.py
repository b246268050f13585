"""Follow-up scan layout: fine grids at two standoffs around candidates, budgets, rounds."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.services.scan_mission.estimate import EstimatedSource
from amber.services.scan_mission.followup import (
    FollowupConfig,
    followup_points,
    needs_followup,
    plan_followups,
)
from amber.services.scan_mission.scan_points import Wall

WALL = Wall(3, (2.0, 0.0), (2.0, 4.0))  # face x = 2, room on the x < 2 side


def _source(u: float, z: float, sigma: float, rel: float, wall: Wall = WALL) -> EstimatedSource:
    xy = wall.point(u) - 0.02 * wall.normal
    return EstimatedSource(
        wall_id=wall.wall_id,
        position=(float(xy[0]), float(xy[1]), z),
        u=u,
        z=z,
        depth=0.02,
        dose_rate_1m=4.0,
        optical_depth=0.3,
        position_sigma=(sigma, sigma, sigma),
        dose_rate_1m_sigma=4.0 * rel,
    )


@given(
    st.floats(-math.pi, math.pi),
    st.floats(0.5, 5.0),
    st.floats(0.0, 1.0),
    st.floats(0.4, 1.5),
    st.sampled_from([0.02, 0.04, 0.05]),
)
@settings(max_examples=60, deadline=None)
def test_grid_is_fine_around_the_candidate_at_each_standoff(
    yaw: float, length: float, fraction: float, z: float, spacing: float
) -> None:
    start = (1.0, 2.0)
    wall = Wall(0, start, (start[0] + length * math.cos(yaw), start[1] + length * math.sin(yaw)))
    u = fraction * length
    config = FollowupConfig(spacing=spacing, half_width=0.08, standoffs=(0.08, 0.25))
    points = followup_points(wall, u, z, config)
    assert points
    standoffs = {round(wall.distance(np.array(p.position)), 9) for p in points}
    assert standoffs == {0.08, 0.25}
    for p in points:
        assert 0.0 - 1e-9 <= p.u <= length + 1e-9
        assert abs(p.u - u) <= 0.08 + 1e-9 and abs(p.v - z) <= 0.08 + 1e-9
        assert config.min_height - 1e-9 <= p.v <= config.max_height + 1e-9
        assert np.allclose(p.into_wall, -wall.normal)
        assert wall.along(np.array(p.position)) == pytest.approx(p.u, abs=1e-9)
    # Neighbouring columns and rows are at most the spacing apart.
    us = sorted({round(p.u, 9) for p in points})
    zs = sorted({round(p.v, 9) for p in points})
    assert all(b - a <= spacing + 1e-9 for a, b in itertools.pairwise(us))
    assert all(b - a <= spacing + 1e-9 for a, b in itertools.pairwise(zs))


def test_columns_zig_zag_in_height_nearest_standoff_first() -> None:
    points = followup_points(WALL, 2.0, 1.0, FollowupConfig())
    columns: dict[int, list[float]] = {}
    for p in points:
        columns.setdefault(p.column, []).append(p.v)
    heights = list(columns.values())
    assert heights[0] == sorted(heights[0]) and heights[1] == sorted(heights[1], reverse=True)
    first = WALL.distance(np.array(points[0].position))
    last = WALL.distance(np.array(points[-1].position))
    assert first == pytest.approx(0.08) and last == pytest.approx(0.25)


def test_grid_is_clipped_to_the_scannable_range_and_the_arm_heights() -> None:
    config = FollowupConfig(min_height=0.5)
    points = followup_points(WALL, 0.03, 0.52, config, u_range=(0.0, 4.0))
    assert points and min(p.u for p in points) >= 0.0 and min(p.v for p in points) >= 0.5
    assert followup_points(WALL, -1.0, 1.0, config, u_range=(0.0, 4.0)) == []


def test_later_rounds_interleave_with_the_first() -> None:
    config = FollowupConfig()
    first = {(round(p.u, 6), round(p.v, 6)) for p in followup_points(WALL, 2.0, 1.0, config)}
    second = {
        (round(p.u, 6), round(p.v, 6))
        for p in followup_points(WALL, 2.0, 1.0, config, round_index=1)
    }
    assert first and second and not first & second


def test_only_uncertain_candidates_with_budget_get_a_follow_up() -> None:
    config = FollowupConfig(budget_s=400.0, point_cost_s=6.0, min_rounds=0)
    sure = _source(1.0, 1.0, 0.004, 0.02)
    vague = _source(2.5, 1.0, 0.03, 0.02)
    weak = _source(3.2, 0.9, 0.004, 0.20)
    assert not needs_followup(sure, config)
    assert needs_followup(vague, config) and needs_followup(weak, config)
    plans = plan_followups([sure, vague, weak], [WALL], config)
    assert [(p.u, p.z) for p in plans] == [(2.5, 1.0), (3.2, 0.9)]
    # Every candidate gets its first ``min_rounds`` whatever its σ, then only if needed.
    once = FollowupConfig(budget_s=400.0, point_cost_s=6.0, min_rounds=1)
    assert len(plan_followups([sure, vague, weak], [WALL], once)) == 3
    later = plan_followups([sure, vague, weak], [WALL], once, rounds_done=[1, 1, 1])
    assert [(p.u, p.z, p.round) for p in later] == [(2.5, 1.0, 1), (3.2, 0.9, 1)]
    full = len(followup_points(WALL, 2.5, 1.0, config))
    assert len(plans[0].points) == full and plans[0].cost_s(config) == full * 6.0
    # A candidate that spent most of its budget gets only the whole columns that fit.
    cut = plan_followups([vague], [WALL], config, spent_s=[400.0 - 6.0 * 12])
    assert 0 < len(cut[0].points) <= 12
    counts: dict[int, int] = {}
    for p in cut[0].points:
        counts[p.column] = counts.get(p.column, 0) + 1
    per_column = max(counts.values())
    assert all(c == per_column for c in counts.values())
    # No budget or no rounds left: nothing.
    assert plan_followups([vague], [WALL], config, spent_s=[400.0]) == []
    assert plan_followups([vague], [WALL], config, rounds_done=[config.rounds]) == []


def test_config_rejects_a_coarse_grid_or_one_standoff() -> None:
    with pytest.raises(ValueError):
        FollowupConfig(spacing=0.08)
    with pytest.raises(ValueError):
        FollowupConfig(standoffs=(0.1,))


def test_the_estimators_systematic_floor_does_not_ask_for_follow_ups() -> None:
    # A follow-up shrinks the counts' (Fisher) part of σ, not the floor for the model's
    # own error: a candidate whose Fisher σ meets the goals is done even when its
    # reported σ (floor included) is above them, and one whose Fisher σ does not still
    # needs one.
    config = FollowupConfig()
    floor, rel_floor = 0.007, 0.06  # per axis, m (radius 12 mm); relative strength, 1

    def floored(fisher_axis: float, fisher_rel: float) -> EstimatedSource:
        s = _source(1.0, 1.0, math.hypot(fisher_axis, floor), math.hypot(fisher_rel, rel_floor))
        return dataclasses.replace(
            s, systematic_position_sigma=floor, systematic_strength_rel=rel_floor
        )

    sure = floored(0.002, 0.02)
    assert sure.position_uncertainty > config.position_sigma_goal
    assert sure.strength_rel_sigma > config.strength_rel_goal
    assert sure.statistical_position_uncertainty == pytest.approx(0.002 * math.sqrt(3))
    assert sure.statistical_strength_rel_sigma == pytest.approx(0.02)
    assert not needs_followup(sure, config)
    assert needs_followup(floored(0.008, 0.02), config)
    assert needs_followup(floored(0.002, 0.08), config)
    assert not plan_followups([sure], [WALL], config, rounds_done=[config.min_rounds])
