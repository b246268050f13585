"""Simulation time on the client side.

Simulation time rules everything: control rates, timeouts and dwell
times are in sim seconds, so behaviour does not change with the real-time factor or
machine load. :class:`SimClock` follows ``<robot>/sim/clock`` (or any stamped stream
fed to :meth:`SimClock.update`) and lets a thread wait for a sim time or run a loop
at a sim-time rate.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from collections.abc import Callable

import zenoh

from amber.common.bus import subscribe
from amber.common.errors import TimeoutExpired
from amber.common.keys import Keys
from amber.common.messages.core import Clock

RTF_MAX = math.inf
"""``--rtf max``: the sim adapts its real-time factor to its consumers (the sim's
``adaptive`` parameters), from its ceiling down to what they keep up with."""


def parse_real_time_factor(text: str) -> float:
    """A ``--rtf`` value: a factor ≥ 0 (0: as fast as possible) or ``max`` (:data:`RTF_MAX`).

    Raises:
        argparse.ArgumentTypeError: anything else (so argparse reports it as a usage error).
    """
    if text.strip().lower() == "max":
        return RTF_MAX
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"must be a number >= 0 or max, got {text!r}")
    return value


def format_real_time_factor(value: float) -> str:
    """The ``--rtf`` argument for ``value`` (``max`` for :data:`RTF_MAX`)."""
    return "max" if math.isinf(value) else f"{value:g}"


class SimClock:
    """Latest simulation time, with waits in sim time.

    Every wait also takes a wall-clock ``wall_timeout`` so a stopped sim cannot hang
    the caller forever; waits raise :class:`TimeoutExpired` when it passes.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._now = -1.0
        self.real_time_factor = 1.0
        self.paused = False
        self._last_update_wall = 0.0

    @classmethod
    def attach(cls, session: zenoh.Session, keys: Keys) -> tuple[SimClock, object]:
        """A clock fed by ``keys.sim_clock``; returns the clock and the subscriber (keep it)."""
        clock = cls()
        subscriber = subscribe(session, keys.sim_clock, Clock, clock.on_clock)
        return clock, subscriber

    def on_clock(self, message: Clock) -> None:
        """Feed a ``Clock`` message."""
        self.real_time_factor = message.real_time_factor
        self.paused = message.paused
        self.update(message.stamp)

    def update(self, stamp: float) -> None:
        """Advance to ``stamp`` (sim s); a smaller stamp means the sim was reset."""
        with self._cond:
            self._now = stamp
            self._last_update_wall = time.monotonic()
            self._cond.notify_all()

    @property
    def started(self) -> bool:
        """True once any time has been received."""
        return self._now >= 0.0

    def now(self) -> float:
        """Latest sim time, s (−1 before the first clock message)."""
        return self._now

    def wall_age(self) -> float:
        """Wall seconds since the last update (inf before the first)."""
        return time.monotonic() - self._last_update_wall if self.started else float("inf")

    def wait_for(
        self, predicate: Callable[[], bool], *, sim_timeout: float, wall_timeout: float = 60.0
    ) -> None:
        """Wait until ``predicate()`` holds, re-checking on every clock tick.

        Raises:
            TimeoutExpired: if ``sim_timeout`` sim seconds or ``wall_timeout`` wall seconds pass.
        """
        wall_deadline = time.monotonic() + wall_timeout
        with self._cond:
            while self._now < 0:
                if not self._cond.wait(max(0.0, wall_deadline - time.monotonic())):
                    raise TimeoutExpired("no sim clock received")
            sim_deadline = self._now + sim_timeout
        while True:
            if predicate():
                return
            with self._cond:
                if self._now >= sim_deadline:
                    raise TimeoutExpired(f"condition not met within {sim_timeout:.2f} sim s")
                remaining = wall_deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutExpired(f"condition not met within {wall_timeout:.1f} wall s")
                self._cond.wait(min(remaining, 0.05))

    def sleep_until(self, stamp: float, *, wall_timeout: float = 60.0) -> None:
        """Block until sim time reaches ``stamp``."""
        wall_deadline = time.monotonic() + wall_timeout
        with self._cond:
            while self._now < stamp:
                remaining = wall_deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutExpired(
                        f"sim time did not reach {stamp:.3f} s within {wall_timeout:.1f} wall s"
                    )
                self._cond.wait(remaining)

    def sleep(self, duration: float, *, wall_timeout: float = 60.0) -> None:
        """Block for ``duration`` sim seconds."""
        if self._now < 0:
            self.wait_for(lambda: True, sim_timeout=0.0, wall_timeout=wall_timeout)
        self.sleep_until(self._now + duration, wall_timeout=wall_timeout)


class Rate:
    """A loop rate in sim time: ``rate.sleep()`` waits for the next period boundary.

    Boundaries are ``origin + k * period`` for integer k (no accumulated float drift).
    If the loop overran, the next boundary after now is used (no burst catch-up).
    """

    def __init__(self, clock: SimClock, hz: float) -> None:
        if hz <= 0:
            raise ValueError("rate must be positive")
        self.clock = clock
        self.period = 1.0 / hz
        # Boundaries count from construction (or from the first tick if the clock has not
        # started yet), so a loop's phase does not depend on when its thread got scheduled.
        self._origin = clock.now()
        self._k = 0

    def sleep(self, *, wall_timeout: float = 60.0) -> float:
        """Wait for the next tick; returns the sim time at wake-up."""
        now = self.clock.now()
        if self._origin < 0:
            self._origin = now
        self._k += 1
        boundary = self._origin + self._k * self.period
        if boundary < now - 1e-9:
            self._k = int((now - self._origin) / self.period + 1e-9) + 1
            boundary = self._origin + self._k * self.period
        self.clock.sleep_until(boundary - 1e-9, wall_timeout=wall_timeout)
        return self.clock.now()
