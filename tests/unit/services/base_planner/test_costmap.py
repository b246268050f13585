"""Costmap values follow costmap_2d; the local window marks and clears by ray tracing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amber.services.base_planner.costmap import (
    INSCRIBED,
    LETHAL,
    NO_INFORMATION,
    InflationConfig,
    LocalCostmap,
    LocalCostmapConfig,
    build_global_costmap,
    inflation_cost,
)
from amber.services.base_planner.grid import OCCUPIED, UNKNOWN, GridMap

CONFIG = InflationConfig(
    inscribed_radius=0.3, circumscribed_radius=0.5, inflation_radius=1.0, cost_scaling_factor=4.0
)


def test_inflation_cost_values_match_costmap_2d() -> None:
    d = np.array([0.0, 0.1, 0.3, 0.35, 0.6, 1.0, 1.01])
    cost = inflation_cost(d, CONFIG)
    assert cost[0] == LETHAL
    assert cost[1] == INSCRIBED and cost[2] == INSCRIBED  # d <= inscribed radius
    # beyond the inscribed radius: floor(252 * exp(-k (d - r_in)))
    assert cost[3] == math.floor(252 * math.exp(-4.0 * 0.05))
    assert cost[4] == math.floor(252 * math.exp(-4.0 * 0.3))
    assert cost[5] == math.floor(252 * math.exp(-4.0 * 0.7))
    assert cost[6] == 0  # beyond the inflation radius
    assert np.all(np.diff(cost.astype(int)) <= 0)  # never increases with distance


def test_global_costmap_from_a_grid() -> None:
    data = np.zeros((40, 40), dtype=np.int8)
    data[20, 20] = OCCUPIED
    data[0, :] = UNKNOWN
    cm = build_global_costmap(GridMap(data=data, resolution=0.05), CONFIG)
    assert cm.cost[20, 20] == LETHAL
    assert cm.cost[20, 26] == INSCRIBED  # 0.30 m away
    assert cm.cost[20, 27] == math.floor(252 * math.exp(-4.0 * 0.05))  # 0.35 m away
    assert cm.cost[0, 5] == NO_INFORMATION  # unknown is not inflated or overwritten
    assert not cm.traversable()[20, 25]
    assert cm.traversable()[20, 27]


def test_local_costmap_marks_and_clears() -> None:
    local = LocalCostmap(LocalCostmapConfig(size_m=4.0, resolution=0.05, use_static=False))
    local.move_to(0.0, 0.0)
    angles = np.array([0.0, math.pi / 2])
    local.update((0.0, 0.0), 0.0, angles, np.array([1.0, np.inf]), range_max=10.0)
    cm = local.costmap(CONFIG)
    assert cm.distance_at(np.array([[1.0, 0.0]]))[0] == pytest.approx(0.0)
    assert cm.distance_at(np.array([[0.5, 0.0]]))[0] > 0.4
    # the obstacle moved away: a longer return along the same beam clears the old cell
    local.update((0.0, 0.0), 0.0, angles, np.array([1.8, np.inf]), range_max=10.0)
    cm = local.costmap(CONFIG)
    assert cm.distance_at(np.array([[1.0, 0.0]]))[0] > 0.5
    assert cm.distance_at(np.array([[1.8, 0.0]]))[0] == pytest.approx(0.0)
    # rolling the window keeps marks in map coordinates
    local.move_to(1.0, 0.0)
    cm = local.costmap(CONFIG)
    assert cm.distance_at(np.array([[1.8, 0.0]]))[0] == pytest.approx(0.0)
    local.clear()
    assert not local.obstacles().any()
