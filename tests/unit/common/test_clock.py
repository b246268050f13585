"""SimClock waits and rates follow fed sim time, not the wall clock."""

from __future__ import annotations

import threading

import pytest

from amber.common.clock import Rate, SimClock
from amber.common.errors import TimeoutExpired


def feed(clock: SimClock, stamps: list[float], started: threading.Event) -> None:
    started.wait()
    for stamp in stamps:
        clock.update(stamp)


def test_sleep_until_returns_when_sim_time_reaches_the_stamp() -> None:
    clock = SimClock()
    clock.update(0.0)
    started = threading.Event()
    feeder = threading.Thread(target=feed, args=(clock, [i * 0.01 for i in range(1, 301)], started))
    feeder.start()
    started.set()
    clock.sleep_until(2.0, wall_timeout=10)
    assert clock.now() >= 2.0
    feeder.join()


def test_wait_for_times_out_in_sim_time() -> None:
    clock = SimClock()
    clock.update(0.0)
    started = threading.Event()
    feeder = threading.Thread(
        target=feed, args=(clock, [i * 0.01 for i in range(1, 1001)], started)
    )
    feeder.start()
    started.set()
    with pytest.raises(TimeoutExpired, match="sim s"):
        clock.wait_for(lambda: False, sim_timeout=1.0, wall_timeout=10)
    assert clock.now() >= 1.0
    feeder.join()


def test_rate_ticks_on_period_boundaries_without_catch_up() -> None:
    clock = SimClock()
    clock.update(0.0)
    rate = Rate(clock, 10.0)
    ticks: list[float] = []
    ticked = threading.Semaphore(0)
    body_done = threading.Event()

    def loop() -> None:
        for i in range(4):
            ticks.append(rate.sleep(wall_timeout=10))
            ticked.release()
            if i == 2:
                body_done.wait(10)  # a loop body that overruns while sim time goes on

    consumer = threading.Thread(target=loop)
    consumer.start()
    # Advance in 1 ms steps; at each boundary wait until the loop has ticked.
    for ms in range(1, 301):
        clock.update(ms / 1000)
        if ms % 100 == 0:
            assert ticked.acquire(timeout=10)
    # The loop overran: time jumps 0.3 -> 0.75 s; the next tick is the 0.8 s boundary.
    clock.update(0.75)
    body_done.set()
    # Feed on until the loop ticks again (checking for the tick after each step).
    fourth = False
    for ms in range(751, 5001):
        clock.update(ms / 1000)
        if ticked.acquire(timeout=0.002):
            fourth = True
            break
    assert fourth
    consumer.join(10)
    assert [round(t, 3) for t in ticks[:3]] == [0.1, 0.2, 0.3]
    # No burst of catch-up ticks for the missed 0.4-0.7 s boundaries.
    assert ticks[3] >= 0.8 - 1e-6


def test_no_clock_times_out_on_the_wall() -> None:
    with pytest.raises(TimeoutExpired, match="no sim clock"):
        SimClock().wait_for(lambda: True, sim_timeout=1.0, wall_timeout=0.2)
