"""DWA picks collision-free commands next to a wall and stops when boxed in."""

from __future__ import annotations

import math

import numpy as np

from amber.common.robot import BASE
from amber.services.base_planner.costmap import InflationConfig, build_global_costmap
from amber.services.base_planner.dwa import DwaConfig, DwaController, rollout
from amber.services.base_planner.footprint import Footprint
from amber.services.base_planner.grid import OCCUPIED, GridMap

RES = 0.05
INFLATION = InflationConfig(BASE.inscribed_radius, BASE.circumscribed_radius)


def wall_map() -> GridMap:
    """10 × 6 m, a wall along y ∈ [0, 0.2) (its face at y = 0.2)."""
    data = np.zeros((120, 200), dtype=np.int8)
    data[:4, :] = OCCUPIED
    return GridMap(data=data, resolution=RES)


def footprint_min_y(pose: np.ndarray) -> float:
    """Lowest y of the rectangle footprint at pose (x, y, yaw), exact geometry."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return min(pose[1] + s * x + c * y for x, y in BASE.footprint())


def controller() -> DwaController:
    return DwaController(
        DwaConfig(max_speed=BASE.max_linear_speed, max_yaw_rate=BASE.max_angular_speed),
        Footprint(BASE.footprint(), BASE.inscribed_radius, BASE.circumscribed_radius),
    )


def test_dwa_command_next_to_a_wall_is_collision_free() -> None:
    cm = build_global_costmap(wall_map(), INFLATION)
    dwa = controller()
    # ~0.1 m between the footprint's corner and the wall face, heading 15° toward the
    # wall at 0.4 m/s, and a path that runs into the wall: going on straight would hit it
    pose = (3.0, 0.2 + 0.325 + 0.2, -math.radians(15.0))
    assert footprint_min_y(np.array(pose)) - 0.2 < 0.1
    path = np.column_stack([np.linspace(3.0, 6.0, 61), np.linspace(0.6, 0.0, 61)])
    cmd = dwa.command(pose, (0.4, 0.0), path, cm)
    assert cmd.valid
    # the chosen arc, checked with exact rectangle geometry at fine steps up to a stop
    times = np.linspace(0.0, 1.6, 161)
    arc = rollout(pose, np.array([cmd.linear]), np.array([cmd.angular]), times)[0]
    assert min(footprint_min_y(p) for p in arc) > 0.2
    straight = rollout(pose, np.array([0.4]), np.array([0.0]), times)[0]
    assert min(footprint_min_y(p) for p in straight) < 0.2  # the test is not trivial
    # and it does not just freeze: it keeps moving forward
    assert cmd.linear > 0.0


def test_dwa_stops_when_every_rollout_collides() -> None:
    data = np.zeros((60, 60), dtype=np.int8)
    data[:, 40:] = OCCUPIED  # a wall 0.07 m in front of the footprint's nose
    cm = build_global_costmap(GridMap(data=data, resolution=RES), INFLATION)
    dwa = DwaController(
        DwaConfig(max_speed=0.6, max_yaw_rate=0.0, min_speed=0.3),
        Footprint(BASE.footprint(), BASE.inscribed_radius, BASE.circumscribed_radius),
    )
    pose = (2.0 - 0.45 - 0.07, 1.5, 0.0)
    cmd = dwa.command(pose, (0.6, 0.0), np.array([[1.5, 1.5], [3.0, 1.5]]), cm)
    assert not cmd.valid
    assert (cmd.linear, cmd.angular) == (0.0, 0.0)


def test_dynamic_window_respects_acceleration_limits() -> None:
    dwa = controller()
    c = dwa.config
    v, w = dwa.window((0.3, 0.5), None)
    assert v.min() >= 0.3 - c.max_accel * c.window_time - 1e-9
    assert v.max() <= 0.3 + c.max_accel * c.window_time + 1e-9
    assert np.abs(w - 0.5).max() <= c.max_yaw_accel * c.window_time + 1e-9
    assert np.abs(w).max() <= c.max_yaw_rate + 1e-9
