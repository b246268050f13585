"""``amber bench mission`` helpers: the motion lower bound and the figures from a store."""

from __future__ import annotations

import math
from pathlib import Path

from amber.bench.mission import figures, motion_lower_bound
from amber.common.geometry import SE2
from amber.common.messages.mission import MissionSpec
from amber.common.robot import BASE
from amber.services.scan_mission.runner import MissionRunner
from amber.services.scan_mission.service import STORE_NAME, MissionService, ServiceConfig
from amber.services.scan_mission.stations import plan_room
from amber.services.scan_mission.store import ResultsStore

from .fakes import FakeRobot, fakes
from .synthetic import rasterise

ROOM = [(0.0, 0.0), (3.0, 0.0), (3.0, 2.4), (0.0, 2.4)]


def test_motion_lower_bound_counts_legs_at_the_drive_limits_and_the_dwells() -> None:
    poses = [
        {"x": 0.0, "y": 0.0, "yaw": 0.0},
        {"x": 3.0, "y": 4.0, "yaw": 0.0},  # 5 m straight
        {"x": 3.0, "y": 4.0, "yaw": math.pi},  # a half turn in place
    ]
    expected = 5.0 / BASE.max_linear_speed + math.pi / BASE.max_angular_speed + 10 * 2.0
    assert math.isclose(motion_lower_bound(poses, 10, 2.0), expected)
    assert motion_lower_bound([], 0, 1.0) == 0.0


def test_figures_from_a_fake_mission(tmp_path: Path) -> None:
    spec = MissionSpec(spacing=0.3, heights=[0.6, 1.1], dwell=1.0)
    grid = rasterise(ROOM)
    robot = FakeRobot(outline=ROOM, pose=SE2(1.5, 1.2, 0.0))
    store = ResultsStore(tmp_path / STORE_NAME)
    store.create_mission("m", spec, plan_room(grid, spec, robot.pose))
    runner = MissionRunner(store, "m", **fakes(robot), true_pose=lambda: robot.pose)  # type: ignore[arg-type]
    assert runner.run() == "completed"
    store.close()
    service = MissionService(
        ServiceConfig(results_dir=tmp_path),
        get_map=lambda: grid,
        get_pose=lambda: robot.pose,
        make_runner=lambda s, m: runner,
    )
    service.write_report("m")
    service.store.close()
    result = figures(tmp_path, "m")
    assert result["state"] == "completed"
    assert result["points_measured"] == result["points_planned"] > 0
    assert 0.9 <= result["coverage"] <= 1.0
    # Exact fake localisation; the wall-line correction from the noisy lidar moves it by mm.
    assert result["station_position_error_m"] < 0.02
    assert 0 < result["motion_lower_bound_s"] <= result["sim_duration_s"]
