"""CPU per service during a run: what ``amber demo`` writes to ``cpu.json``.

The supervisor knows each service's process; :class:`CpuMeter` reads their CPU times
(user + system, every thread) with psutil at the start of the mission, every ``period_s`` wall seconds while it runs, and
at its end, together with the sim time of the same moment. The figures that matter:

* ``cpu_s_per_sim_s`` per service: CPU seconds spent per simulated second. A service
  keeps up at real-time factor ``r`` on ``n`` free cores only while the sum over every
  service is below ``n / r`` (and each single-threaded loop below ``1 / r``).
* ``real_time_factor_achieved``: mission sim seconds per wall second.
* ``load_average``: the machine's 1-minute load at the start and the end (2 cores here:
  above 2 the stack shares the CPU with other work).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import psutil


def process_cpu_s(pid: int) -> float:
    """CPU seconds (user + system, every thread) of process ``pid``; 0 if it is gone.

    A service runs in the process the supervisor started (``amber service NAME`` imports
    the node in-process), so its children are not searched: listing them scans every
    process on the machine, which cost more than the sample itself."""
    try:
        return float(sum(psutil.Process(pid).cpu_times()[:2]))
    except psutil.Error:
        return 0.0


@dataclass
class CpuSample:
    """CPU seconds per service at one moment, with the wall (monotonic) and sim time."""

    wall: float
    sim: float
    cpu_s: dict[str, float]


@dataclass
class CpuMeter:
    """Samples the CPU of the services in ``pids()`` (name → pid) against sim time.

    Args:
        pids: Current pid of each service (a restarted service has a new pid; its CPU
            counts from its restart, so a restart under-counts, never over-counts).
        sim_now: Current sim time, s.
        period_s: Wall seconds between samples of the timeline.
    """

    pids: Callable[[], Mapping[str, int]]
    sim_now: Callable[[], float]
    period_s: float = 5.0
    samples: list[CpuSample] = field(default_factory=list)
    load_start: float = 0.0
    load_end: float = 0.0

    def sample(self) -> CpuSample:
        """Take one sample and keep it."""
        sample = CpuSample(
            time.monotonic(),
            self.sim_now(),
            {name: process_cpu_s(pid) for name, pid in self.pids().items()},
        )
        self.samples.append(sample)
        return sample

    def start(self) -> None:
        """First sample (the mission's start)."""
        self.load_start = os.getloadavg()[0]
        self.samples.clear()
        self.sample()

    def tick(self) -> None:
        """Sample if ``period_s`` wall seconds passed since the last sample."""
        if self.samples and time.monotonic() - self.samples[-1].wall >= self.period_s:
            self.sample()

    def stop(self) -> None:
        """Last sample (the mission's end)."""
        self.sample()
        self.load_end = os.getloadavg()[0]

    def report(self) -> dict[str, Any]:
        """The figures (module docstring) and the timeline of samples."""
        if len(self.samples) < 2:
            return {}
        first, last = self.samples[0], self.samples[-1]
        sim = max(last.sim - first.sim, 1e-9)
        wall = max(last.wall - first.wall, 1e-9)
        cpu = {
            name: max(0.0, last.cpu_s.get(name, 0.0) - first.cpu_s.get(name, 0.0))
            for name in last.cpu_s
        }
        return {
            "sim_s": sim,
            "wall_s": wall,
            "real_time_factor_achieved": sim / wall,
            "cpu_s": cpu,
            "cpu_s_per_sim_s": {name: value / sim for name, value in cpu.items()},
            "cpu_s_per_sim_s_total": sum(cpu.values()) / sim,
            "cpu_cores_used": sum(cpu.values()) / wall,
            "load_average": [self.load_start, self.load_end],
            "timeline": [
                {"wall_s": s.wall - first.wall, "sim_s": s.sim - first.sim, "cpu_s": s.cpu_s}
                for s in self.samples
            ],
        }
