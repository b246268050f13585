"""``amber bench mapping [--world W] [--json]``: SLAM + exploration against ground truth.

Per world (every ``worlds/*.toml`` by default) the real stack explores the room as
``amber map build`` does (sim, mapping with ``--explore``, base planner on the live SLAM
map; separate processes over a private Zenoh router) and saves the map. Only this
evaluation reads the world file and ``sim/ground_truth``:

* ``wall_error_m_p95``: distance from the centres of the occupied cells within
  ``--wall-band`` of a true wall face to that face (95th percentile).
* ``wall_angle_error_deg_max``: per wall, a total-least-squares line through those cells
  (away from the corners) against the true wall's direction; the worst wall.
* ``trajectory_rmse_m``: every ``mapping/pose`` during the exploration against the
  ground-truth pose at the same stamp (interpolated), RMS of the position error; also the
  worst pose (``trajectory_error_max_m`` and its stamp) and the 99th percentile. A pose
  whose stamp falls in a gap of more than 0.1 s of the truth record (50 Hz) is left out
  and counted (``poses_skipped_truth_gap``).
* ``explored_share``: mapped free area inside the true free floor (room minus obstacle
  footprints) over the true free floor reachable by the base's centre (the floor at least
  the base's half width from walls and obstacles, connected to the start), capped at 1.
* ``exploration_sim_s``, ``loop_closures``, ``slam_update_ms`` (median wall time of one
  scan update, from the service's own counter).
* ``oracle_wall_error_m_p95``: the same wall error for the known-pose map (teleported
  sweeps, ``amber.mapbuild.oracle``), built on the same machine in the same run.

The top level holds the worst figure over the worlds (max of errors and times, min of
``explored_share``).
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import statistics
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from amber.common.geometry import quaternion_to_yaw
from amber.common.occupancy import OccupancyMap, load_map
from amber.common.robot import BASE
from amber.common.world import World, load_world

ROOT = Path(__file__).resolve().parents[2]
FloatArray = NDArray[np.float64]


# ------------------------------------------------------------------ geometry of truth
def wall_segments(world: World) -> list[tuple[FloatArray, FloatArray]]:
    """The room outline's edges (inner wall faces) as (start, end) points."""
    pts = [np.array(p, dtype=np.float64) for p in world.room.outline]
    return [(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]


def _segment_distance(points: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    d = b - a
    t = np.clip(((points - a) @ d) / float(d @ d), 0.0, 1.0)
    proj = a + t[:, None] * d
    return np.asarray(np.hypot(*(points - proj).T), dtype=np.float64)


def inside_polygon(points: FloatArray, outline: Sequence[tuple[float, float]]) -> NDArray[np.bool_]:
    """Even-odd point-in-polygon test for (N, 2) points."""
    x, y = points[:, 0], points[:, 1]
    inside = np.zeros(len(points), dtype=bool)
    n = len(outline)
    for i in range(n):
        x0, y0 = outline[i]
        x1, y1 = outline[(i + 1) % n]
        crosses = (y0 > y) != (y1 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (x < xc)
    return inside


def in_obstacle(points: FloatArray, world: World, margin: float = 0.0) -> NDArray[np.bool_]:
    """Points inside an obstacle's footprint grown by ``margin``."""
    hit = np.zeros(len(points), dtype=bool)
    for ob in world.obstacles:
        rel = points - np.array(ob.center)
        if ob.shape == "cylinder":
            hit |= np.hypot(rel[:, 0], rel[:, 1]) <= ob.radius + margin
        else:
            c, s = math.cos(ob.yaw), math.sin(ob.yaw)
            lx = c * rel[:, 0] + s * rel[:, 1]
            ly = -s * rel[:, 0] + c * rel[:, 1]
            hit |= (np.abs(lx) <= ob.size[0] / 2 + margin) & (np.abs(ly) <= ob.size[1] / 2 + margin)
    return hit


def wall_figures(grid: OccupancyMap, world: World, band: float, corner: float) -> dict[str, float]:
    """``wall_error_m_p95`` and ``wall_angle_error_deg_max`` of ``grid`` (see module doc)."""
    occ = grid.cell_centers(grid.occupied())
    walls = wall_segments(world)
    dists = np.stack([_segment_distance(occ, a, b) for a, b in walls], axis=1)
    nearest = np.argmin(dists, axis=1)
    dmin = dists[np.arange(len(occ)), nearest]
    near_wall = (dmin <= band) & ~in_obstacle(occ, world, margin=band)
    errors = dmin[near_wall]
    angles = []
    for k, (a, b) in enumerate(walls):
        length = float(np.hypot(*(b - a)))
        if length < 4 * corner:
            continue
        sel = near_wall & (nearest == k)
        pts = occ[sel]
        if len(pts) < 10:
            continue
        t = ((pts - a) @ (b - a)) / length
        pts = pts[(t > corner) & (t < length - corner)]
        if len(pts) < 10:
            continue
        centred = pts - pts.mean(axis=0)
        _, vecs = np.linalg.eigh(centred.T @ centred)
        direction = vecs[:, 1]
        true_dir = (b - a) / length
        cos = abs(float(direction @ true_dir))
        angles.append(math.degrees(math.acos(min(1.0, cos))))
    return {
        "wall_error_m_p95": float(np.percentile(errors, 95)) if len(errors) else math.nan,
        "wall_angle_error_deg_max": max(angles) if angles else math.nan,
        "wall_cells": int(near_wall.sum()),
    }


def explored_share(grid: OccupancyMap, world: World) -> tuple[float, float, float]:
    """(share, mapped true-free m², reachable true-free m²) on ``grid``'s cells."""
    res = grid.resolution
    rows, cols = np.indices(grid.data.shape)
    centres = grid.grid_to_world(np.column_stack([cols.ravel() + 0.5, rows.ravel() + 0.5]))
    # a cell holding a wall or obstacle surface is not floor: centres at least half a
    # cell inside the room and outside the obstacles
    half = 0.5 * res
    inside = inside_polygon(centres, world.room.outline)
    edge = np.zeros(len(centres), dtype=bool)
    for a, b in wall_segments(world):
        edge |= _segment_distance(centres, a, b) < half
    floor = inside & ~edge & ~in_obstacle(centres, world, margin=half)
    floor = floor.reshape(grid.data.shape)
    # reachable by the base's centre: at least half its width from walls and obstacles,
    # connected to the start
    clearance = ndimage.distance_transform_edt(floor) * res
    centre_ok = clearance >= BASE.width / 2
    labels, _ = ndimage.label(centre_ok)
    sx, sy, _ = world.start
    sc, sr = np.floor(grid.world_to_grid(np.array([[sx, sy]]))[0]).astype(int)
    region = labels == labels[sr, sc] if labels[sr, sc] > 0 else centre_ok
    # the floor the base's sensors can be expected to see: the reachable region grown
    # back by the clearance (every free cell near a reachable pose)
    grown = ndimage.distance_transform_edt(~region) * res <= BASE.width / 2 + 0.05
    truth = floor & grown
    mapped = grid.free() & floor
    true_area = float(truth.sum()) * res**2
    mapped_area = float((mapped & truth).sum()) * res**2
    return (mapped_area / true_area if true_area > 0 else math.nan, mapped_area, true_area)


# ------------------------------------------------------------------ trajectory record
TRUTH_GAP_S = 0.1
"""Longest gap in the ground-truth record a SLAM pose is interpolated across, sim s (the
sim publishes it every 0.02 s)."""


class PoseRecorder:
    """Records ``mapping/pose`` and ``sim/ground_truth`` (evaluation only)."""

    def __init__(self, session: Any, robot: str) -> None:
        from amber.common.bus import subscribe
        from amber.common.keys import Keys
        from amber.common.messages.core import Odometry, PoseWithCovariance

        keys = Keys(robot)
        self.lock = threading.Lock()
        self.slam: list[tuple[float, float, float, float]] = []
        self.truth_t: list[float] = []
        self.truth: list[tuple[float, float, float]] = []

        def on_slam(m: PoseWithCovariance) -> None:
            p = m.pose.pose
            with self.lock:
                self.slam.append(
                    (m.stamp, p.position.x, p.position.y, quaternion_to_yaw(p.orientation))
                )

        def on_truth(m: Odometry) -> None:
            p = m.pose.pose
            with self.lock:
                self.truth_t.append(m.stamp)
                self.truth.append((p.position.x, p.position.y, quaternion_to_yaw(p.orientation)))

        self._subs = [
            subscribe(session, keys.mapping_pose, PoseWithCovariance, on_slam),
            subscribe(session, keys.sim_ground_truth, Odometry, on_truth),
        ]

    def errors(self) -> tuple[list[tuple[float, float]], int]:
        """(stamp, position error) of every recorded SLAM pose against the truth at its
        stamp (m), and how many poses were left out because the truth record has a gap
        of more than ``TRUTH_GAP_S`` around their stamp (a dropped or late sample under
        load: interpolating across it would score the harness, not the SLAM)."""
        with self.lock:
            slam = sorted(self.slam)
            order = sorted(range(len(self.truth_t)), key=self.truth_t.__getitem__)
            tt = [self.truth_t[i] for i in order]
            tp = [self.truth[i] for i in order]
        out: list[tuple[float, float]] = []
        skipped = 0
        for stamp, x, y, _ in slam:
            k = bisect.bisect_left(tt, stamp)
            if k == 0 or k >= len(tt):
                continue
            t0, t1 = tt[k - 1], tt[k]
            if t1 - t0 > TRUTH_GAP_S:
                skipped += 1
                continue
            f = (stamp - t0) / (t1 - t0) if t1 > t0 else 0.0
            gx = tp[k - 1][0] + f * (tp[k][0] - tp[k - 1][0])
            gy = tp[k - 1][1] + f * (tp[k][1] - tp[k - 1][1])
            out.append((stamp, math.hypot(x - gx, y - gy)))
        return out, skipped


# ------------------------------------------------------------------ runs
def oracle_map(world: World, seed: int) -> OccupancyMap:
    """The known-pose map of ``world`` (the test oracle: teleported sweeps)."""
    from amber.mapbuild.oracle import MappingParams, build_map, simulated_scanner

    grid, _ = build_map(world, simulated_scanner(world, seed=seed), MappingParams())
    return grid


def bench_world(world_path: Path, args: argparse.Namespace) -> dict[str, Any]:
    """All figures of one world."""
    from amber.mapbuild.cli import explore

    world = load_world(world_path)
    out = args.out_dir / f"{world.name}.yaml"
    holder: dict[str, PoseRecorder] = {}

    def observer(session: Any, robot: str) -> PoseRecorder:
        holder["rec"] = PoseRecorder(session, robot)
        return holder["rec"]

    began = time.monotonic()
    outcome = explore(
        world_path,
        out,
        rtf=args.rtf,
        seed=args.seed,
        log_dir=args.log_dir / world.name,
        robot="benchmap",
        timeout_sim_s=args.timeout_sim,
        observer=observer,
    )
    wall_s = time.monotonic() - began
    s = outcome.state
    result: dict[str, Any] = {
        "exploration": s.exploration,
        "detail": s.detail,
        "exploration_sim_s": s.exploration_sim_s,
        "loop_closures": s.loop_closures,
        "keyframes": s.keyframes,
        "slam_update_ms": s.update_ms_median,
        "goals_reached": s.goals_reached,
        "goals_failed": s.goals_failed,
        "wall_s": wall_s,
        "map": str(out),
    }
    stamped, skipped = holder["rec"].errors() if "rec" in holder else ([], 0)
    errors = [e for _, e in stamped]
    result["trajectory_rmse_m"] = (
        float(math.sqrt(statistics.fmean(e * e for e in errors))) if errors else math.nan
    )
    worst = max(stamped, key=lambda se: se[1]) if stamped else (math.nan, math.nan)
    result["trajectory_error_max_m"] = worst[1]
    result["trajectory_error_max_stamp_s"] = worst[0]
    result["trajectory_error_p99_m"] = float(np.percentile(errors, 99)) if errors else math.nan
    result["poses_compared"] = len(errors)
    result["poses_skipped_truth_gap"] = skipped
    if outcome.saved is not None:
        grid = load_map(out)
        result.update(wall_figures(grid, world, args.wall_band, args.corner))
        share, mapped, truth = explored_share(grid, world)
        result["explored_share"] = min(1.0, share)
        result["explored_m2"] = mapped
        result["reachable_m2"] = truth
    else:
        result.update(
            {
                "wall_error_m_p95": math.nan,
                "wall_angle_error_deg_max": math.nan,
                "explored_share": 0.0,
            }
        )
    if not args.no_oracle:
        oracle = wall_figures(oracle_map(world, args.seed), world, args.wall_band, args.corner)
        result["oracle_wall_error_m_p95"] = oracle["wall_error_m_p95"]
        result["oracle_wall_angle_error_deg_max"] = oracle["wall_angle_error_deg_max"]
    return result


WORST_MAX = (
    "wall_error_m_p95",
    "wall_angle_error_deg_max",
    "trajectory_rmse_m",
    "exploration_sim_s",
    "slam_update_ms",
    "oracle_wall_error_m_p95",
)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; prints the figures (one JSON object with ``--json``)."""
    parser = argparse.ArgumentParser(prog="amber bench mapping", description=__doc__)
    parser.add_argument("--world", type=Path, action="append", help="world file (repeatable)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--rtf", type=float, default=2.0, help="sim real-time factor")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--timeout-sim", type=float, default=1800.0)
    parser.add_argument("--wall-band", type=float, default=0.25, help="m")
    parser.add_argument("--corner", type=float, default=0.3, help="m cut at wall ends for angles")
    parser.add_argument("--out-dir", type=Path, default=Path("results/bench_mapping"))
    parser.add_argument("--log-dir", type=Path, default=Path("logs/bench_mapping"))
    parser.add_argument("--no-oracle", action="store_true", help="skip the known-pose maps")
    args = parser.parse_args(list(argv) if argv is not None else None)
    worlds = args.world or sorted((ROOT / "worlds").glob("*.toml"))
    per_world: dict[str, Any] = {}
    for path in worlds:
        name = load_world(path).name
        print(f"bench mapping: {name} ...", file=sys.stderr)
        per_world[name] = bench_world(Path(path), args)
        if not args.json:
            print(name, json.dumps(per_world[name], indent=1))
    summary: dict[str, Any] = {"worlds": per_world}
    for key in WORST_MAX:
        values = [w[key] for w in per_world.values() if key in w]
        summary[key] = (
            max(values)
            if values and not any(math.isnan(v) for v in values)
            else (math.nan if values else None)
        )
    summary["explored_share"] = min(w["explored_share"] for w in per_world.values())
    summary["loop_closures"] = min(w["loop_closures"] for w in per_world.values())
    summary["all_done"] = all(w["exploration"] == "done" for w in per_world.values())
    if args.json:
        print(json.dumps(summary))
    else:
        print(json.dumps({k: v for k, v in summary.items() if k != "worlds"}, indent=1))
    return 0 if summary["all_done"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
