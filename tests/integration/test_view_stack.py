"""``amber view`` on a running stack, checked with a plain Foxglove WebSocket client.

The sim and localisation run as real processes; the mission service is stood in for by
the test (one progress, one stored row), as in the record test. The client
(``foxglove_client.py``: websockets + protobuf, no foxglove-sdk) connects, subscribes and
decodes what arrives with the schemas the server advertises.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

from conftest import ROOT, Stack, free_port
from foxglove_client import FoxgloveClient

from amber.common.bus import Latest, TypedPublisher, subscribe
from amber.common.keys import Keys
from amber.common.messages.core import Clock
from amber.common.messages.mission import MeasurementRecord, MissionProgress
from amber.common.robot import ARM_JOINTS
from amber.view.layout import layout_topics

UR5_LINKS = (
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
)


@contextmanager
def view_process(
    endpoint: str, robot: str, log_path: Path, *extra: str, env: dict[str, str] | None = None
) -> Iterator[tuple[subprocess.Popen[bytes], int]]:
    """``amber view`` on a free port, stopped with SIGTERM afterwards."""
    port = free_port()
    with log_path.open("wb") as log_file:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "amber.cli",
                "view",
                "--port",
                str(port),
                "--connect",
                endpoint,
                "--robot",
                robot,
                *extra,
            ],
            cwd=ROOT,
            stdout=log_file,
            stderr=subprocess.STDOUT,
            env=dict(env or os.environ, PYTHONUNBUFFERED="1"),
            start_new_session=True,
        )
    try:
        yield proc, port
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)


def connect(port: int, proc: subprocess.Popen[bytes], log_path: Path) -> FoxgloveClient:
    """A client connected once the server accepts connections."""
    deadline = time.monotonic() + 60.0
    while True:
        assert proc.poll() is None, f"amber view exited:\n{log_path.read_text()[-3000:]}"
        try:
            return FoxgloveClient(f"ws://127.0.0.1:{port}").__enter__()
        except OSError:
            assert time.monotonic() < deadline, "amber view never listened"
            time.sleep(0.2)  # poll interval for the server socket


def wait_until_subscribed(publisher: TypedPublisher[Any]) -> None:
    """Wait (wall clock) until some subscriber (the view) matches ``publisher``."""
    deadline = time.monotonic() + 30.0
    while not publisher._publisher.matching_status.matching:
        assert time.monotonic() < deadline, "the view never subscribed"
        time.sleep(0.05)  # polling interval of the matching status


def yaw_of(rotation: Any) -> float:
    """Rotation angle about z of a foxglove Quaternion message (rad)."""
    return 2.0 * math.atan2(rotation.z, rotation.w)


def test_view_streams_the_robot_and_its_data(stack: Stack, tmp_path: Path) -> None:
    stack.start("sim", "--world", "worlds/default_room.toml", "--rtf", "3")
    stack.start(
        "localization", "--map", "maps/default_room.yaml", "--initial-pose", "3", "2.5", "0"
    )
    stack.wait_alive("sim")
    stack.wait_alive("localization")
    log_path = tmp_path / "view.log"
    prefix = f"/{stack.keys.robot}/"
    with view_process(stack.endpoint, stack.keys.robot, log_path) as (proc, port):
        client = connect(port, proc, log_path)
        with client:
            # Watch only: the server offers no publish, service or parameter capability.
            assert set(client.server_info["capabilities"]) <= {"time", "assets"}
            wanted = {
                "scan": prefix + "sim/scan",
                "pose": prefix + "localization/pose",
                "map": prefix + "localization/map",
                "particles": prefix + "localization/particles",
                "joint_states": prefix + "sim/joint_states",
                "tf": "/tf",
                "measurements": prefix + "scan_mission/measurements",
                "markers": prefix + "scan_mission/markers",
                "state": prefix + "scan_mission/state",
                "heatmap": prefix + "scan_mission/heatmap",
                "robot": "/robot_description",
            }
            client.wait_for_topics(list(wanted.values()), timeout=30.0)
            # Odometry and map→odom are shown as /tf only, not as empty channels too.
            assert prefix + "sim/odom" not in client.channels
            assert prefix + "localization/map_to_odom" not in client.channels
            # Everything the shipped layout shows is served.
            for topic in layout_topics(Keys(stack.keys.robot)).values():
                assert topic in client.channels, topic
            schemas = {name: client.channels[t].schema_name for name, t in wanted.items()}
            assert schemas["scan"] == "foxglove.LaserScan"
            assert schemas["map"] == "foxglove.Grid"
            assert schemas["tf"] == "foxglove.FrameTransforms"
            assert schemas["joint_states"] == "foxglove.JointStates"
            assert schemas["heatmap"] == "foxglove.CompressedImage"
            client.subscribe(list(wanted.values()))

            # Stand in for the mission: a progress and a stored row, once the view listens.
            clock: Latest[Clock] = Latest()
            _sub = subscribe(stack.session, stack.keys.sim_clock, Clock, clock)
            state = TypedPublisher(stack.session, stack.keys.scan_mission_state, MissionProgress)
            rows = TypedPublisher(
                stack.session, stack.keys.scan_mission_measurements, MeasurementRecord
            )
            wait_until_subscribed(state)
            wait_until_subscribed(rows)
            now = clock.wait(timeout=10).stamp
            row = MeasurementRecord(
                mission_id="m1",
                point_id=3,
                seq=1,
                wall_id=1,
                x=5.8,
                y=2.0,
                z=0.9,
                u=2.0,
                v=0.9,
                dose_rate_usv_h=4.2,
                counts=120,
                dwell_s=1.0,
                stamp=now,
            )
            # The server drops a slow client's oldest messages beyond its backlog (as
            # Foxglove's does): on a loaded machine a single progress message was lost (a
            # CI run at load 21). The stand-in re-sends until the client has both, as the
            # real mission publishes its progress again at every change.
            deadline = time.monotonic() + 60.0
            mission_topics = [wanted["state"], wanted["measurements"]]
            while not all(client.messages.get(t) for t in mission_topics):
                assert time.monotonic() < deadline, f"no messages on {mission_topics}"
                state.put(MissionProgress(mission_id="m1", state="running", stamp=now))
                rows.put(row)
                with suppress(AssertionError):
                    client.wait_for_messages(mission_topics, timeout=2.0)
            client.wait_for_messages(list(wanted.values()), timeout=60.0)
            client.wait_for_messages([wanted["scan"], wanted["joint_states"]], 30.0, count=10)

            scan = client.decode(wanted["scan"], client.messages[wanted["scan"]][-1][1])
            assert len(scan.ranges) > 100 and scan.frame_id == "lidar"
            grid = client.decode(wanted["map"], client.messages[wanted["map"]][0][1])
            assert grid.column_count > 10 and len(grid.data) > 100
            pose = client.decode(wanted["pose"], client.messages[wanted["pose"]][-1][1])
            assert abs(pose.pose.position.x - 3.0) < 0.5 and abs(pose.pose.position.y - 2.5) < 0.5
            row = client.decode(
                wanted["measurements"], client.messages[wanted["measurements"]][0][1]
            )
            assert row["point_id"] == 3 and row["dose_rate_usv_h"] == 4.2
            progress = client.decode(wanted["state"], client.messages[wanted["state"]][0][1])
            assert progress["mission_id"] == "m1" and progress["state"] == "running"
            image = client.decode(wanted["heatmap"], client.messages[wanted["heatmap"]][0][1])
            assert image.format == "png" and image.data[:8] == b"\x89PNG\r\n\x1a\n"
            markers = client.decode(wanted["markers"], client.messages[wanted["markers"]][0][1])
            assert markers.entities[0].spheres[0].pose.position.x == 5.8

            # The robot: its URDF, fetched as the 3D panel does, and a transform per link.
            urdf_text = json.loads(client.messages[wanted["robot"]][0][1])["data"]
            status, fetched = client.fetch_asset("package://amber/urdf/amber.urdf")
            assert status == 0 and fetched.decode() == urdf_text
            root = ET.fromstring(urdf_text)
            mesh = next(m.get("filename") for m in root.iter("mesh"))
            status, data = client.fetch_asset(str(mesh))
            assert status == 0 and len(data) > 1000
            assert client.fetch_asset("package://amber/../../etc/passwd")[0] != 0
            links = {link.get("name") for link in root.iter("link")}
            transforms: dict[str, list[Any]] = {}
            for _log_time, payload in client.messages["/tf"]:
                for t in client.decode("/tf", payload).transforms:
                    transforms.setdefault(t.child_frame_id, []).append(t)
            for frame in (*UR5_LINKS, "arm_base", "detector", "lidar", "base_link", "odom"):
                assert frame in transforms, (frame, sorted(transforms))
            assert set(UR5_LINKS) <= links
            # The shoulder link turns by the measured shoulder_pan angle (same stamp).
            states = [
                client.decode(wanted["joint_states"], payload)
                for _t, payload in client.messages[wanted["joint_states"]]
            ]
            names = [j.name for j in states[-1].joints]
            assert set(ARM_JOINTS) <= set(names)
            index = names.index("shoulder_pan_joint")
            pan = {
                (s.timestamp.seconds, s.timestamp.nanos): s.joints[index].position for s in states
            }
            matched = 0
            for t in transforms["shoulder_link"]:
                key = (t.timestamp.seconds, t.timestamp.nanos)
                if key in pan:
                    error = math.remainder(yaw_of(t.rotation) - pan[key], 2 * math.pi)
                    assert abs(error) < 1e-6
                    matched += 1
            assert matched >= 5
            assert client.server_time_ns is not None  # the sim clock, broadcast
    assert proc.returncode == 0, log_path.read_text()[-3000:]


def test_view_runs_as_the_viewer_on_the_secure_stack(tmp_path: Path) -> None:
    from amber.cli import open_router_session, read_credentials
    from amber.common.session import SessionOptions

    secure = ROOT / "deploy" / "secure"
    credentials = read_credentials(secure / "credentials.txt")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    options = SessionOptions(config=secure / "router.json5", mode="router", listen=[endpoint])
    sim_log = tmp_path / "sim.log"
    with open_router_session(options), sim_log.open("wb") as log_file:
        sim = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "amber.cli",
                "service",
                "sim",
                "--mode",
                "client",
                "--connect",
                endpoint,
                "--user",
                "sim",
                "--world",
                "worlds/default_room.toml",
                "--rtf",
                "2",
            ],
            cwd=ROOT,
            stdout=log_file,
            stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1", AMBER_PASSWORD=credentials["sim"]),
            start_new_session=True,
        )
        try:
            log_path = tmp_path / "view.log"
            env = dict(os.environ, AMBER_PASSWORD=credentials["viewer"])
            extra = ("--mode", "client", "--user", "viewer")
            with (
                view_process(endpoint, "amber", log_path, *extra, env=env) as (proc, port),
                connect(port, proc, log_path) as client,
            ):
                assert set(client.server_info["capabilities"]) <= {"time", "assets"}
                topics = ["/amber/sim/scan", "/amber/sim/joint_states", "/tf"]
                client.wait_for_topics(topics, timeout=30.0)
                client.subscribe(topics)
                # The viewer may subscribe: the sim's data streams through.
                client.wait_for_messages(topics, timeout=60.0, count=5)
                frames = {
                    t.child_frame_id
                    for _time, payload in client.messages["/tf"]
                    for t in client.decode("/tf", payload).transforms
                }
                assert set(UR5_LINKS) <= frames
            assert proc.returncode == 0, log_path.read_text()[-3000:]
        finally:
            os.killpg(sim.pid, signal.SIGTERM)
            try:
                sim.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(sim.pid, signal.SIGKILL)
                sim.wait(5)
