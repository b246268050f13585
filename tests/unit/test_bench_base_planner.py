"""The base planner benchmark's station tour: the mission's stations driven closed loop."""

from __future__ import annotations

from amber.bench.base_planner import station_tour


def test_the_tour_reaches_the_first_stations_within_the_mission_tolerance() -> None:
    tour = station_tour("default_room", max_stations=3)
    assert tour["stations"] > 30  # the whole room's plan, of which three are driven
    assert tour["unreached"] == []
    assert tour["worst_xy_m"] < 0.05  # the mission's xy tolerance, against ground truth
    # the drive-limit bound is a lower bound of what the legs took
    assert 0.0 < tour["bound_s"] <= tour["tour_s"]
    assert sum(tour["by_state_s"].values()) >= tour["tour_s"] - 1e-6


def test_a_variant_is_applied() -> None:
    slow = station_tour("default_room", {"navigator.approach.max_yaw_rate": 0.3}, max_stations=2)
    fast = station_tour("default_room", max_stations=2)
    assert slow["overrides"] == {"navigator.approach.max_yaw_rate": 0.3}
    assert slow["tour_s"] > fast["tour_s"]
