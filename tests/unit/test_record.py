"""``amber record`` conversions to Foxglove schemas and the deployment helpers of the CLI."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from amber import record
from amber.cli import dictionary_file_of, read_credentials
from amber.common.messages.core import (
    LaserScan,
    MapMetaData,
    OccupancyGrid,
    Pose,
    Quaternion,
    Vector3,
)
from amber.common.session import SessionOptions
from amber.processes import LaunchContext, ProcessSpec
from amber.supervisor import Supervisor, SupervisorOptions

ROOT = Path(__file__).resolve().parents[2]


def test_laser_scan_keeps_angles_and_ranges() -> None:
    scan = LaserScan(
        stamp=1.5,
        frame_id="lidar",
        angle_min=-1.0,
        angle_max=1.0,
        angle_increment=0.5,
        range_min=0.1,
        range_max=10.0,
        ranges=[1.0, 2.0, math.inf, 3.0, 4.0],
    )
    out = record.laser_scan_fields(scan)
    assert out["start_angle"] == -1.0 and math.isclose(out["end_angle"], 1.0)
    assert out["ranges"][:2] == [1.0, 2.0] and math.isinf(out["ranges"][2])
    assert out["frame_id"] == "lidar"
    assert record.laser_scan(scan).encode()  # a valid foxglove.LaserScan
    stamp = record.fg_timestamp(1.5)
    assert stamp.sec == 1 and stamp.nsec == 500_000_000


def test_occupancy_grid_maps_cells_one_to_one() -> None:
    data = bytes([0, 100, 255, 0, 0, 100])
    grid = OccupancyGrid(
        stamp=0.0,
        frame_id="map",
        info=MapMetaData(
            resolution=0.05,
            width=3,
            height=2,
            origin=Pose(position=Vector3(x=-1.0, y=-2.0), orientation=Quaternion()),
        ),
        data=data,
    )
    out = record.grid_fields(grid)
    assert out["column_count"] == 3 and out["row_stride"] == 3 and out["cell_stride"] == 1
    assert out["data"] == data and math.isclose(out["cell_size"], 0.05)
    assert len(record.occupancy_grid(grid).encode()) > len(data)


def test_transform_round_trips_a_yaw() -> None:
    yaw = 0.7
    matrix = np.eye(4)
    matrix[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    matrix[:3, 3] = [1.0, 2.0, 0.3]
    translation, (qx, qy, qz, qw) = record.transform_parts(matrix)
    assert math.isclose(2 * math.atan2(qz, qw), yaw, abs_tol=1e-9) and qx == qy == 0.0
    assert translation == (1.0, 2.0, 0.3)


def test_only_measured_rows_become_markers() -> None:
    row = {"mission_id": "m", "point_id": 1, "x": 1.0, "y": 2.0, "z": 0.5, "stamp": 3.0}
    assert record.measurement_marker({**row, "status": "measured", "dose_rate_usv_h": 2.0})
    assert record.measurement_marker({**row, "status": "unreachable", "reason": "x"}) is None
    low, high = record.dose_color(0.05), record.dose_color(500.0)
    assert low[2] > low[0] and high[0] > high[2]


def test_secure_config_credentials_resolve_next_to_the_config() -> None:
    options = SessionOptions(config=ROOT / "deploy" / "secure" / "router.json5")
    dictionary = dictionary_file_of(options)
    assert dictionary == (ROOT / "deploy" / "secure" / "credentials.txt").resolve()
    users = read_credentials(dictionary)
    assert {"sim", "base_planner", "arm_planner", "operator", "viewer"} <= set(users)


def test_supervisor_passes_per_service_flags_and_environment(tmp_path: Path) -> None:
    from amber.common.world import Room, World

    world = World(name="w", room=Room(outline=((0.0, 0.0), (1.0, 0.0), (1.0, 1.0))))
    context = LaunchContext(world, Path("w.toml"), Path("w.yaml"), 1.0, 0)
    supervisor = Supervisor(
        [ProcessSpec("sim", lambda _: ["--own"])],
        context,
        SupervisorOptions(
            log_dir=tmp_path,
            common_args=["--connect", "e"],
            service_args={"sim": ["--user", "sim"]},
            service_env={"sim": {"AMBER_PASSWORD": "p"}},
        ),
        lambda _: True,
    )
    command = supervisor.command(supervisor.processes["sim"].spec)
    assert command[-5:] == ["--connect", "e", "--user", "sim", "--own"]
    assert "p" not in command  # the password travels in the environment, not argv


def test_channel_names_are_unique_and_keep_localisation_as_the_pose() -> None:
    from amber.common.topics import shown

    names = record.channel_names(shown())
    assert len(names) == len(shown())  # no topic lost to a name clash
    assert names["pose"].name == "localization/pose"
    assert names["scan"].name == "sim/scan"
    for name, topic in names.items():
        assert name in (topic.short, f"{topic.service}_{topic.short}")
        assert name not in record.DERIVED_CHANNELS
