"""Source estimation on simulated scans of a world: are all sources resolved at a spacing?

``amber bench source_resolution --world worlds/default_room.toml [--spacing 0.05 0.10]
[--seeds 5] [--pose-sigma 0.02] [--yaw-sigma-deg 1.0] [--json]``

For each spacing and seed, the scan points of every wall are laid out exactly as the
mission lays them (:func:`~amber.services.scan_mission.scan_points.layout_chain` on the
room's walls, default heights/standoff of the mission spec), readings are drawn from the
world's sources with the sim's :class:`~amber.services.sim.radiation.RadiationField`
(the world's radiation model; Poisson counts), and the positions
handed to the estimator carry a per-station localisation error (the station's base pose
is off by N(0, pose_sigma) in x/y and N(0, yaw_sigma) in yaw, which moves all its points
rigidly, as a wrong localised pose does). The world file is read here only to simulate
and to score, exactly as the sim and the evaluation do; the estimator sees the points,
the counts and the walls.

A true source counts as resolved if an estimate lies within ``--match-radius`` of it
(Hungarian matching); false sources are estimates matched to none.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from collections.abc import Sequence

import numpy as np

from amber.common.geometry import SE2
from amber.common.messages.mission import MissionSpec
from amber.common.robot import BASE
from amber.common.world import load_world
from amber.services.scan_mission.estimate import EstimatorConfig, PoissonMLEstimator, Readings
from amber.services.scan_mission.report import match_sources
from amber.services.scan_mission.scan_points import Wall, layout_chain
from amber.services.scan_mission.stations import StationConfig, scan_heights
from amber.services.sim.radiation import RadiationField

#: Along-wall length measured from one station (≈ the planner's section width), m.
SECTION_LENGTH = 1.1


def _run(
    world_path: str,
    spacing: float,
    seed: int,
    pose_sigma: float,
    yaw_sigma: float,
    match_radius: float,
    mu: float | None,
    corrected: bool = False,
    standoff: float | None = None,
) -> dict[str, object]:
    world = load_world(world_path)
    spec = (
        MissionSpec(spacing=spacing)
        if standoff is None
        else MissionSpec(spacing=spacing, standoff=standoff)
    )
    walls = [Wall(i, a, b) for i, (a, b) in enumerate(world.room.walls())]
    heights, _ = scan_heights(spec, StationConfig())
    layout = layout_chain(
        walls, spacing=spacing, heights=heights, standoff=spec.standoff, closed=True
    )
    true_xyz = np.array([p.position for p in layout.points])
    rng = np.random.default_rng(seed)
    axes = np.array([[p.into_wall[0], p.into_wall[1], 0.0] for p in layout.points])
    rate = RadiationField(world).count_rate(true_xyz, axes)
    counts = rng.poisson(rate * spec.dwell).astype(np.float64)
    reported = true_xyz.copy()
    errors: dict[tuple[int, int], SE2] = {}
    for i, p in enumerate(layout.points):
        key = (p.wall_id, int(p.u // SECTION_LENGTH))
        wall = walls[p.wall_id]
        if key not in errors:
            centre_u = (key[1] + 0.5) * SECTION_LENGTH
            at = wall.point(centre_u) + (BASE.length / 2 + 0.12) * wall.normal
            yaw = math.atan2(-wall.normal[1], -wall.normal[0])
            station = SE2(float(at[0]), float(at[1]), yaw)
            d = SE2(
                float(rng.normal(0, pose_sigma)),
                float(rng.normal(0, pose_sigma)),
                float(rng.normal(0, yaw_sigma)),
            )
            if corrected:
                # The runner's wall-line correction removes the yaw and the offset across
                # the wall; only the along-wall offset stays (base_link y lies along it).
                d = SE2(0.0, d.y, 0.0)
            errors[key] = station * d * station.inverse()
        reported[i, :2] = errors[key].apply(true_xyz[i, :2].reshape(1, 2))[0]
    readings = Readings(
        reported,
        counts,
        np.full(len(counts), spec.dwell),
        np.array([p.wall_id for p in layout.points]),
    )
    started = time.perf_counter()
    estimate = PoissonMLEstimator(EstimatorConfig(attenuation_per_m=mu)).estimate(readings, walls)
    seconds = time.perf_counter() - started
    truth = world.source_points()
    match = match_sources([s.position for s in estimate.sources], truth, max_error=match_radius)
    return {
        "spacing": spacing,
        "seed": seed,
        "points": len(counts),
        "sources_found": len(estimate.sources),
        "errors_m": match["errors_m"],
        "false_sources": match["false_sources"],
        "missed": match["missed"],
        "fit_s": seconds,
        "strengths": [s.dose_rate_1m for s in estimate.sources],
        "positions": [list(s.position) for s in estimate.sources],
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="amber bench source_resolution", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--world", required=True)
    parser.add_argument("--spacing", type=float, nargs="+", default=[0.05, 0.10])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument(
        "--pose-sigma", type=float, default=0.02, help="station position error σ, m"
    )
    parser.add_argument("--yaw-sigma-deg", type=float, default=1.0, help="station yaw error σ, deg")
    parser.add_argument("--match-radius", type=float, default=0.10, help="m")
    parser.add_argument(
        "--attenuation", type=float, default=None, help="wall μ, 1/m, if known to the estimator"
    )
    parser.add_argument(
        "--corrected",
        action="store_true",
        help="model the runner's wall-line pose correction (only the along-wall error remains)",
    )
    parser.add_argument("--standoff", type=float, default=None, help="m (default: the spec's)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(list(argv) if argv is not None else None)
    runs = [
        _run(
            args.world,
            spacing,
            seed,
            args.pose_sigma,
            math.radians(args.yaw_sigma_deg),
            args.match_radius,
            args.attenuation,
            args.corrected,
            args.standoff,
        )
        for spacing in args.spacing
        for seed in range(args.seeds)
    ]
    by_spacing = {}
    for spacing in args.spacing:
        mine = [r for r in runs if r["spacing"] == spacing]
        per_source = list(zip(*[r["errors_m"] for r in mine], strict=True))  # type: ignore[call-overload]
        by_spacing[str(spacing)] = {
            "resolved_share_per_source": [
                sum(e is not None for e in errs) / len(errs) for errs in per_source
            ],
            "median_error_m_per_source": [
                statistics.median(e for e in errs if e is not None)
                if any(e is not None for e in errs)
                else None
                for errs in per_source
            ],
            "false_sources_total": sum(int(r["false_sources"]) for r in mine),  # type: ignore[call-overload]
            "fit_s_median": statistics.median(float(r["fit_s"]) for r in mine),  # type: ignore[arg-type]
        }
    result = {
        "world": args.world,
        "pose_sigma_m": args.pose_sigma,
        "yaw_sigma_deg": args.yaw_sigma_deg,
        "corrected": args.corrected,
        "standoff_m": args.standoff if args.standoff is not None else MissionSpec().standoff,
        "by_spacing": by_spacing,
        "runs": runs,
    }
    if args.json:
        print(json.dumps(result))
    else:
        for spacing, summary in by_spacing.items():
            print(f"spacing {spacing} m: {summary}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
