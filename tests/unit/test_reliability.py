"""Pieces of ``amber bench reliability``: the fuzz payloads and the leftover-process scan."""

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
    processes_with_marker,
    request_types,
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
