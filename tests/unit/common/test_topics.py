"""The topic table: keys, types, rates and encodings agree with the code that uses them."""

from __future__ import annotations

import queue
from collections.abc import Iterator

import msgpack
import pytest
import zenoh

from amber.cli import nominal_rate
from amber.common.bus import TypedPublisher, publisher_for, subscribe, subscribe_topic
from amber.common.codec import encode
from amber.common.errors import ConfigError
from amber.common.keys import Keys
from amber.common.messages import core
from amber.common.session import SessionOptions, open_session
from amber.common.topics import TOPICS, encoding_name, published_by, shown, topic, topic_at
from amber.services.sim.core import SimConfig


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    with open_session(SessionOptions(mode="peer", connect=[], listen=[])) as s:
        yield s


def test_every_topic_key_is_the_key_registry_key() -> None:
    keys = Keys("robot7")
    for entry in TOPICS:
        attribute = entry.name.replace("/", "_")
        assert getattr(keys, attribute) == entry.key("robot7"), entry.name


def test_names_are_unique_and_lookups_agree() -> None:
    assert len({t.name for t in TOPICS}) == len(TOPICS)
    assert topic("sim/scan").type is core.LaserScan
    assert topic_at("amber/localization/pose") is topic("localization/pose")
    assert topic_at("amber/localization/srv/map") is None
    with pytest.raises(ConfigError, match="unknown topic"):
        topic("sim/lidar")


def test_sim_rates_are_the_sim_defaults() -> None:
    config = SimConfig()
    expected = {
        "clock": config.clock_hz,
        "scan": config.lidar_hz,
        "odom": config.odometry_hz,
        "joint_states": config.joint_states_hz,
        "ground_truth": config.ground_truth_hz,
        "radiation": config.radiation_hz,
        "points": config.depth_hz,
        "points_mast": config.depth_hz,
        "safety": config.safety_hz,
    }
    assert {t.short: t.rate_hz for t in published_by("sim")} == expected


def test_ground_truth_is_marked_evaluation_only() -> None:
    assert [t.name for t in TOPICS if t.evaluation_only] == ["sim/ground_truth"]


def test_record_shows_every_sensor_and_the_mission() -> None:
    names = {t.name for t in shown()}
    assert {
        "sim/scan",
        "sim/joint_states",
        "localization/pose",
        "scan_mission/measurements",
    } <= names
    assert "sim/clock" not in names


def test_payloads_carry_msgpack_encoding_with_the_type_name(session: zenoh.Session) -> None:
    received: queue.SimpleQueue[zenoh.Sample] = queue.SimpleQueue()
    scan_topic = topic("sim/scan")
    _raw = session.declare_subscriber(scan_topic.key("t"), received.put)
    decoded: queue.SimpleQueue[core.LaserScan] = queue.SimpleQueue()
    _typed = subscribe_topic(session, "t", scan_topic, decoded.put)
    publisher = publisher_for(session, "t", scan_topic)
    scan = core.LaserScan(
        stamp=1.5,
        frame_id="lidar",
        angle_min=-1.0,
        angle_max=1.0,
        angle_increment=1.0,
        range_min=0.1,
        range_max=10.0,
        ranges=[1.0, 2.0, 3.0],
    )
    publisher.put(scan)
    sample = received.get(timeout=5.0)
    assert str(sample.encoding) == "application/msgpack;amber.LaserScan"
    assert str(sample.encoding) == encoding_name(core.LaserScan)
    # A foreign client decodes the payload with plain MessagePack.
    assert msgpack.unpackb(bytes(sample.payload.to_bytes()))["ranges"] == [1.0, 2.0, 3.0]
    assert decoded.get(timeout=5.0).ranges == [1.0, 2.0, 3.0]
    assert encode(scan) == bytes(sample.payload.to_bytes())


def test_a_publisher_or_subscriber_of_the_wrong_type_is_refused(session: zenoh.Session) -> None:
    with pytest.raises(ConfigError, match="carries LaserScan"):
        TypedPublisher(session, "amber/sim/scan", core.Odometry)
    with pytest.raises(ConfigError, match="carries Odometry"):
        subscribe(session, "amber/sim/odom", core.LaserScan, lambda _m: None)


def test_status_compares_rates_with_the_table() -> None:
    assert nominal_rate("sim", "scan") == 20.0
    assert nominal_rate("localization", "pose_out") == 20.0
    assert nominal_rate("localization", "scan_in") is None
    assert nominal_rate("base_planner", "control") is None
