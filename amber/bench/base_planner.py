"""Benchmark of the base planner: A* speed and optimality, DWA step time, and closed-loop
navigation with the sim and localisation cores in-process (no Zenoh).

``amber bench base_planner [--json] [--goals N] [--skip-closed-loop]``;
``amber bench base_planner --tour ROOM [--set KEY=VALUE ...] [--json]``

* A* on ``maps/default_room.yaml`` (random reachable start/goal pairs, seeded), on a
  synthetic 40 × 40 m warehouse at 5 cm (:func:`warehouse_40m`) and on
  ``tests/fixtures/ros_maps/warehouse.yaml`` (a real Nav2 map, 3 cm): median wall ms per query
  after the per-map preparation (reported separately).
* ``astar_cost_ratio``: worst A* path cost over the exact optimum of the same graph
  (same cells, 8-connectivity, trapezoid cost model) from
  ``scipy.sparse.csgraph.dijkstra``.
* ``dwa_step_ms``: median wall ms of one DWA command next to a wall.
* Closed loop: per room, ``--goals`` random goals, each reachable (A* finds a path),
  with the footprint ≥ 0.15 m from static obstacles and room to turn in place (centre
  ≥ 0.655 m from obstacles), driven one after another from where the last ended. Errors
  are against the sim's ground truth, split into the controller's part (localised pose
  vs goal) and the localisation's part (localised pose vs truth). ``time_ratio``: sim
  time to the goal over ``max(straight distance / v_max, |Δyaw| / ω_max)``.
* ``--tour ROOM``: the whole-room mission's stations of ROOM in order, closed loop
  (:func:`station_tour`), with the shipped params and, given ``--set``, a variant beside
  them in the same run: where the mission's base motion goes.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from amber.common.geometry import SE2, wrap_angle
from amber.common.params import parse_sets
from amber.common.robot import BASE
from amber.services.base_planner.astar import SQRT2, AStarPlanner, edge_multiplier
from amber.services.base_planner.costmap import Costmap, InflationConfig, build_global_costmap
from amber.services.base_planner.dwa import DwaConfig, DwaController
from amber.services.base_planner.errors import BasePlannerError
from amber.services.base_planner.footprint import Footprint
from amber.services.base_planner.grid import OCCUPIED, GridMap, load_map_yaml

ROOT = Path(__file__).resolve().parents[2]
COST_WEIGHT = 3.0


def warehouse_40m(resolution: float = 0.05, seed: int = 7) -> GridMap:
    """A synthetic 40 × 40 m warehouse at ``resolution``: outer walls, 6 rows of shelves
    with cross aisles, partition walls with doors that force long detours, and 40 random
    boxes (seeded)."""
    n = round(40.0 / resolution)
    data = np.zeros((n, n), dtype=np.int8)

    def box(x0: float, y0: float, x1: float, y1: float) -> None:
        c0, c1 = round(x0 / resolution), round(x1 / resolution)
        r0, r1 = round(y0 / resolution), round(y1 / resolution)
        data[max(r0, 0) : max(r1, r0 + 1), max(c0, 0) : max(c1, c0 + 1)] = OCCUPIED

    box(0, 0, 40, 0.2)
    box(0, 39.8, 40, 40)
    box(0, 0, 0.2, 40)
    box(39.8, 0, 40, 40)
    for row in range(6):
        y = 4.0 + row * 3.2
        for x0 in (3.0, 14.0, 25.0):
            box(x0, y, x0 + 9.0, y + 1.0)
    box(0, 25.0, 17.0, 25.2)
    box(19.0, 25.0, 40.0, 25.2)
    box(20.0, 25.2, 20.2, 33.0)
    box(20.0, 35.0, 20.2, 40.0)
    rng = np.random.default_rng(seed)
    for _ in range(40):
        x, y = rng.uniform(1.0, 38.0), rng.uniform(26.5, 38.5)
        s = rng.uniform(0.3, 1.2)
        box(x, y, x + s, y + s)
    return GridMap(data=data, resolution=resolution)


def exact_costs(costmap: Costmap, start: tuple[int, int], cost_weight: float) -> np.ndarray:
    """Exact cost (m) from ``start`` to every cell under the A* cost model, by scipy's
    Dijkstra on an explicit sparse graph (an independent check of the A*)."""
    h, w = costmap.cost.shape
    mult = edge_multiplier(costmap.cost, cost_weight)
    ok = np.isfinite(mult)
    idx = np.arange(h * w).reshape(h, w)
    rows, cols, vals = [], [], []
    for dr, dc, step in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, SQRT2), (1, -1, SQRT2)):
        r0, r1 = max(0, -dr), h - max(0, dr)
        c0, c1 = max(0, -dc), w - max(0, dc)
        a = (slice(r0, r1), slice(c0, c1))
        b = (slice(r0 + dr, r1 + dr), slice(c0 + dc, c1 + dc))
        valid = ok[a] & ok[b]
        rows.append(idx[a][valid])
        cols.append(idx[b][valid])
        vals.append(step * 0.5 * (mult[a][valid] + mult[b][valid]))
    graph = coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(h * w, h * w)
    ).tocsr()
    dist = dijkstra(graph, directed=False, indices=start[1] * w + start[0])
    return np.asarray(dist).reshape(h, w) * costmap.resolution


def random_pairs(
    costmap: Costmap, count: int, seed: int, min_cells: int = 10
) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """``count`` (start, goal) cell pairs in the largest free component, ≥ ``min_cells`` apart."""
    labels = costmap.labels()
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    cells = np.argwhere(labels == sizes.argmax())
    rng = np.random.default_rng(seed)
    out: list[tuple[tuple[int, int], tuple[int, int]]] = []
    while len(out) < count:
        a, b = cells[rng.integers(len(cells), size=2)]
        if abs(int(a[0]) - int(b[0])) + abs(int(a[1]) - int(b[1])) >= min_cells:
            out.append(((int(a[1]), int(a[0])), (int(b[1]), int(b[0]))))
    return out


def astar_stats(name: str, grid: GridMap, queries: int, seed: int, exact: int) -> dict[str, Any]:
    """Median A* ms, preparation ms, expansions, and the worst cost ratio vs scipy."""
    config = InflationConfig(BASE.inscribed_radius, BASE.circumscribed_radius)
    t0 = time.perf_counter()
    costmap = build_global_costmap(grid, config)
    costmap.labels()
    planner = AStarPlanner(cost_weight=COST_WEIGHT)
    planner.prepare(costmap)
    prepare_ms = (time.perf_counter() - t0) * 1000.0
    times, expansions, ratios = [], [], []
    for i, (start, goal) in enumerate(random_pairs(costmap, queries, seed)):
        t = time.perf_counter()
        path = planner.plan(costmap, start, goal)
        times.append((time.perf_counter() - t) * 1000.0)
        expansions.append(path.expansions)
        if i < exact:
            best = exact_costs(costmap, start, COST_WEIGHT)[goal[1], goal[0]]
            ratios.append(path.cost / best)
    out: dict[str, Any] = {
        f"astar_{name}_ms": statistics.median(times),
        f"astar_{name}_max_ms": max(times),
        f"astar_{name}_prepare_ms": prepare_ms,
        f"astar_{name}_expansions": int(statistics.median(expansions)),
        f"astar_{name}_cells": int(costmap.cost.size),
    }
    if ratios:
        out[f"astar_{name}_cost_ratio"] = max(ratios)
    return out


def dwa_step_ms(grid: GridMap, repeats: int = 200) -> float:
    """Median ms of one DWA command beside a wall of ``grid`` (static layer as obstacles)."""
    from amber.services.base_planner.costmap import LocalCostmap, LocalCostmapConfig

    config = InflationConfig(BASE.inscribed_radius, BASE.circumscribed_radius)
    global_cm = build_global_costmap(grid, config)
    local = LocalCostmap(LocalCostmapConfig(), global_cm)
    footprint = Footprint(BASE.footprint(), BASE.inscribed_radius, BASE.circumscribed_radius)
    controller = DwaController(
        DwaConfig(max_speed=BASE.max_linear_speed, max_yaw_rate=BASE.max_angular_speed), footprint
    )
    # beside the south wall (inner face y = 0), driving east along it
    pose = (3.0, 0.45, 0.0)
    local.move_to(pose[0], pose[1])
    cm = local.costmap(config)
    path = np.column_stack([np.linspace(3.0, 5.0, 41), np.full(41, 0.45)])
    return median_ms(lambda: controller.command(pose, (0.3, 0.0), path, cm), repeats)


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn`` over ``repeats`` runs, ms."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1000.0)
    return statistics.median(times)


def closed_loop(room: str, goals: int, seed: int, max_goal_time: float = 120.0) -> dict[str, Any]:
    """Drive ``goals`` random goals in ``room`` with the sim and localisation cores."""
    from amber.common.messages.localization import SetPoseRequest
    from amber.common.occupancy import load_map
    from amber.common.world import load_world
    from amber.services.base_planner.navigator import Navigator
    from amber.services.localization.service import LocalizationCore
    from amber.services.sim.core import SimConfig, Simulation

    world = load_world(ROOT / "worlds" / f"{room}.toml")
    map_path = ROOT / "maps" / f"{room}.yaml"
    sim = Simulation(world, SimConfig(seed=seed))
    loc = LocalizationCore(load_map(map_path), seed=seed)
    start = SE2(*world.start)
    loc.set_pose(SetPoseRequest(pose=start.to_pose()))
    nav = Navigator(load_map_yaml(map_path))
    rng = np.random.default_rng(seed)
    cm = nav.costmap
    x_lo, y_lo = cm.origin_x, cm.origin_y
    x_hi, y_hi = x_lo + cm.width * cm.resolution, y_lo + cm.height * cm.resolution
    control_dt = 1.0 / 20.0
    pose_msg = None

    def tick() -> None:
        nonlocal pose_msg
        for _ in range(5):  # odometry at 100 Hz of sim time for the filter's buffer
            sim.advance(control_dt / 5)
            loc.on_odometry(sim.odometry())
        scan = sim.scan()
        estimate = loc.process_scan(scan)
        if estimate is not None:
            pose_msg = estimate
            nav.update_scan(scan, SE2.from_pose(estimate.pose.pose).as_tuple())

    for _ in range(20):  # let the filter settle at the start pose
        tick()
    records: list[dict[str, Any]] = []
    wall0 = time.perf_counter()
    for _ in range(goals):
        assert pose_msg is not None
        here = SE2.from_pose(pose_msg.pose.pose).as_tuple()
        while True:
            goal = (
                rng.uniform(x_lo, x_hi),
                rng.uniform(y_lo, y_hi),
                rng.uniform(-math.pi, math.pi),
            )
            if nav.footprint.clearance(cm, np.array([goal]), 0.3)[0] < 0.15:
                continue
            if cm.distance_at(np.array([goal[:2]]))[0] < 0.655:
                continue
            try:
                nav.start(goal, 0.03, math.radians(1.0), here, sim.time)
                break
            except BasePlannerError:
                continue
        truth0 = SE2.from_pose(sim.ground_truth().pose.pose)
        t_start = sim.time
        state = "follow"
        while state not in ("succeeded", "aborted") and sim.time - t_start < max_goal_time:
            stamp = pose_msg.stamp if pose_msg is not None else -math.inf
            pose = SE2.from_pose(pose_msg.pose.pose).as_tuple() if pose_msg is not None else None
            out = nav.step(sim.time, pose, stamp)
            state = out.state
            sim.set_base_velocity(out.linear, out.angular)
            tick()
        sim.set_base_velocity(0.0, 0.0)
        for _ in range(10):  # let it come to rest before measuring
            tick()
        truth = SE2.from_pose(sim.ground_truth().pose.pose)
        assert pose_msg is not None
        estimate = SE2.from_pose(pose_msg.pose.pose)
        straight = math.hypot(goal[0] - truth0.x, goal[1] - truth0.y)
        lower = max(
            straight / BASE.max_linear_speed,
            abs(wrap_angle(goal[2] - truth0.yaw)) / BASE.max_angular_speed,
        )
        assert nav.approach is not None
        records.append(
            {
                "ok": state == "succeeded",
                "error": ""
                if state == "succeeded"
                else (out.error.code if out.error else "timeout"),
                "xy": math.hypot(truth.x - goal[0], truth.y - goal[1]),
                "yaw": abs(math.degrees(wrap_angle(truth.yaw - goal[2]))),
                "controller_xy": math.hypot(estimate.x - goal[0], estimate.y - goal[1]),
                "controller_yaw": abs(math.degrees(wrap_angle(estimate.yaw - goal[2]))),
                "localization_xy": math.hypot(estimate.x - truth.x, estimate.y - truth.y),
                "localization_yaw": abs(math.degrees(wrap_angle(estimate.yaw - truth.yaw))),
                "reversals": nav.approach.reversals,
                "time_ratio": (sim.time - t_start) / max(lower, 1e-3),
            }
        )
    ok = [r for r in records if r["ok"]]
    return {
        "goals": len(records),
        "succeeded": len(ok),
        "failures": sorted({r["error"] for r in records if not r["ok"]}),
        "worst_xy_m": max((r["xy"] for r in ok), default=math.nan),
        "worst_yaw_deg": max((r["yaw"] for r in ok), default=math.nan),
        "median_xy_m": statistics.median([r["xy"] for r in ok]) if ok else math.nan,
        "worst_controller_xy_m": max((r["controller_xy"] for r in ok), default=math.nan),
        "worst_controller_yaw_deg": max((r["controller_yaw"] for r in ok), default=math.nan),
        "median_localization_xy_m": statistics.median([r["localization_xy"] for r in ok])
        if ok
        else math.nan,
        "worst_localization_xy_m": max((r["localization_xy"] for r in ok), default=math.nan),
        "worst_localization_yaw_deg": max((r["localization_yaw"] for r in ok), default=math.nan),
        "worst_reversals": max((r["reversals"] for r in records), default=0),
        "median_time_ratio": statistics.median([r["time_ratio"] for r in ok]) if ok else math.nan,
        "worst_time_ratio": max((r["time_ratio"] for r in ok), default=math.nan),
        "wall_s": time.perf_counter() - wall0,
    }


def station_tour(
    room: str,
    overrides: dict[str, Any] | None = None,
    seed: int = 1,
    tolerance_xy_m: float = 0.05,
    tolerance_yaw_rad: float = 0.05,
    max_goal_time: float = 120.0,
    max_stations: int | None = None,
) -> dict[str, Any]:
    """Drive the whole-room mission's stations of ``room`` in order, as its runner does
    (each station's pose, else its alternatives), with the sim and localisation cores.

    ``overrides``: dotted keys of ``config/base_planner.toml`` (``navigator.…``) on top of
    the shipped file. The default tolerances are the mission's (``[runner.tolerances]``).
    Reports ``tour_s`` (sim s from the first station to the last: the mission's base
    motion without the re-parks), ``bound_s`` (the same legs at the drive limits,
    ``max(distance / v_max, |Δyaw| / ω_max)``, as ``motion_lower_bound_s`` counts them),
    time per navigator state, and each reached station's true error against its goal.
    ``max_stations``: only the first that many stations (a short check).
    """
    from amber.common.messages.localization import SetPoseRequest
    from amber.common.messages.mission import MissionSpec
    from amber.common.occupancy import load_map
    from amber.common.params import load_params
    from amber.common.world import load_world
    from amber.services.base_planner.navigator import Navigator
    from amber.services.base_planner.params import BasePlannerParams
    from amber.services.localization.service import LocalizationCore
    from amber.services.scan_mission.stations import GridMap as MissionGrid
    from amber.services.scan_mission.stations import plan_room
    from amber.services.sim.core import SimConfig, Simulation

    params = load_params(ROOT / "config" / "base_planner.toml", BasePlannerParams, overrides)
    world = load_world(ROOT / "worlds" / f"{room}.toml")
    map_path = ROOT / "maps" / f"{room}.yaml"
    grid = load_map_yaml(map_path)
    sim = Simulation(world, SimConfig(seed=seed))
    loc = LocalizationCore(load_map(map_path), seed=seed)
    start = SE2(*world.start)
    loc.set_pose(SetPoseRequest(pose=start.to_pose()))
    nav = Navigator(grid, params.navigator)
    plan = plan_room(
        MissionGrid(
            np.asarray(grid.data, dtype=np.int8),
            grid.resolution,
            SE2(grid.origin_x, grid.origin_y, 0.0),
        ),
        MissionSpec(walls="all"),
        start,
    )
    control_dt = 1.0 / params.rate
    estimate: list[Any] = []

    def tick() -> None:
        for _ in range(5):  # odometry at 5x the control rate for the filter's buffer
            sim.advance(control_dt / 5)
            loc.on_odometry(sim.odometry())
        scan = sim.scan()
        pose = loc.process_scan(scan)
        if pose is not None:
            estimate[:] = [pose]
            nav.update_scan(scan, SE2.from_pose(pose.pose.pose).as_tuple())

    for _ in range(20):  # let the filter settle at the start pose
        tick()
    by_state: dict[str, float] = {}
    errors: list[float] = []
    unreached: list[int] = []
    tour_s = bound_s = 0.0
    previous: tuple[float, float, float] | None = None
    wall0 = time.perf_counter()
    for station in plan.stations[:max_stations]:
        began = sim.time
        reached: tuple[float, float, float] | None = None
        for candidate in [station.pose, *station.alternatives]:
            goal = (candidate.x, candidate.y, candidate.yaw)
            here = SE2.from_pose(estimate[0].pose.pose).as_tuple()
            try:
                nav.start(goal, tolerance_xy_m, tolerance_yaw_rad, here, sim.time)
            except BasePlannerError:
                continue
            state = "follow"
            t_goal = sim.time
            while state not in ("succeeded", "aborted") and sim.time - t_goal < max_goal_time:
                out = nav.step(
                    sim.time, SE2.from_pose(estimate[0].pose.pose).as_tuple(), estimate[0].stamp
                )
                state = out.state
                phase = nav.approach.phase if state == "approach" and nav.approach else ""
                key = f"{state}/{phase}" if phase else state
                by_state[key] = by_state.get(key, 0.0) + control_dt
                sim.set_base_velocity(out.linear, out.angular)
                tick()
            sim.set_base_velocity(0.0, 0.0)
            if state == "succeeded":
                reached = goal
                break
        for _ in range(10):  # come to rest before measuring
            tick()
        if reached is None:
            unreached.append(station.index)
            continue
        truth = SE2.from_pose(sim.ground_truth().pose.pose)
        errors.append(math.hypot(truth.x - reached[0], truth.y - reached[1]))
        if previous is not None:
            distance = math.hypot(reached[0] - previous[0], reached[1] - previous[1])
            turn = abs(wrap_angle(reached[2] - previous[2]))
            bound_s += max(distance / BASE.max_linear_speed, turn / BASE.max_angular_speed)
            tour_s += sim.time - began
        previous = reached
    return {
        "stations": len(plan.stations),
        "unreached": unreached,
        "tour_s": round(tour_s, 1),
        "bound_s": round(bound_s, 1),
        "tour_over_bound": round(tour_s / bound_s, 2) if bound_s > 0 else None,
        "by_state_s": {k: round(v, 1) for k, v in sorted(by_state.items(), key=lambda kv: -kv[1])},
        "worst_xy_m": round(max(errors), 4) if errors else None,
        "median_xy_m": round(statistics.median(errors), 4) if errors else None,
        "overrides": overrides or {},
        "wall_s": round(time.perf_counter() - wall0, 1),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; prints one JSON object with ``--json``."""
    parser = argparse.ArgumentParser(prog="amber bench base_planner")
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--goals", type=int, default=25, help="closed-loop goals per room (2 rooms)"
    )
    parser.add_argument("--queries", type=int, default=20, help="A* queries per map")
    parser.add_argument("--skip-closed-loop", action="store_true")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--tour",
        metavar="ROOM",
        help="only the station tour of ROOM (the mission's stations in order, closed loop)",
    )
    parser.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="with --tour: also tour with this base_planner.toml key changed, side by side "
        "(repeatable, e.g. navigator.approach.linear_gain=1.2)",
    )
    args = parser.parse_args(list(argv) if argv is not None else None)
    results: dict[str, Any] = {"machine_note": "2 shared cores; medians"}
    if args.tour:
        results["tour"] = station_tour(args.tour, None, args.seed)
        if args.set:
            results["tour_variant"] = station_tour(args.tour, parse_sets(args.set), args.seed)
        print(json.dumps(results) if args.json else results)
        return 0
    default = astar_stats(
        "default",
        load_map_yaml(ROOT / "maps" / "default_room.yaml"),
        args.queries,
        args.seed,
        exact=args.queries,
    )
    big = astar_stats("40m", warehouse_40m(), max(5, args.queries // 2), args.seed, exact=3)
    results.update(default)
    results.update(big)
    results["astar_cost_ratio"] = max(
        default["astar_default_cost_ratio"], big["astar_40m_cost_ratio"]
    )
    warehouse = ROOT / "tests" / "fixtures" / "ros_maps" / "warehouse.yaml"
    if warehouse.is_file():
        results.update(astar_stats("warehouse", load_map_yaml(warehouse), 5, args.seed, exact=1))
    else:
        results["astar_warehouse_ms"] = None
    results["dwa_step_ms"] = dwa_step_ms(load_map_yaml(ROOT / "maps" / "default_room.yaml"))
    if args.skip_closed_loop:
        results["closed_loop"] = "not measured (--skip-closed-loop)"
    else:
        rooms = {
            room: closed_loop(room, args.goals, args.seed) for room in ("default_room", "l_room")
        }
        results["closed_loop"] = rooms
        total = sum(r["goals"] for r in rooms.values())
        results["success_rate"] = sum(r["succeeded"] for r in rooms.values()) / max(total, 1)
        results["final_position_error_m"] = max(r["worst_xy_m"] for r in rooms.values())
        results["final_yaw_error_deg"] = max(r["worst_yaw_deg"] for r in rooms.values())
        results["final_reversals"] = max(r["worst_reversals"] for r in rooms.values())
        results["time_ratio"] = statistics.median([r["median_time_ratio"] for r in rooms.values()])
    if args.json:
        print(json.dumps(results))
    else:
        for key, value in results.items():
            print(f"{key}: {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
