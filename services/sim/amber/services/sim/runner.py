"""Scheduling of the sim loop: sensor streams at sim-time rates, wall-clock pacing, and a
thread-safe command inbox (no bus here; the node wires these to Zenoh).

One thread owns the :class:`~amber.services.sim.core.Simulation` (the sim thread).
Other threads (Zenoh callbacks, query workers) only hand things to it through
:class:`CommandInbox`: callbacks store the latest command under a lock and return at
once; query workers post a function and wait for the sim thread's result.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from functools import partial
from typing import Any, TypeVar

import msgspec

from amber.common.messages.core import Clock, JointTrajectory, Twist
from amber.common.robot import DEPTH_SENSORS
from amber.services.sim.core import Simulation

T = TypeVar("T")

Emit = Callable[[str, msgspec.Struct], None]
"""Receives each produced message with its stream name (``scan``, ``odom``, ...)."""


def points_stream(frame: str) -> str:
    """Stream name of a depth camera's clouds: ``points`` for ``depth_sensor``, else
    ``points_<name>`` for ``depth_<name>`` (the key's last part, see ``Keys.sim_points_of``)."""
    return "points" if frame == "depth_sensor" else "points_" + frame.removeprefix("depth_")


STREAMS = (
    "clock",
    "scan",
    "odom",
    "joint_states",
    "ground_truth",
    "radiation",
    *(points_stream(m.frame) for m in DEPTH_SENSORS),
    "safety",
)
"""Stream names, in the order they are produced within one step."""


@dataclass
class _Stream:
    name: str
    period: float
    produce: Callable[[], msgspec.Struct]
    next_due: float = 0.0


class SimRunner:
    """Steps a :class:`Simulation` and emits every sensor stream at its rate in sim time.

    Rates come from ``sim.config`` (``clock_hz``, ``lidar_hz``, ``odometry_hz``,
    ``joint_states_hz``, ``ground_truth_hz``, ``radiation_hz``, ``depth_hz``, ``safety_hz``). A stream is
    due every ``1/rate`` sim s; it is produced on the first physics step at or after
    that time (so stamps jitter by at most one step, the average rate is exact). The
    radiation stream integrates over its own period (``dwell = 1/radiation_hz``).
    """

    def __init__(
        self, sim: Simulation, emit: Emit, *, real_time_factor: float | None = None
    ) -> None:
        self.sim = sim
        self.emit = emit
        self.real_time_factor = (
            sim.config.real_time_factor if real_time_factor is None else real_time_factor
        )
        # The factor the node actually paces at while a pace hold caps it (None: none).
        self.held_factor: float | None = None
        self.paused = False
        cfg = sim.config
        dwell = 1.0 / cfg.radiation_hz
        self.streams = [
            _Stream("clock", 1.0 / cfg.clock_hz, self.clock_message),
            _Stream("scan", 1.0 / cfg.lidar_hz, sim.scan),
            _Stream("odom", 1.0 / cfg.odometry_hz, sim.odometry),
            _Stream("joint_states", 1.0 / cfg.joint_states_hz, sim.joint_states),
            _Stream("ground_truth", 1.0 / cfg.ground_truth_hz, sim.ground_truth),
            _Stream("radiation", dwell, lambda: sim.radiation(dwell)),
            *(
                _Stream(points_stream(m.frame), 1.0 / cfg.depth_hz, partial(sim.points, m))
                for m in DEPTH_SENSORS
            ),
            _Stream("safety", 1.0 / cfg.safety_hz, sim.safety_status),
        ]
        self.emitted = 0
        self._reschedule()

    def clock_message(self) -> Clock:
        """The current ``Clock`` (its factor is the one paced at, a hold's cap included)."""
        factor = self.real_time_factor if self.held_factor is None else self.held_factor
        return Clock(stamp=self.sim.time, real_time_factor=factor, paused=self.paused)

    def _reschedule(self) -> None:
        now = self.sim.time
        for stream in self.streams:
            # First due one period after now (radiation integrates the past period).
            stream.next_due = now + stream.period
        self._next_any = min(stream.next_due for stream in self.streams)

    def step(self) -> None:
        """One physics step, then every stream that is due."""
        sim = self.sim
        sim.step()
        now = sim.data.time + 1e-9
        if now < self._next_any:
            return
        for stream in self.streams:
            if now >= stream.next_due:
                self.emit(stream.name, stream.produce())
                self.emitted += 1
                stream.next_due += stream.period
                if stream.next_due <= now:  # fell behind (rate > physics rate): no burst
                    stream.next_due = now + stream.period
        self._next_any = min(stream.next_due for stream in self.streams)

    def reset(self) -> None:
        """Reset the simulation and the schedule."""
        self.sim.reset()
        self._reschedule()

    def restore(self, stamp: float, base: tuple[float, float, float], arm: Sequence[float]) -> None:
        """Continue from a stored state (:meth:`Simulation.restore`) and reschedule."""
        self.sim.restore(stamp, base, arm)
        self._reschedule()


class Pacer:
    """Keeps sim time at ``real_time_factor`` × wall time (0: as fast as possible).

    Anchored at a (wall, sim) pair; re-anchored when the factor changes, after a pause,
    or when the loop falls more than ``max_lag_s`` wall s behind (no burst catch-up).
    """

    def __init__(self, real_time_factor: float, *, max_lag_s: float = 0.25) -> None:
        self.real_time_factor = real_time_factor
        self.max_lag_s = max_lag_s
        self._anchor_wall = time.monotonic()
        self._anchor_sim = 0.0
        self._anchored = False

    def reanchor(self, sim_time: float) -> None:
        """Start pacing afresh from ``sim_time`` now."""
        self._anchor_wall = time.monotonic()
        self._anchor_sim = sim_time
        self._anchored = True

    def set_rate(self, real_time_factor: float, sim_time: float) -> None:
        """Change the factor (re-anchors)."""
        self.real_time_factor = real_time_factor
        self.reanchor(sim_time)

    def wait(self, sim_time: float, stop: threading.Event) -> None:
        """Sleep until the wall clock catches up with ``sim_time`` (or ``stop`` is set)."""
        if self.real_time_factor <= 0.0:
            return
        if not self._anchored:
            self.reanchor(sim_time)
            return
        target = self._anchor_wall + (sim_time - self._anchor_sim) / self.real_time_factor
        delay = target - time.monotonic()
        if delay > 0.001:  # sleep in ≥ 1 ms chunks; finer sleeps cost more than they gain
            stop.wait(delay)
        elif delay < -self.max_lag_s:
            self.reanchor(sim_time)


class CommandInbox:
    """Thread-safe hand-over of commands to the sim thread.

    ``post_twist`` / ``post_trajectory`` are for Zenoh callbacks: they store the latest
    message under a lock and return. ``call`` is for query workers: it runs a function
    on the sim thread and waits (wall ``timeout``) for its result or exception.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._twist: Twist | None = None
        self._trajectory: JointTrajectory | None = None
        self._calls: deque[tuple[Callable[[], Any], Future[Any]]] = deque()
        self._pending = False
        self.twists_received = 0
        self.trajectories_received = 0

    def post_twist(self, twist: Twist) -> None:
        """Store the latest base velocity command."""
        with self._lock:
            self._twist = twist
            self.twists_received += 1
            self._pending = True

    def post_trajectory(self, trajectory: JointTrajectory) -> None:
        """Store the latest published arm trajectory."""
        with self._lock:
            self._trajectory = trajectory
            self.trajectories_received += 1
            self._pending = True

    def call(self, function: Callable[[], T], *, timeout: float = 5.0) -> T:
        """Run ``function`` on the sim thread; return its result or raise its exception."""
        future: Future[T] = Future()
        with self._lock:
            self._calls.append((function, future))
            self._pending = True
        return future.result(timeout=timeout)

    @property
    def pending(self) -> bool:
        """True if anything waits (a cheap unlocked read, checked every step)."""
        return self._pending

    def take(
        self,
    ) -> tuple[Twist | None, JointTrajectory | None, list[tuple[Callable[[], Any], Future[Any]]]]:
        """Take everything posted so far (sim thread)."""
        with self._lock:
            twist, trajectory = self._twist, self._trajectory
            calls = list(self._calls)
            self._twist = self._trajectory = None
            self._calls.clear()
            self._pending = False
        return twist, trajectory, calls
