"""``amber bench localization [--json]``: AMCL + refinement against sim ground truth.

Runs the MuJoCo sim core in-process (no Zenoh: fast and deterministic) with its default
odometry noise (encoder noise, correlated slip, wheel-radius error) and lidar noise, on
``default_room`` and ``l_room`` (by default; also ``corridor`` and ``two_rooms``) with
their committed maps (or those in ``--maps DIR``). Per world:

* **drive**: from the start pose with the start pose given to the filter, a loop route is
  driven (steering on ground truth — the driver is the harness, not the pipeline)
  for at least ``--drive-m`` metres; RMS position and yaw error of the published pose
  over every scan of the drive.
* **stations**: the base then drives to station poses facing walls (as the mission
  does), stops, and stands still; the error is the worst over the scans between 4.5 and
  5 s after arriving, and the worst over stations is reported.
* **global**: fresh runs from a uniform prior (global localisation), one starting at each
  route waypoint, driving the route from there for ``--global-s``; the convergence time
  of a run is the sim time (from the prior) after which the error stays below 0.1 m and
  3° for the rest of the run; the worst run is reported (NaN if any run fails;
  ``--global-s 0`` skips it, e.g. in the corridor, whose two ends look alike).
* **update_ms**: median wall time of one full filter update (predict, likelihood, KLD
  resampling when due, cluster estimate, Gauss–Newton refinement) with exactly 1000
  particles and 60 beams, on the drive's scans (a second filter fed the same data).

Each figure is also given for the particle filter's own (cluster-mean) estimate before
the Gauss–Newton refinement (``filter_only_*``), from the same run.

The JSON object has the per-world figures under ``worlds`` and at the top level the
worst (max) over worlds of each error and of ``global_convergence_s``, the median
``update_ms``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from amber.common.geometry import SE2, quaternion_to_yaw, wrap_angle
from amber.common.occupancy import OccupancyMap, load_map
from amber.common.world import World, load_world
from amber.services.localization.amcl import AmclConfig
from amber.services.localization.service import LocalizationCore

ROOT = Path(__file__).resolve().parents[2]

#: Drive loops (map frame, m) clear of the obstacles, and station poses (x, y, yaw)
#: facing walls at mission-like stand-offs.
ROUTES: dict[str, list[tuple[float, float]]] = {
    "default_room": [(3.0, 2.5), (5.0, 2.2), (5.0, 4.2), (2.5, 4.2), (2.5, 2.0)],
    "l_room": [(1.5, 1.5), (6.0, 1.6), (6.0, 2.3), (2.5, 2.3), (2.5, 5.0), (0.9, 5.0), (0.9, 1.5)],
    # along the whole corridor and back, turning at the ends
    "corridor": [(1.5, 1.3), (10.5, 1.2), (10.5, 1.4), (1.5, 1.4)],
    # both rooms, through the 1.2 m door (y 1.4-2.6 m) twice
    "two_rooms": [
        (2.5, 1.5),
        (4.2, 2.0),
        (6.5, 2.0),
        (6.5, 3.2),
        (9.0, 3.0),
        (9.0, 2.2),
        (6.5, 2.0),
        (4.2, 2.0),
    ],
}
STATIONS: dict[str, list[tuple[float, float, float]]] = {
    "default_room": [
        (5.0, 1.9, 0.0),
        (5.0, 3.4, 0.0),
        (3.5, 4.1, math.pi / 2),
        (2.4, 2.5, math.pi),
    ],
    "l_room": [(6.0, 1.8, 0.0), (2.5, 4.4, 0.0), (1.0, 2.5, math.pi), (4.5, 2.2, math.pi / 2)],
    # facing the long walls at every few metres (the direction along the corridor rests
    # on the end walls alone) and one end wall
    "corridor": [
        (2.0, 0.9, -math.pi / 2),
        (4.0, 0.9, -math.pi / 2),
        (6.0, 0.9, -math.pi / 2),
        (8.0, 0.9, -math.pi / 2),
        (10.0, 0.9, -math.pi / 2),
        (9.0, 1.7, math.pi / 2),
        (5.0, 1.7, math.pi / 2),
        (1.0, 1.3, math.pi),
    ],
    # facing the partition from both sides, then the far wall
    "two_rooms": [
        (4.0, 0.8, 0.0),
        (4.0, 3.3, 0.0),
        (6.15, 3.3, math.pi),
        (6.15, 0.8, math.pi),
        (9.1, 2.5, 0.0),
    ],
}
#: Via points on the way to each station (the harness drives straight lines; these keep
#: it off the reflex corner of the L).
VIAS: dict[str, list[list[tuple[float, float]]]] = {
    "default_room": [[], [], [], []],
    "l_room": [[], [(2.5, 2.4)], [], []],
    "corridor": [[], [], [], [], [], [], [], []],
    "two_rooms": [[], [], [(4.3, 2.0), (5.8, 2.0)], [], []],
}

SCAN_PERIOD = 0.05
CONVERGED_POSITION_M = 0.1
CONVERGED_YAW_RAD = math.radians(3.0)


class Harness:
    """Steps the sim, feeds odometry and scans to localisation cores, drives the base."""

    def __init__(
        self, world: World, grid: OccupancyMap, seed: int, cores: list[LocalizationCore]
    ) -> None:
        from amber.services.sim.core import SimConfig, Simulation

        self.sim = Simulation(world, SimConfig(seed=seed))
        self.cores = cores
        self.grid = grid
        self.next_scan = SCAN_PERIOD
        self.last_odom_stamp = -1.0
        self.records: list[dict[str, float]] = []
        self.update_s: list[list[float]] = [[] for _ in cores]
        self.distance = 0.0
        self._last_truth = self.truth()

    def truth(self) -> SE2:
        gt = self.sim.ground_truth().pose.pose
        return SE2(gt.position.x, gt.position.y, quaternion_to_yaw(gt.orientation))

    def step(self, v: float, w: float, phase: str) -> None:
        """Advance one scan period with the command (v, w) re-sent every 0.1 s of sim time."""
        sim = self.sim
        end = self.next_scan
        sim.set_base_velocity(v, w)
        while sim.time < end - 1e-9:
            sim.step()
            odom = sim.odometry()
            if odom.stamp != self.last_odom_stamp:
                self.last_odom_stamp = odom.stamp
                for core in self.cores:
                    core.on_odometry(odom)
        self.next_scan += SCAN_PERIOD
        scan = sim.scan()
        truth = self.truth()
        self.distance += truth.distance(self._last_truth)
        self._last_truth = truth
        for i, core in enumerate(self.cores):
            began = time.perf_counter()
            message = core.process_scan(scan)
            self.update_s[i].append(time.perf_counter() - began)
            if i == 0 and message is not None:
                pose = message.pose.pose
                estimate = SE2(
                    pose.position.x, pose.position.y, quaternion_to_yaw(pose.orientation)
                )
                self.records.append(
                    {
                        "t": scan.stamp,
                        "phase": phase,  # type: ignore[dict-item]
                        "pos": estimate.distance(truth),
                        "yaw": abs(wrap_angle(estimate.yaw - truth.yaw)),
                        # The particle filter's own estimate, before refinement.
                        "pf_pos": core.last_estimate.cluster_pose.distance(truth)
                        if core.last_estimate
                        else math.nan,
                        "pf_yaw": abs(wrap_angle(core.last_estimate.cluster_pose.yaw - truth.yaw))
                        if core.last_estimate
                        else math.nan,
                    }
                )

    def drive_to(
        self,
        x: float,
        y: float,
        phase: str,
        *,
        speed: float = 0.4,
        tolerance: float = 0.08,
        timeout: float = 60.0,
    ) -> None:
        """Drive to (x, y): turn on the spot, then a heading controller, on ground truth."""
        t_end = self.sim.time + timeout
        while self.sim.time < t_end:
            truth = self.truth()
            dx, dy = x - truth.x, y - truth.y
            distance = math.hypot(dx, dy)
            if distance < tolerance:
                return
            alpha = wrap_angle(math.atan2(dy, dx) - truth.yaw)
            # Turn on the spot towards the goal, then drive with a heading controller, so
            # the legs between waypoints stay straight (and clear of the walls).
            if abs(alpha) > 0.25:
                v, w = 0.0, max(-0.8, min(0.8, 2.0 * alpha))
            else:
                v = min(speed, 0.8 * distance + 0.05) * math.cos(alpha)
                w = max(-0.8, min(0.8, 2.5 * alpha))
            self.step(v, w, phase)

    def turn_to(
        self, yaw: float, phase: str, *, tolerance: float = 0.02, timeout: float = 20.0
    ) -> None:
        """Rotate in place to ``yaw``."""
        t_end = self.sim.time + timeout
        while self.sim.time < t_end:
            error = wrap_angle(yaw - self.truth().yaw)
            if abs(error) < tolerance:
                return
            self.step(0.0, max(-0.8, min(0.8, 2.0 * error)), phase)

    def stand(self, duration: float, phase: str) -> None:
        """Stand still (zero command) for ``duration`` sim seconds."""
        t_end = self.sim.time + duration
        while self.sim.time < t_end - 1e-9:
            self.step(0.0, 0.0, phase)


def _rms(values: list[float]) -> float:
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else math.nan


def _global_run(
    world: World,
    grid: OccupancyMap,
    route: list[tuple[float, float]],
    first: int,
    *,
    seed: int,
    duration: float,
) -> float:
    """Sim seconds from a uniform prior until the error stays below the convergence bound
    (NaN if it never does, or only at the last scan). The base starts at route waypoint
    ``first``, facing the next one, and drives the route from there."""
    from amber.common.messages.localization import SetPoseRequest

    core = LocalizationCore(grid, seed=seed)
    core.set_pose(SetPoseRequest(global_=True))
    harness = Harness(world, grid, seed, [core])
    x0, y0 = route[first]
    x1, y1 = route[(first + 1) % len(route)]
    harness.sim.teleport_base(x0, y0, math.atan2(y1 - y0, x1 - x0))
    t0 = harness.sim.time
    legs = route[first + 1 :] + route[: first + 1]
    while harness.sim.time < t0 + duration:
        for x, y in legs:
            harness.drive_to(x, y, "global", timeout=max(0.1, t0 + duration - harness.sim.time))
            if harness.sim.time >= t0 + duration:
                break
    converged_at = math.nan
    for r in reversed(harness.records):
        if r["pos"] > CONVERGED_POSITION_M or r["yaw"] > CONVERGED_YAW_RAD:
            break
        converged_at = r["t"] - t0
    if harness.records and converged_at == harness.records[-1]["t"] - t0:
        converged_at = math.nan
    return converged_at


def run_world(
    name: str, *, drive_m: float, seed: int, global_s: float, maps: Path = ROOT / "maps"
) -> dict[str, Any]:
    """All figures for one world, on the map ``maps/<name>.yaml`` (``global_s`` ≤ 0
    skips global localisation)."""
    world = load_world(ROOT / "worlds" / f"{name}.toml")
    grid = load_map(maps / f"{name}.yaml")
    start = SE2(*world.start)
    main = LocalizationCore(grid, seed=seed)
    fixed = LocalizationCore(
        grid,
        AmclConfig(min_particles=1000, max_particles=1000, initial_particles=1000),
        seed=seed + 1,
    )
    from amber.common.messages.localization import SetPoseRequest

    request = SetPoseRequest(pose=start.to_pose())
    for core in (main, fixed):
        core.set_pose(request)
    harness = Harness(world, grid, seed, [main, fixed])
    route = ROUTES[name]
    lap = 0
    while harness.distance < drive_m and lap < 20:
        for x, y in route[1:] + route[:1]:
            harness.drive_to(x, y, "drive")
        lap += 1
    drive_distance = harness.distance
    drive = [r for r in harness.records if r["phase"] == "drive"]
    station_pos: list[float] = []
    pf_station_pos: list[float] = []
    pf_station_yaw: list[float] = []
    station_yaw: list[float] = []
    for k, (x, y, yaw) in enumerate(STATIONS[name]):
        for vx, vy in VIAS[name][k]:
            harness.drive_to(vx, vy, "transit")
        harness.drive_to(x, y, "transit", tolerance=0.05)
        harness.turn_to(yaw, "transit")
        arrived = harness.sim.time
        harness.stand(5.0, f"station{k}")
        window = [
            r
            for r in harness.records
            if r["phase"] == f"station{k}" and r["t"] >= arrived + 4.5 - 1e-6
        ]
        station_pos.append(max(r["pos"] for r in window))
        station_yaw.append(max(r["yaw"] for r in window))
        pf_station_pos.append(max(r["pf_pos"] for r in window))
        pf_station_yaw.append(max(r["pf_yaw"] for r in window))
    update_ms = statistics.median(harness.update_s[1]) * 1000.0
    kld_ms = statistics.median(harness.update_s[0]) * 1000.0
    particles = main.last_estimate.particles if main.last_estimate else 0

    # Global localisation from a uniform prior, from the start and from every station,
    # while driving the route.
    global_times = [
        _global_run(world, grid, route, k, seed=seed + 2 + k, duration=global_s)
        for k in range(len(route) if global_s > 0 else 0)
    ]
    converged_at = (
        math.nan
        if not global_times or any(math.isnan(t) for t in global_times)
        else max(global_times)
    )
    return {
        "world": name,
        "drive_m": round(drive_distance, 2),
        "drive_rms_position_m": _rms([r["pos"] for r in drive]),
        "drive_rms_yaw_deg": math.degrees(_rms([r["yaw"] for r in drive])),
        "drive_max_position_m": max(r["pos"] for r in drive),
        "filter_only_drive_rms_position_m": _rms([r["pf_pos"] for r in drive]),
        "filter_only_drive_rms_yaw_deg": math.degrees(_rms([r["pf_yaw"] for r in drive])),
        "filter_only_station_position_error_m": max(pf_station_pos),
        "filter_only_station_yaw_error_deg": math.degrees(max(pf_station_yaw)),
        "station_position_error_m": max(station_pos),
        "station_errors_m": [round(v, 4) for v in station_pos],
        "station_yaw_error_deg": math.degrees(max(station_yaw)),
        "global_convergence_s": converged_at,
        "global_convergence_runs_s": [round(t, 3) for t in global_times],
        "update_ms": update_ms,
        "update_ms_kld": kld_ms,
        "kld_particles_end": particles,
        "scans_dropped": main.scans_dropped,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; ``--json`` prints one JSON object."""
    parser = argparse.ArgumentParser(prog="amber bench localization", description=__doc__)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--worlds", nargs="+", default=["default_room", "l_room"], choices=sorted(ROUTES)
    )
    parser.add_argument(
        "--drive-m", type=float, default=30.0, help="minimum drive length per world, m"
    )
    parser.add_argument(
        "--global-s", type=float, default=30.0, help="sim seconds of the global run"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--maps",
        type=Path,
        default=ROOT / "maps",
        help="folder of the maps (<world>.yaml), e.g. explored against oracle maps",
    )
    args = parser.parse_args(list(argv) if argv is not None else None)
    began = time.perf_counter()
    results = [
        run_world(
            name, drive_m=args.drive_m, seed=args.seed, global_s=args.global_s, maps=args.maps
        )
        for name in args.worlds
    ]

    def worst(key: str) -> float:
        values = [float(r[key]) for r in results]
        return math.nan if any(math.isnan(v) for v in values) else max(values)

    summary: dict[str, object] = {
        "drive_rms_position_m": worst("drive_rms_position_m"),
        "drive_rms_yaw_deg": worst("drive_rms_yaw_deg"),
        "station_position_error_m": worst("station_position_error_m"),
        "station_yaw_error_deg": worst("station_yaw_error_deg"),
        "global_convergence_s": worst("global_convergence_s"),
        "update_ms": statistics.median(float(r["update_ms"]) for r in results),
        "particles_for_update_ms": 1000,
        "filter_only_drive_rms_position_m": worst("filter_only_drive_rms_position_m"),
        "filter_only_drive_rms_yaw_deg": worst("filter_only_drive_rms_yaw_deg"),
        "filter_only_station_position_error_m": worst("filter_only_station_position_error_m"),
        "filter_only_station_yaw_error_deg": worst("filter_only_station_yaw_error_deg"),
        "beams": AmclConfig().beams,
        "worlds": results,
        "wall_s": round(time.perf_counter() - began, 1),
    }
    if args.json:
        print(json.dumps(summary, allow_nan=True))
    else:
        for r in results:
            print(
                f"{r['world']}: drive {r['drive_m']} m, rms {r['drive_rms_position_m'] * 100:.2f} cm / "
                f"{r['drive_rms_yaw_deg']:.3f}°; stations worst {r['station_position_error_m'] * 100:.2f} cm / "
                f"{r['station_yaw_error_deg']:.3f}°; global {r['global_convergence_s']:.2f} s; "
                f"update {r['update_ms']:.2f} ms (1000 particles), {r['update_ms_kld']:.2f} ms (KLD)"
            )
        print(json.dumps({k: v for k, v in summary.items() if k != "worlds"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
