"""The sim loop's scheduling (sim-time rates), pacing and command hand-over."""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from typing import Any

import numpy as np
import pytest

from amber.common.messages.core import Twist
from amber.services.sim.core import SimConfig, Simulation
from amber.services.sim.errors import SimError
from amber.services.sim.runner import CommandInbox, Pacer, SimRunner

from .conftest import room_world


def test_every_stream_is_produced_at_its_rate_in_sim_time() -> None:
    sim = Simulation(room_world(), SimConfig(lidar_hz=40.0))
    stamps: dict[str, list[float]] = defaultdict(list)
    runner = SimRunner(
        sim, lambda name, message: stamps[name].append(message.stamp), real_time_factor=0.0
    )
    while sim.time < 2.0 - 1e-9:
        runner.step()
    rates = {
        "clock": 100,
        "scan": 40,
        "odom": 50,
        "joint_states": 50,
        "ground_truth": 50,
        "radiation": 10,
        "points": 2,
    }
    for name, rate in rates.items():
        gaps = np.diff(stamps[name])
        np.testing.assert_allclose(gaps, 1.0 / rate, atol=1e-6, err_msg=name)
    # Radiation readings cover back-to-back dwells: their sum is the total time.
    assert len(stamps["radiation"]) == 20


def test_radiation_dwell_is_the_stream_period() -> None:
    sim = Simulation(room_world(), SimConfig())
    readings: list[Any] = []
    runner = SimRunner(
        sim, lambda name, message: readings.append(message) if name == "radiation" else None
    )
    while sim.time < 1.0 - 1e-9:
        runner.step()
    assert all(r.dwell_s == pytest.approx(0.1) for r in readings)
    assert sum(r.dwell_s for r in readings) == pytest.approx(1.0)


def test_reset_restarts_the_schedule() -> None:
    sim = Simulation(room_world(), SimConfig())
    stamps: list[float] = []
    runner = SimRunner(
        sim, lambda name, message: stamps.append(message.stamp) if name == "scan" else None
    )
    for _ in range(100):
        runner.step()
    runner.reset()
    stamps.clear()
    for _ in range(100):
        runner.step()
    assert stamps[0] == pytest.approx(
        1.0 / sim.config.lidar_hz
    )  # first scan one period after t = 0


def test_pacer_holds_sim_time_to_the_factor() -> None:
    stop = threading.Event()
    pacer = Pacer(10.0)
    start = time.monotonic()
    pacer.wait(0.0, stop)  # anchors
    for k in range(1, 51):
        pacer.wait(k * 0.01, stop)  # 0.5 sim s at 10× ≥ 0.05 wall s
    assert time.monotonic() - start >= 0.049
    fast = Pacer(0.0)
    begin = time.monotonic()
    for k in range(1000):
        fast.wait(k * 1.0, stop)
    assert time.monotonic() - begin < 0.5


def test_inbox_keeps_the_latest_twist_and_runs_calls_on_the_owner_thread() -> None:
    inbox = CommandInbox()
    inbox.post_twist(Twist(linear_x=0.1))
    inbox.post_twist(Twist(linear_x=0.2))
    twist, trajectory, calls = inbox.take()
    assert twist is not None and twist.linear_x == 0.2 and trajectory is None and not calls
    assert not inbox.pending

    results: list[Any] = []
    owner = threading.get_ident()

    def worker() -> None:
        results.append(inbox.call(lambda: threading.get_ident()))
        try:
            inbox.call(lambda: (_ for _ in ()).throw(SimError("nope", code="x")))
        except SimError as exc:
            results.append(exc.code)

    thread = threading.Thread(target=worker)
    thread.start()
    deadline = time.monotonic() + 5.0
    while len(results) < 2 and time.monotonic() < deadline:
        if inbox.pending:
            for function, future in inbox.take()[2]:
                try:
                    future.set_result(function())
                except Exception as exc:
                    future.set_exception(exc)
    thread.join(5.0)
    assert results == [owner, "x"]
