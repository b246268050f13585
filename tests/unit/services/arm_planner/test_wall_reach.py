"""Scan targets in front of a wall seen by the simulated depth sensor (the mission's layout).

Reproduces the whole-room demo's unreachable low row: the base faces the east wall of the
default room at the mission's standoffs, the environment is the sim's real depth cloud, and
detector goals sit on the 0.5 / 0.9 / 1.3 m rows across the section and at the wall's end
next to the corner.

Finding: no goal fails because of the depth environment (octree voxels do not protrude
from the wall face far enough to matter); the low row fails because the wrist_2 housing,
``wrist_depth_behind_flange`` (≈ 0.14 m) behind the flange, would be inside the chassis
front when the flange stands only 0.12 m in front of it and the detector is below the
chassis top.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from amber.common.robot import BASE
from amber.common.world import load_world
from amber.services.arm_planner.core import ArmPlanner
from amber.services.arm_planner.errors import IkFailed
from amber.services.sim.core import SimConfig, Simulation

from .scene import facing_wall

ROOT = Path(__file__).resolve().parents[4]
EAST_WALL_X = 6.0  # inner face of the default room's east wall, map x, m
HEIGHTS = (0.5, 0.9, 1.3)
TOOL_OFFSET = 0.10  # MOUNTS.detector_offset: flange to detector, m


@pytest.fixture(scope="module")
def sim() -> Simulation:
    return Simulation(load_world(ROOT / "worlds/default_room.toml"), SimConfig(seed=3))


def _face_wall(sim: Simulation, planner: ArmPlanner, base_to_face: float, base_y: float) -> None:
    """Park the base ``base_to_face`` m from the east wall face (looking at it), take the depth
    cloud with the arm at home and make it the planner's environment."""
    sim.teleport_base(EAST_WALL_X - base_to_face, base_y, 0.0)
    sim.set_arm_configuration(planner.arm.home)
    points = np.frombuffer(sim.points().data, dtype="<f4").reshape(-1, 3).astype(np.float64)
    stats = planner.update_environment(points, sim.time, planner.arm.home)
    assert stats.points_kept > 1000  # the wall is in view


def _reachable(planner: ArmPlanner, x: float, y: float, z: float) -> bool:
    solutions = planner.ik.solve(
        facing_wall(x, y, z), planner.arm.home, mode="5dof", max_solutions=1, max_attempts=24
    )
    return bool(solutions)


def _targets(base_to_face: float, standoff: float, base_y: float) -> list[tuple[float, ...]]:
    """Detector positions in base_link: three rows across ±0.44 m and the wall-end column
    ``standoff`` m from the south wall (y = 0 in map)."""
    x = base_to_face - standoff
    columns = [*np.linspace(-0.44, 0.44, 5), standoff - base_y]
    return [(x, float(y), z) for z in HEIGHTS for y in columns]


def test_wrist_depth_behind_flange_is_the_wrist_2_housing(planner: ArmPlanner) -> None:
    # UR5: d6 = 0.0823 m from the wrist_2 axis to the flange plus the housing's radius.
    depth = planner.collision.wrist_depth_behind_flange()
    assert 0.12 < depth < 0.16


# Not 0.08 m any more: the probe reaches 3.5 cm past the detector centre and the planner
# keeps 2 cm from voxels that may stand up to one 4 cm voxel proud of the wall face, so at
# a 0.08 m standoff the wall itself blocks some goals (the mission's standoff is 0.12 m).
@pytest.mark.parametrize("standoff", [0.12, 0.16])
def test_the_wall_cloud_never_blocks_a_goal_the_robot_alone_allows(
    sim: Simulation, standoff: float
) -> None:
    planner = ArmPlanner(seed=3)
    gap = standoff + TOOL_OFFSET + 0.10 + 0.02  # the mission's front gap before the fix
    base_to_face = BASE.length / 2 + gap
    _face_wall(sim, planner, base_to_face, 0.40)
    targets = _targets(base_to_face, standoff, 0.40)
    with_cloud = [_reachable(planner, *t) for t in targets]
    planner.collision.clear_environment()
    without_cloud = [_reachable(planner, *t) for t in targets]
    assert with_cloud == without_cloud
    # The low row straight ahead is blocked by the chassis alone (the cause of the demo's
    # unreachable points), the rows above the chassis are all reachable.
    assert not all(with_cloud[:6])
    assert all(with_cloud[6:])


@pytest.mark.parametrize("standoff", [0.08, 0.12])
def test_low_row_and_wall_end_reachable_when_the_flange_clears_the_chassis(
    sim: Simulation, planner: ArmPlanner, standoff: float
) -> None:
    # Flange in front of the chassis by the wrist depth plus the self padding and 5 mm.
    clearance = planner.collision.wrist_depth_behind_flange() + planner.collision.self_padding
    base_to_face = BASE.length / 2 + clearance + 0.005 + TOOL_OFFSET + standoff
    _face_wall(sim, planner, base_to_face, 0.40)
    try:
        unreachable = [
            t for t in _targets(base_to_face, standoff, 0.40) if not _reachable(planner, *t)
        ]
    finally:
        planner.collision.clear_environment()
    assert unreachable == []


def test_ik_failure_names_the_blocking_bodies(planner: ArmPlanner) -> None:
    # The demo's low-row goal straight ahead, flange 0.12 m in front of the chassis.
    goal = facing_wall(BASE.length / 2 + 0.12 + TOOL_OFFSET, 0.0, 0.5)
    with pytest.raises(IkFailed, match=r"converged solutions in collision.*wrist_._link–chassis"):
        planner.solve_ik(goal, planner.arm.home)
    # Out of reach: nothing converges, and the message says so.
    with pytest.raises(IkFailed, match="no attempt converged"):
        planner.solve_ik(facing_wall(1.6, 0.0, 0.9), planner.arm.home)
