"""Benchmark of the simulation service: how much faster than real time it runs.

``amber bench sim [--json] [--duration S] [--world W] [--no-zenoh]``

Workload: the node's own loop (:class:`~amber.services.sim.runner.SimRunner`) on a
world, headless, as fast as possible (rtf 0), every sensor at its nominal rate
(clock 100 Hz, scan 20 Hz × 1081 beams, odometry / joint states / ground truth 50 Hz,
radiation 10 Hz, depth points 2 Hz), the base driving a slow circle and the arm
following a trajectory back and forth, so contacts, servos and odometry all work.
Every message is encoded and, unless ``--no-zenoh``, published through a Zenoh peer
session on loopback exactly as the node does (no subscriber, so the figure is the
sim's cost, not a consumer's).

Reported: ``real_time_factor`` (sim s per wall s over the run), ``cpu_real_time_factor``
(sim s per CPU s of this process, all threads: the sim's own cost, less sensitive to
other load on a shared machine), ``lidar_scan_ms``
(median wall time of one ``Simulation.scan()``), ``physics_step_us`` (median of
``Simulation.step()`` alone), ``messages_per_s`` (published messages per wall s).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from amber.common.codec import encode
from amber.common.messages.core import JointTrajectory, JointTrajectoryPoint
from amber.common.robot import ARM_HOME, ARM_JOINTS
from amber.common.world import load_world
from amber.services.sim.core import SimConfig, Simulation
from amber.services.sim.node import resolve_world
from amber.services.sim.runner import SimRunner


def arm_sweep(sim: Simulation, duration_s: float) -> JointTrajectory:
    """A smooth out-and-back arm move from the current configuration (~half speed)."""
    start = sim.arm_positions()
    goal = np.array(ARM_HOME) + np.array([1.2, 0.6, -0.8, 0.5, 0.0, 1.0])
    times = np.linspace(0.0, duration_s, 41)
    phase = 0.5 - 0.5 * np.cos(2.0 * math.pi * times / duration_s)  # 0 → 1 → 0
    rate = math.pi / duration_s * np.sin(2.0 * math.pi * times / duration_s)
    return JointTrajectory(
        joint_names=list(ARM_JOINTS),
        points=[
            JointTrajectoryPoint(
                positions=(start + s * (goal - start)).tolist(),
                velocities=(r * (goal - start)).tolist(),
                time_from_start=float(t),
            )
            for s, r, t in zip(phase, rate, times)
        ],
    )


def run(world_path: Path, duration_s: float, use_zenoh: bool) -> dict[str, Any]:
    """Run the benchmark and return the figures."""
    world = load_world(resolve_world(world_path))
    sim = Simulation(world, SimConfig(real_time_factor=0.0, seed=1))

    # Micro-benchmarks first (median of repeats).
    scan_times = []
    for _ in range(60):
        t0 = time.perf_counter()
        sim.scan()
        scan_times.append(time.perf_counter() - t0)
    step_times = []
    for _ in range(500):
        t0 = time.perf_counter()
        sim.step()
        step_times.append(time.perf_counter() - t0)
    sim.reset()

    with ExitStack() as stack:
        put: Callable[[str, bytes], None]
        if use_zenoh:
            import zenoh

            from amber.common.topics import encoding_name, published_by

            config = zenoh.Config()
            config.insert_json5("mode", '"peer"')
            config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
            config.insert_json5("scouting/multicast/enabled", "false")
            session = stack.enter_context(zenoh.open(config))
            publishers = {
                topic.short: session.declare_publisher(
                    topic.key("bench"), encoding=zenoh.Encoding(encoding_name(topic.type))
                )
                for topic in published_by("sim")
            }

            def put(name: str, payload: bytes) -> None:
                publishers[name].put(payload)

        else:

            def put(name: str, payload: bytes) -> None:
                pass

        counts: dict[str, int] = {}

        def emit(name: str, message: msgspec.Struct) -> None:
            put(name, encode(message))
            counts[name] = counts.get(name, 0) + 1

        runner = SimRunner(sim, emit, real_time_factor=0.0)
        sweep_s = 4.0
        next_sweep = 0.0
        t0 = time.perf_counter()
        cpu0 = time.process_time()
        data = sim.data
        while data.time < duration_s:
            if data.time >= next_sweep and sim.arm_idle:
                sim.execute_trajectory(arm_sweep(sim, sweep_s))
                next_sweep = data.time + sweep_s
            if runner.streams[2].next_due <= data.time + sim.config.timestep:
                # Re-command at the odometry rate, as a local planner would.
                sim.set_base_velocity(0.25, 0.3)
            runner.step()
        wall = time.perf_counter() - t0
        cpu = time.process_time() - cpu0

    total = sum(counts.values())
    return {
        "benchmark": "sim",
        "world": world.name,
        "sim_duration_s": round(sim.time, 3),
        "wall_duration_s": round(wall, 3),
        "real_time_factor": round(sim.time / wall, 2),
        "cpu_real_time_factor": round(sim.time / cpu, 2),
        "cpu_s": round(cpu, 3),
        "lidar_scan_ms": round(1e3 * statistics.median(scan_times), 4),
        "lidar_beams": sim.config.lidar_beams,
        "physics_step_us": round(1e6 * statistics.median(step_times), 2),
        "timestep_s": sim.config.timestep,
        "messages_per_s": round(total / wall, 1),
        "messages": counts,
        "zenoh": use_zenoh,
        "machine": f"{platform.machine()} {platform.python_implementation()} {platform.python_version()}",
    }


def main(argv: Sequence[str] | None = None) -> int:
    """``amber bench sim``."""
    parser = argparse.ArgumentParser(prog="amber bench sim", description=__doc__)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--duration", type=float, default=30.0, help="sim seconds to run")
    parser.add_argument("--world", type=Path, default=Path("worlds/default_room.toml"))
    parser.add_argument("--no-zenoh", action="store_true", help="encode only, do not publish")
    args = parser.parse_args(list(argv) if argv is not None else None)
    result = run(args.world, args.duration, not args.no_zenoh)
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"sim on {result['world']}: real-time factor {result['real_time_factor']}× "
            f"(per CPU second: {result['cpu_real_time_factor']}×) "
            f"({result['sim_duration_s']} sim s in {result['wall_duration_s']} wall s)\n"
            f"  lidar scan {result['lidar_scan_ms']} ms ({result['lidar_beams']} beams), "
            f"physics step {result['physics_step_us']} µs (dt {result['timestep_s']} s)\n"
            f"  {result['messages_per_s']} messages/s {'via Zenoh' if result['zenoh'] else '(encode only)'}",
            file=sys.stdout,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
