"""Benchmark of the whole scan mission: the full stack as ``amber demo`` runs it.

``amber bench mission [--json] [--world W] [--spacing M] [--walls all|IDS] [--rtf R]
[--map M | --oracle-map]``

Starts every service under the supervisor (via :func:`amber.demo.main`, into a fresh
results directory), runs the mission to its end, then reads the results store and the
report's ``summary.json``. The world's true sources are used for the evaluation only
(the demo's report scores the estimate against them; the pipeline never reads them).
The stack runs on the world's map (``maps/<world>.yaml``, built by SLAM exploration),
on ``--map M``, or with ``--oracle-map`` on the known-pose map built first from the sim's
true poses (evaluation only: the side-by-side for the explored map; ``map`` in the figures
says which).

Figures:

* ``points_planned`` / ``points_measured``; ``coverage``: length-weighted mean of the
  per-wall coverage of the report (share of each wall's length within a measured
  column's strip).
* ``sources_true``, ``sources_found``, ``source_position_error_m_max`` (largest distance
  from a true source to its matched estimate; ``None`` if one is missed).
* ``station_position_error_m``: largest distance between the corrected localised pose
  and the sim's ground truth at the stations (``..._median`` too).
* ``section_gap_m_max``: largest along-wall gap between measured columns of two stations.
* ``sim_duration_s`` / ``wall_duration_s``: the mission's sim and wall time (store);
  ``bench_wall_s``: the whole benchmark including start-up and shutdown.
* ``time_budget_s``: where the mission's sim time went, summing to ``sim_duration_s``:
  ``base_motion`` (navigating to stations), ``arm_transit`` (arm trajectories that are
  not sweeps: stowing, reaching a sweep start or a stop-mode point), ``sweep_dwell``
  (sweep trajectories, or stop-mode dwells), ``planner_wait`` (from a move request to
  its trajectory starting, plus the result's way back, and failed attempts),
  ``repark_settle`` (lidar scan, re-parking, the arm settling after a trajectory) and
  ``other`` (the rest: pauses, storing, reporting progress). The runner books each
  step's sim time as it goes (store table ``time_budget``).
* ``motion_lower_bound_s``: sim seconds no schedule could beat with these stations —
  base legs between consecutive stations at the drive limits (straight line,
  ``max(distance / v_max, |Δyaw| / ω_max)``) plus the arm's own motion: the duration of
  every executed arm trajectory (time-optimal at the UR5 joint limits, sweeps at the
  constant tool speed) and every dwell. ``sim_over_lower_bound`` is the ratio.
* ``real_time_factor_achieved``: the mission's sim seconds per wall second;
  ``cpu_s_per_sim_s``: each service's CPU seconds (all its threads) per sim second,
  ``cpu_s_per_sim_s_total`` their sum, ``cpu_cores_used`` CPU seconds per wall second,
  ``load_average`` the machine's 1-minute load at the mission's start and end (from the
  demo's ``cpu.json``, :mod:`amber.cpu_meter`).
* ``area_coverage`` (overall share of the band's 10 × 10 cm cells with a measurement
  within 7.5 cm), ``band``, ``rows``, ``area_m2`` (walls × band) and
  ``area_rate_m2_per_h`` = covered area per sim hour.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import math
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from amber.common.clock import format_real_time_factor, parse_real_time_factor
from amber.common.robot import BASE

ROOT = Path(__file__).resolve().parents[2]


def motion_lower_bound(base_poses: Sequence[dict[str, Any]], measured: int, dwell: float) -> float:
    """Sim seconds of base legs between the stations at the drive limits plus the dwells.

    ``base_poses``: stored station poses in visiting order (``x``, ``y`` m, ``yaw`` rad,
    ``map``); the leg to the first station is not counted (its start is not stored).
    """
    total = measured * dwell
    for a, b in itertools.pairwise(base_poses):
        distance = math.hypot(float(b["x"]) - float(a["x"]), float(b["y"]) - float(a["y"]))
        turn = abs(math.remainder(float(b["yaw"]) - float(a["yaw"]), 2 * math.pi))
        total += max(distance / BASE.max_linear_speed, turn / BASE.max_angular_speed)
    return total


BUDGET_KEYS = ("base_motion", "arm_transit", "sweep_dwell", "planner_wait", "repark_settle")
"""Activities of the time budget the runner books (the remainder is ``other``)."""


def time_budget(booked: dict[str, float], sim_duration: float) -> dict[str, float]:
    """The booked activities plus ``other``, so the values sum to ``sim_duration``."""
    out = {key: float(booked.get(key, 0.0)) for key in BUDGET_KEYS}
    out.update({k: float(v) for k, v in booked.items() if k not in out})
    out["other"] = sim_duration - sum(out.values())
    return out


def figures(results_dir: Path, mission_id: str) -> dict[str, Any]:
    """The benchmark's figures from the store and the report of ``mission_id``."""
    from amber.services.scan_mission.service import STORE_NAME
    from amber.services.scan_mission.store import ResultsStore

    summary = json.loads((results_dir / mission_id / "summary.json").read_text())
    with ResultsStore(results_dir / STORE_NAME) as store:
        header = store.mission(mission_id)
        counts = store.counts(mission_id)
        base_poses = store.base_poses(mission_id)
        booked = store.time_budget(mission_id)
    walls = summary.get("walls", [])
    length = sum(float(w["length"]) for w in walls)
    coverage = (
        sum(float(w["length"]) * float(w["coverage"]) for w in walls) / length if length else 0.0
    )
    evaluation = summary.get("evaluation") or {}
    budget = time_budget(booked, header.sim_elapsed)
    arm_motion = budget["arm_transit"] + budget["sweep_dwell"]
    bound = motion_lower_bound(base_poses, 0, 0.0) + arm_motion
    area = summary.get("area_coverage") or {}
    cpu_path = results_dir / mission_id / "cpu.json"
    cpu = json.loads(cpu_path.read_text()) if cpu_path.is_file() else {}
    area_m2 = float(area.get("area_m2", 0.0))
    covered = area_m2 * float(area.get("overall", 0.0))
    return {
        "mission_id": mission_id,
        "state": header.state,
        "points_planned": counts.planned,
        "points_measured": counts.measured,
        "points_unreachable": counts.unreachable,
        "points_skipped": counts.skipped,
        "coverage": coverage,
        "sources_true": evaluation.get("sources_true"),
        "sources_found": len(summary.get("sources", [])),
        "source_position_error_m_max": evaluation.get("source_position_error_m_max"),
        "station_position_error_m": evaluation.get("station_position_error_m"),
        "station_position_error_m_median": evaluation.get("station_position_error_m_median"),
        "section_gap_m_max": summary.get("section_gap_m_max"),
        # The arm against the TRUE world, from the sim's safety controller.
        "arm_contacts": evaluation.get("arm_contacts"),
        "min_arm_clearance_m": evaluation.get("min_arm_clearance_m"),
        "protective_stops": evaluation.get("protective_stops"),
        # Drive mode: the TRUE detector standoff while driving (evaluation only).
        "drive_standoff_error_m_p95": evaluation.get("drive_standoff_error_m_p95"),
        "drive_standoff_error_m_max": evaluation.get("drive_standoff_error_m_max"),
        "stations_visited": len(base_poses),
        "sim_duration_s": header.sim_elapsed,
        "time_budget_s": budget,
        "motion_lower_bound_s": bound,
        "sim_over_lower_bound": header.sim_elapsed / bound if bound > 0 else None,
        "wall_duration_s": header.wall_elapsed,
        "real_time_factor_achieved": cpu.get("real_time_factor_achieved"),
        "cpu_s_per_sim_s": cpu.get("cpu_s_per_sim_s"),
        "cpu_s_per_sim_s_total": cpu.get("cpu_s_per_sim_s_total"),
        "cpu_cores_used": cpu.get("cpu_cores_used"),
        "load_average": cpu.get("load_average"),
        "mode": header.spec.mode,
        "sweep_speed": header.spec.sweep_speed if header.spec.mode in ("sweep", "drive") else None,
        "band": area.get("band"),
        "rows": len(summary.get("heights", [])),
        "readings": summary.get("readings", 0),
        "area_coverage": area.get("overall"),
        "area_coverage_per_wall": area.get("per_wall"),
        "area_m2": area_m2,
        "area_rate_m2_per_h": covered / header.sim_elapsed * 3600.0
        if header.sim_elapsed > 0
        else None,
        "sources": [
            {"position": src.get("position"), "dose_rate_1m": src.get("dose_rate_1m")}
            for src in summary.get("sources", [])
        ],
        "source_errors_m": evaluation.get("source_errors_m"),
        "false_sources": evaluation.get("false_sources"),
    }


def _scan_flags(args: argparse.Namespace) -> list[str]:
    """The scan-layout flags to pass on to the demo."""
    out: list[str] = []
    if args.mode is not None:
        out += ["--mode", args.mode]
    if args.row_pitch is not None:
        out += ["--row-pitch", str(args.row_pitch)]
    if args.band is not None:
        out += ["--band", str(args.band[0]), str(args.band[1])]
    if args.sweep_speed is not None:
        out += ["--sweep-speed", str(args.sweep_speed)]
    return out


def _build_oracle_map(world_path: Path, yaml_path: Path) -> Path:
    """The known-pose map of the world at ``world_path`` saved to ``yaml_path`` (the
    mapping bench's oracle; evaluation only, it places the sim at true poses)."""
    from amber.bench.mapping import oracle_map
    from amber.common.occupancy import save_map
    from amber.common.world import load_world

    yaml_path.parent.mkdir(parents=True, exist_ok=True)
    save_map(oracle_map(load_world(world_path), seed=1), yaml_path)
    return yaml_path


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; prints one JSON object with ``--json``."""
    parser = argparse.ArgumentParser(prog="amber bench mission", description=__doc__)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--world", type=Path, default=Path("worlds/default_room.toml"))
    parser.add_argument("--spacing", type=float, default=0.10, help="scan point spacing, m")
    parser.add_argument("--walls", default="all", help='"all" or comma-separated wall ids')
    parser.add_argument(
        "--rtf",
        type=parse_real_time_factor,
        default=None,
        help="sim real-time factor: N or max (default: amber demo's)",
    )
    parser.add_argument("--mode", choices=("sweep", "stop", "drive"), default=None)
    parser.add_argument("--row-pitch", type=float, default=None, help="m")
    parser.add_argument("--band", type=float, nargs=2, default=None, metavar=("LOW", "HIGH"))
    parser.add_argument("--sweep-speed", type=float, default=None, help="m/s")
    parser.add_argument(
        "--pace-hold",
        choices=("on", "off"),
        default="on",
        help="amber demo's --pace-hold (off: planner waits cost rtf times their wall time)",
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="results/log directory (default: a temp dir)"
    )
    maps = parser.add_mutually_exclusive_group()
    maps.add_argument(
        "--map", type=Path, default=None, help="map YAML for the stack (default: the demo's)"
    )
    maps.add_argument(
        "--oracle-map",
        action="store_true",
        help="evaluation only: run on the known-pose map (teleported lidar sweeps from the "
        "sim's true poses, amber.mapbuild.oracle) built first into the output directory, to "
        "compare against the explored map side by side",
    )
    args = parser.parse_args(list(argv) if argv is not None else None)

    from amber import demo
    from amber.services.scan_mission.service import STORE_NAME
    from amber.services.scan_mission.store import ResultsStore

    with contextlib.ExitStack() as stack:
        base = args.out or Path(stack.enter_context(tempfile.TemporaryDirectory()))
        results_dir, log_dir = base / "results", base / "logs"
        world = args.world if args.world.exists() else ROOT / args.world
        map_path: Path | None = args.map
        if args.oracle_map:
            map_path = _build_oracle_map(world, base / "oracle_map.yaml")
        started = time.monotonic()
        # The demo prints its report to stdout; keep stdout for the one JSON object.
        with contextlib.redirect_stdout(sys.stderr):
            code = demo.main(
                [
                    "--world",
                    str(world),
                    "--walls",
                    args.walls,
                    "--spacing",
                    str(args.spacing),
                    *([] if args.rtf is None else ["--rtf", format_real_time_factor(args.rtf)]),
                    "--out",
                    str(results_dir),
                    "--log-dir",
                    str(log_dir),
                    *_scan_flags(args),
                    *([] if map_path is None else ["--map", str(map_path)]),
                    "--pace-hold",
                    args.pace_hold,
                ]
            )
        bench_wall = time.monotonic() - started
        store_path = results_dir / STORE_NAME
        if not store_path.is_file():
            print(f"amber bench mission: no results store (demo exit {code})", file=sys.stderr)
            return 1
        with ResultsStore(store_path) as store:
            mission_id = store.latest_mission()
        if mission_id is None:
            print("amber bench mission: no mission stored", file=sys.stderr)
            return 1
        result = {
            "world": world.stem,
            "map": "oracle" if args.oracle_map else str(map_path or "default"),
            "spacing": args.spacing,
            "rtf": demo.DEFAULT_RTF if args.rtf is None else format_real_time_factor(args.rtf),
            "pace_hold": args.pace_hold,
            **figures(results_dir, mission_id),
            "bench_wall_s": bench_wall,
            "demo_exit_code": code,
            "machine_note": "2 shared cores, noisy",
        }
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:32s} {value}")
    return 0 if code == 0 else 1
