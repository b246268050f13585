"""Pieces of ``amber bench reliability``: the fuzz payloads, the leftover-process scan and
the soak's resource figures."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import time

import msgspec
import pytest

from amber.bench.reliability import (
    is_malformed,
    malformed_payload,
    malformed_payloads,
    process_resources,
    processes_with_marker,
    request_types,
    soak_growth,
)
from amber.common.codec import encode
from amber.common.keys import Keys
from amber.common.messages.core import ControlRequest, Twist

TYPES = sorted(
    {t for t in request_types(Keys("amber")).values() if t is not None}, key=lambda t: t.__name__
)


@pytest.mark.parametrize("message_type", TYPES, ids=lambda t: t.__name__)
def test_every_generated_payload_is_rejected_by_its_schema(
    message_type: type[msgspec.Struct],
) -> None:
    payloads = malformed_payloads(random.Random(3), message_type)
    for _ in range(300):
        assert is_malformed(next(payloads), message_type)


def test_the_generator_covers_its_kinds() -> None:
    rng = random.Random(5)
    payloads = [malformed_payload(rng, ControlRequest) for _ in range(2000)]
    huge = [p for p in payloads if len(p) > 500_000]
    maps_with_names = [p for p in payloads if b"command" in p]
    nan = msgspec.msgpack.encode(float("nan"))
    assert huge, "no huge arrays"
    assert len(maps_with_names) > 500, "too few valid-looking maps"
    assert any(nan in p for p in payloads), "no NaN"
    assert any(not p for p in payloads), "no empty payload"


def test_a_valid_message_is_not_called_malformed() -> None:
    assert not is_malformed(encode(Twist(linear_x=0.1)), Twist)
    assert is_malformed(b"\xc1", Twist)


def test_leftover_scan_finds_a_marked_process_and_not_after_it_ends() -> None:
    marker = f"unit{os.getpid()}"
    child = subprocess.Popen(
        [sys.executable, "-c", "import time; time.sleep(30)"],
        env=dict(os.environ, AMBER_BENCH_MARKER=marker),
    )
    try:
        deadline = time.monotonic() + 10
        while child.pid not in processes_with_marker(marker):
            assert time.monotonic() < deadline, "marked child not found in /proc"
            time.sleep(0.02)  # the child's environ appears once exec has run
    finally:
        child.kill()
        child.wait()
    assert processes_with_marker(marker) == []


def test_soak_growth_is_per_service_from_the_first_mission_end_to_the_last() -> None:
    def sample(rss: int, fds: int, threads: int) -> dict[str, int]:
        return {"rss_kb": rss, "fds": fds, "threads": threads}

    samples = [
        {"sim": sample(1000, 40, 20), "scan_mission": sample(2000, 50, 30)},
        {"sim": sample(5000, 90, 90), "scan_mission": sample(2100, 51, 30)},  # middle: unused
        {"sim": sample(1050, 40, 19), "scan_mission": sample(2300, 52, 31), "new": sample(1, 1, 1)},
    ]
    growth = soak_growth(samples)
    assert growth["soak_rss_growth"] == {"sim": 0.05, "scan_mission": 0.15}
    assert growth["soak_rss_growth_max"] == 0.15
    assert growth["soak_fd_growth"] == {"sim": 0, "scan_mission": 2}
    assert growth["soak_thread_growth"] == {"sim": -1, "scan_mission": 1}
    assert growth["soak_fd_growth_max"] == 2 and growth["soak_thread_growth_max"] == 1
    assert soak_growth(samples[:1]) == {}


def test_process_resources_of_this_process() -> None:
    mine = process_resources(os.getpid())
    assert mine["rss_kb"] > 1000 and mine["threads"] >= 1 and mine["fds"] >= 3
    with open(os.devnull) as _extra:
        assert process_resources(os.getpid())["fds"] == mine["fds"] + 1
