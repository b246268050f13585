"""The adaptive real-time factor across processes: the sim (``--rtf max``) slows down when
a consumer's stamps lag, and speeds up again when the consumer keeps up or goes quiet.

The consumer is this test: it answers each clock tick with a ``localization/pose``
stamped with that tick, either at once or after a fixed wall-clock processing time.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from amber.common.bus import publisher_for, subscribe
from amber.common.messages.core import Clock, PaceHold, PoseWithCovariance
from amber.common.pace import PaceHolder
from amber.common.topics import topic
from amber.services.sim.adapt import AdaptiveRateConfig

pytestmark = pytest.mark.integration

CEILING = 24.0
WORK_WALL_S = 0.04
"""The slow consumer's processing time per message, wall s: it keeps up only while
rtf × 0.04 stays within the law's lag band (0.075–0.15 sim s), i.e. rtf ≲ 4."""


class Consumer:
    """Answers the newest clock tick with a pose stamped with it (thread)."""

    def __init__(self, stack: Any) -> None:
        self.pub = publisher_for(stack.session, stack.keys.robot, topic("localization/pose"))
        self.cond = threading.Condition()
        self.clock: Clock | None = None
        self.factors: list[tuple[float, float]] = []  # (wall, clock's real_time_factor)
        self.work_s = 0.0
        self.answering = True
        self.stop = threading.Event()
        self.sub = subscribe(stack.session, stack.keys.sim_clock, Clock, self.on_clock)
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def on_clock(self, message: Clock) -> None:
        with self.cond:
            self.clock = message
            self.factors.append((time.monotonic(), message.real_time_factor))
            self.cond.notify_all()

    def _newer(self, after: float) -> bool:
        return self.clock is not None and self.clock.stamp > after

    def run(self) -> None:
        seen = -1.0
        while not self.stop.is_set():
            with self.cond:
                self.cond.wait_for(lambda after=seen: self._newer(after), timeout=0.5)
                clock = self.clock
            if clock is None or clock.stamp <= seen:
                continue
            seen = clock.stamp
            if self.work_s > 0.0:
                end = time.perf_counter() + self.work_s
                while time.perf_counter() < end and not self.stop.is_set():
                    self.stop.wait(0.002)  # the consumer's own processing time
            if self.answering:
                self.pub.put(PoseWithCovariance(stamp=clock.stamp, frame_id="map"))

    def factor(self) -> float:
        with self.cond:
            return self.factors[-1][1] if self.factors else 0.0

    def wait_factor(self, predicate: Any, timeout: float) -> float:
        """Wait (wall ``timeout``) until the clock's factor satisfies ``predicate``."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                value = self.factors[-1][1] if self.factors else 0.0
                if self.factors and predicate(value):
                    return value
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"real-time factor {value:.2f} after {timeout} s")
                self.cond.wait(left)


def test_the_sim_slows_down_for_a_lagging_consumer_and_speeds_up_again(stack: Any) -> None:
    stack.start(
        "sim",
        "--rtf",
        "max",
        "--seed",
        "3",
        "--set",
        f"adaptive.max_factor={CEILING}",
        "--set",
        "adaptive.stale_wall_s=1.0",
    )
    stack.wait_alive("sim", timeout=60)
    consumer = Consumer(stack)
    try:
        # A consumer that answers at once: nothing holds the factor below its ceiling.
        assert consumer.wait_factor(lambda f: f >= CEILING, timeout=20) == CEILING
        # Slow to 0.04 wall s per answer: the factor comes down to where it keeps up.
        consumer.work_s = WORK_WALL_S
        slowed = consumer.wait_factor(lambda f: f <= 0.15 / WORK_WALL_S * 1.3, timeout=20)
        assert slowed >= AdaptiveRateConfig().min_factor
        # Quiet (e.g. the consumer stopped): after stale_wall_s it no longer holds the sim.
        consumer.answering = False
        assert consumer.wait_factor(lambda f: f >= CEILING, timeout=30) == CEILING
    finally:
        consumer.stop.set()
        consumer.thread.join(timeout=5)


def test_a_pace_hold_paces_the_sim_at_real_time_until_released_or_lapsed(stack: Any) -> None:
    stack.start("sim", "--rtf", "8", "--seed", "3")
    stack.wait_alive("sim", timeout=60)
    consumer = Consumer(stack)
    consumer.answering = False
    pace_pub = publisher_for(stack.session, stack.keys.robot, topic("sim/cmd/pace"))
    holder = PaceHolder(pace_pub.put, "itest", lambda: 0.0, lease_s=0.5)
    try:
        assert consumer.wait_factor(lambda f: f == 8.0, timeout=20) == 8.0
        with holder.hold():
            assert consumer.wait_factor(lambda f: f == 1.0, timeout=10) == 1.0
            # held past several leases (renewed), the sim keeps real time: one sim s
            # takes about one wall s (at rtf 8 it would take 0.125)
            with consumer.cond:
                consumer.cond.wait_for(lambda: consumer.clock is not None, timeout=5)
                assert consumer.clock is not None
                sim0, wall0 = consumer.clock.stamp, time.monotonic()
                assert consumer.cond.wait_for(
                    lambda: consumer.clock is not None and consumer.clock.stamp >= sim0 + 1.5,
                    timeout=10,
                )
                rate = (consumer.clock.stamp - sim0) / (time.monotonic() - wall0)
            assert 0.5 <= rate <= 1.5, rate
            assert consumer.factor() == 1.0
        assert consumer.wait_factor(lambda f: f == 8.0, timeout=10) == 8.0
        # a holder that dies (never releases) holds no longer than its lease
        pace_pub.put(PaceHold(stamp=0.0, source="dead", lease_s=0.5))
        assert consumer.wait_factor(lambda f: f == 1.0, timeout=10) == 1.0
        assert consumer.wait_factor(lambda f: f == 8.0, timeout=10) == 8.0
    finally:
        consumer.stop.set()
        consumer.thread.join(timeout=5)
