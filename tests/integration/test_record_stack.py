"""``amber record``: a short sim run recorded to MCAP opens with the mcap reader and holds
the expected Foxglove channels with data."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from conftest import ROOT, Stack
from mcap.reader import make_reader

from amber.common.bus import Latest, TypedPublisher, subscribe
from amber.common.messages.core import Clock
from amber.common.messages.mission import MeasurementRecord, MissionProgress

EXPECTED = {
    # topic suffix (after /itest/) → schema name, each with at least one message
    "sim/scan": "foxglove.LaserScan",
    "localization/map": "foxglove.Grid",
    "localization/pose": "foxglove.PoseInFrame",
    "sim/ground_truth": "foxglove.PoseInFrame",
    "sim/joint_states": "foxglove.JointStates",
    "sim/radiation": "amber.RadiationReading",
    "scan_mission/state": "amber.MissionProgress",
    "scan_mission/measurements": "amber.MeasurementRecord",
    "scan_mission/markers": "foxglove.SceneUpdate",
    "sim/status": "amber.Status",
}


def wait_until_subscribed(
    publisher: TypedPublisher[Any], recorder: subprocess.Popen[bytes]
) -> None:
    """Wait (wall clock) until the recorder's subscriber matches ``publisher``."""
    deadline = time.monotonic() + 30.0
    while not publisher._publisher.matching_status.matching:
        assert recorder.poll() is None, "recorder exited early"
        assert time.monotonic() < deadline, "recorder never subscribed"
        time.sleep(0.05)  # polling interval of the matching status


def test_recording_of_a_short_run_has_the_expected_channels(stack: Stack, tmp_path: Path) -> None:
    stack.start("sim", "--world", "worlds/default_room.toml", "--rtf", "3")
    stack.start(
        "localization", "--map", "maps/default_room.yaml", "--initial-pose", "3", "2.5", "0"
    )
    stack.wait_alive("sim")
    stack.wait_alive("localization")
    out = tmp_path / "run.mcap"
    recorder = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "amber.cli",
            "record",
            "--out",
            str(out),
            "--duration",
            "6",
            "--connect",
            stack.endpoint,
            "--robot",
            stack.keys.robot,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    # Stand in for the mission service (not part of this test): publish one progress and
    # one stored row once the recorder subscribes, as the mission would.
    clock: Latest[Clock] = Latest()
    _sub = subscribe(stack.session, stack.keys.sim_clock, Clock, clock)
    state = TypedPublisher(stack.session, stack.keys.scan_mission_state, MissionProgress)
    rows = TypedPublisher(stack.session, stack.keys.scan_mission_measurements, MeasurementRecord)
    wait_until_subscribed(state, recorder)
    wait_until_subscribed(rows, recorder)
    now = clock.wait(timeout=5).stamp
    state.put(MissionProgress(mission_id="m1", state="running", stamp=now))
    rows.put(
        MeasurementRecord(
            mission_id="m1",
            point_id=3,
            seq=1,
            wall_id=0,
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
    )
    output, _ = recorder.communicate(timeout=90)
    assert recorder.returncode == 0, output.decode(errors="replace")

    counts: dict[str, int] = {}
    schemas: dict[str, str] = {}
    with out.open("rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for channel_id, channel in summary.channels.items():
            schema = summary.schemas[channel.schema_id]
            schemas[channel.topic] = schema.name
            counts[channel.topic] = summary.statistics.channel_message_counts.get(channel_id, 0)
        for _schema, _channel, message in reader.iter_messages():
            assert message.data  # every message decodes to bytes of its schema's encoding
    prefix = f"/{stack.keys.robot}/"
    for suffix, schema_name in EXPECTED.items():
        topic = prefix + suffix
        assert schemas.get(topic) == schema_name, (topic, schemas)
        assert counts[topic] >= 1, (topic, counts)
    assert schemas.get("/tf") == "foxglove.FrameTransforms" and counts["/tf"] > 10
    assert counts[prefix + "sim/scan"] >= 20  # ~6 sim s at 20 Hz, allowing for start-up
