"""Adaptive real-time factor: the sim slows down when a consumer falls behind.

A controller that runs its loop in sim time (the base planner at 20 Hz, localisation at
the scan rate) keeps its deadlines only while its work per period takes less wall time
than ``period / rtf``. When it does not, it skips periods or drops scans, and the mission
changes with the machine's load. The sim sees that from the stamps consumers send back:

* ``base_command``: the sim stamp of the latest ``sim/cmd/base_velocity`` (the control
  tick that produced it), counted while the base is being driven (a non-zero command);
* ``localization``: the scan stamp of the latest ``localization/pose``.

``lag = sim time − stamp`` of each source, in sim s. A source silent for ``stale_wall_s``
wall seconds (a stopped service, an idle planner) is left out, so a dead consumer never
stalls the sim. Every ``period_s`` sim seconds the largest lag sets the factor
(multiplicative decrease, multiplicative increase):

* ``lag > lag_high_s``: ``rtf ← max(min_factor, rtf × decrease)``;
* ``lag < lag_low_s``: ``rtf ← min(max_factor, rtf × increase)``;
* in between: unchanged (a dead band, so the factor does not hunt).

The lag a consumer shows is about its processing latency × rtf, so the factor settles
where each consumer's latency in sim time stays within ``lag_high_s``.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import msgspec

from amber.common.params import require


class AdaptiveRateConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The adaptation law's parameters (module docstring).

    Attributes:
        enabled: Adapt the real-time factor to the consumers' lag (``--rtf max`` turns it
            on); off, the sim paces at ``real_time_factor`` whatever the consumers do.
        min_factor: Lowest factor the law goes down to, sim s per wall s (below real
            time: at a load of 38 on the 2 cores localisation fell behind even at 1×).
        max_factor: Highest factor the law goes up to, sim s per wall s (``--rtf max``
            starts there).
        lag_high_s: A consumer lag above this slows the sim down, sim s (3 scan periods
            at 20 Hz: localisation has dropped at most two scans).
        lag_low_s: Every consumer's lag below this lets the sim speed up, sim s.
        decrease: Factor applied to the rate when a lag is above ``lag_high_s`` (< 1).
        increase: Factor applied to the rate when every lag is below ``lag_low_s`` (> 1).
        period_s: Sim seconds between two updates of the rate.
        stale_wall_s: A source that sent nothing for this many wall seconds is left out
            (an idle or stopped consumer), wall s.
    """

    enabled: bool = False
    min_factor: float = 0.25
    max_factor: float = 40.0
    lag_high_s: float = 0.15
    lag_low_s: float = 0.075
    decrease: float = 0.8
    increase: float = 1.05
    period_s: float = 0.25
    stale_wall_s: float = 2.0

    def __post_init__(self) -> None:
        require(
            0.0 < self.min_factor <= self.max_factor, "min_factor", "must be in (0, max_factor]"
        )
        require(math.isfinite(self.max_factor), "max_factor", "must be finite")
        require(0.0 <= self.lag_low_s < self.lag_high_s, "lag_low_s", "must be in [0, lag_high_s)")
        require(0.0 < self.decrease < 1.0, "decrease", "must be in (0, 1)")
        require(self.increase > 1.0, "increase", "must be > 1")
        require(self.period_s > 0.0, "period_s", "must be > 0")
        require(self.stale_wall_s > 0.0, "stale_wall_s", "must be > 0")


@dataclass
class _Source:
    stamp: float
    wall: float
    active: bool


class AdaptiveRate:
    """The adaptation law on the sim thread (no clock of its own: callers pass times).

    Args:
        config: The law's parameters.
        initial: Starting factor, sim s per wall s (clamped to the law's range).
    """

    def __init__(self, config: AdaptiveRateConfig, initial: float) -> None:
        self.config = config
        self.factor = min(max(initial, config.min_factor), config.max_factor)
        self._sources: dict[str, _Source] = {}
        self._lock = threading.Lock()  # observe() runs on bus callbacks, update() on the sim
        self._next_update = -math.inf
        self.updates = 0
        self.decreases = 0
        self.max_lag_seen = 0.0

    def observe(self, name: str, stamp: float, wall: float, *, active: bool = True) -> None:
        """A consumer's message stamped ``stamp`` (sim s) arrived at ``wall`` (wall s);
        ``active`` False: the source has nothing to keep up with (e.g. a zero command)."""
        with self._lock:
            self._sources[name] = _Source(stamp, wall, active)

    def lag(self, sim_now: float, wall_now: float) -> float:
        """Largest lag of the fresh, active sources, sim s (0 if none)."""
        with self._lock:
            sources = list(self._sources.values())
        lags = [
            sim_now - s.stamp
            for s in sources
            if s.active and wall_now - s.wall <= self.config.stale_wall_s
        ]
        return max(lags, default=0.0)

    def update(self, sim_now: float, wall_now: float) -> float | None:
        """Apply the law if ``period_s`` sim seconds passed; the new factor if it changed."""
        if sim_now < self._next_update:
            return None
        self._next_update = sim_now + self.config.period_s
        self.updates += 1
        cfg = self.config
        lag = self.lag(sim_now, wall_now)
        self.max_lag_seen = max(self.max_lag_seen, lag)
        if lag > cfg.lag_high_s:
            new = max(cfg.min_factor, self.factor * cfg.decrease)
            self.decreases += 1
        elif lag < cfg.lag_low_s:
            new = min(cfg.max_factor, self.factor * cfg.increase)
        else:
            return None
        if new == self.factor:
            return None
        self.factor = new
        return new

    def reset(self) -> None:
        """Forget every source (the sim was reset: old stamps are from another timeline)."""
        with self._lock:
            self._sources.clear()
        self._next_update = -math.inf


class PaceHoldConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Pace holds: while a service computes what the robot stands waiting for (an arm
    plan, a source estimate), the sim paces at no more than ``factor``.

    At ``rtf`` N a planner's W wall seconds cost N·W sim seconds of a robot standing still,
    so the mission's sim time grows with the machine's load and the chosen rtf. A real
    robot on the same computer waits W seconds: holding the sim at real time while the
    work runs makes those waits what they would be on the robot, whatever the rtf.

    Attributes:
        enabled: Honour holds on ``sim/cmd/pace``; off, they are ignored.
        factor: Highest real-time factor while any hold is in force, sim s per wall s
            (1: the waits cost what they would on a robot with this computer).
        max_lease_s: Longest lease a hold may ask for, wall s (a longer one is cut to
            this, so a stuck holder's hold lapses soon after it stops renewing).
        max_hold_wall_s: A source holding without a break for longer than this is ignored
            until it releases, wall s (a holder stuck in a loop that keeps renewing
            cannot keep the sim slow for ever; the arm planner's worst plan is ~30 s).
        poll_wall_s: How often the sim loop looks at the holds, wall s (a hold takes
            effect, and a lapsed one ends, within this).
    """

    enabled: bool = True
    factor: float = 1.0
    max_lease_s: float = 10.0
    max_hold_wall_s: float = 300.0
    poll_wall_s: float = 0.005

    def __post_init__(self) -> None:
        require(self.factor > 0.0 and math.isfinite(self.factor), "factor", "must be > 0")
        require(self.max_lease_s > 0.0, "max_lease_s", "must be > 0")
        require(self.max_hold_wall_s > 0.0, "max_hold_wall_s", "must be > 0")
        require(self.poll_wall_s > 0.0, "poll_wall_s", "must be > 0")


@dataclass
class _Hold:
    since_wall: float
    expires_wall: float
    overlong: bool = False  # held past max_hold_wall_s: ignored until released


class PaceHolds:
    """The holds in force, by source (callers pass wall times; thread-safe).

    Args:
        config: The holds' parameters.
    """

    def __init__(self, config: PaceHoldConfig) -> None:
        self.config = config
        self._holds: dict[str, _Hold] = {}
        self._lock = threading.Lock()  # hold() runs on bus callbacks, active() on the sim
        self.overlong = 0

    def hold(self, source: str, holding: bool, lease_s: float, wall: float) -> None:
        """``source`` holds (or renews) for ``lease_s`` wall s from ``wall``, or releases."""
        if not self.config.enabled:
            return
        with self._lock:
            if not holding:
                self._holds.pop(source, None)
                return
            lease = min(max(lease_s, 0.0), self.config.max_lease_s)
            previous = self._holds.get(source)
            if previous is None:
                self._holds[source] = _Hold(wall, wall + lease)
            else:
                previous.expires_wall = wall + lease

    def active(self, wall: float) -> list[str]:
        """The sources whose holds are in force at ``wall`` (lapsed ones are dropped;
        one held for longer than ``max_hold_wall_s`` is kept but not counted)."""
        with self._lock:
            for source in [s for s, h in self._holds.items() if h.expires_wall <= wall]:
                del self._holds[source]
            live = []
            for source, hold in self._holds.items():
                if not hold.overlong and wall - hold.since_wall > self.config.max_hold_wall_s:
                    hold.overlong = True
                    self.overlong += 1
                if not hold.overlong:
                    live.append(source)
            return live

    def cap(self, factor: float, wall: float) -> float:
        """The factor to pace at given the configured ``factor``, sim s per wall s (0, as
        fast as possible, counts as unbounded)."""
        if not self.active(wall):
            return factor
        if factor <= 0.0:
            return self.config.factor
        return min(factor, self.config.factor)
