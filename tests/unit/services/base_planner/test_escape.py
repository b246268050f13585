"""Escape arcs out of corners and the closed-loop tracker that retraces them."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from amber.common.geometry import wrap_angle
from amber.services.base_planner.escape import (
    ArcTracker,
    plan_escape,
    reversed_sequence,
    rollout,
    sequence_end,
)
from amber.services.base_planner.grid import load_map_yaml
from amber.services.base_planner.navigator import Navigator

ROOT = Path(__file__).resolve().parents[4]

# Station poses of default_room's corners that a 0.90 x 0.65 m base cannot turn in
# (centre 0.45-0.47 m from the side wall, circumscribed radius 0.555 m).
CORNER_POSES = [(5.54, 4.16, math.pi / 2), (0.47, 4.16, math.pi / 2), (0.84, 0.47, -math.pi)]


@pytest.fixture(scope="module")
def navigator() -> Navigator:
    return Navigator(load_map_yaml(ROOT / "maps" / "default_room.yaml"))


@pytest.mark.parametrize("pose", CORNER_POSES)
def test_escape_from_a_corner_ends_where_the_base_can_turn(
    navigator: Navigator, pose: tuple[float, float, float]
) -> None:
    fp, cm = navigator.footprint, navigator.costmap
    assert float(cm.distance_at(np.array([pose[:2]]))[0]) < fp.circumscribed_radius
    arcs, reached = plan_escape(fp, cm, pose, (3.0, 2.5), navigator.config.escape, 0.02)
    assert reached and 1 <= len(arcs) <= navigator.config.escape.depth
    # every pose along the arcs keeps the clearance asked for
    state = np.array([pose])
    for v, w, d in arcs:
        poses = rollout(state, v, w, np.linspace(0.0, d, 41))[0]
        assert float(fp.clearance(cm, poses, 0.5).min()) > 0.02
        state = poses[-1:]
    end = sequence_end(pose, arcs)
    assert float(cm.distance_at(np.array([end[:2]]))[0]) >= fp.circumscribed_radius + fp.threshold


def test_reversed_sequence_retraces_exactly() -> None:
    start = (1.0, 2.0, 0.3)
    arcs = [(-0.15, 0.3, 2.0), (0.0, -0.6, 1.0), (0.15, 0.12, 2.0)]
    end = sequence_end(start, arcs)
    back = sequence_end(end, reversed_sequence(arcs))
    assert math.hypot(back[0] - start[0], back[1] - start[1]) < 1e-9
    assert abs(wrap_angle(back[2] - start[2])) < 1e-9


def test_tracker_follows_arcs_despite_acceleration_limits() -> None:
    """Open loop, the switches of direction would leave decimetres of error."""
    start = (1.0, 1.0, 0.0)
    arcs = [(-0.15, -0.12, 2.0), (0.0, 0.6, 2.0), (0.15, -0.3, 2.0)]
    tracker = ArcTracker(start, arcs)
    pose = list(start)
    v = w = 0.0
    t, dt = 0.0, 0.05
    while t < tracker.duration + 1.0:
        cmd_v, cmd_w = tracker.command(t, (pose[0], pose[1], pose[2]))
        for _ in range(10):
            h = dt / 10
            v += float(np.clip(cmd_v - v, -0.8 * h, 0.8 * h))
            w += float(np.clip(cmd_w - w, -2.0 * h, 2.0 * h))
            pose[0] += v * math.cos(pose[2]) * h
            pose[1] += v * math.sin(pose[2]) * h
            pose[2] = wrap_angle(pose[2] + w * h)
        t += dt
    end = tracker.end
    # within the reach of the final approach that follows (open loop: ~0.2 m)
    assert math.hypot(pose[0] - end[0], pose[1] - end[1]) < 0.03
    assert abs(wrap_angle(pose[2] - end[2])) < math.radians(3.0)
