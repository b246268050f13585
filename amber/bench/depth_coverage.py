"""How much of the arm's swept volume the depth cameras have seen before the arm moves.

``amber bench depth_coverage [--json]``

For each candidate set of depth-camera mounts: the sim parks the base where the mission
parks it (base centre 0.82 m from a wall face, facing it) in the default room, each camera
takes one cloud with the arm stowed, and the clouds go into the arm planner's occupancy
octree. Then the arm scans the station as the mission does (three rows 0.5 / 0.9 / 1.3 m,
five columns across ±0.44 m, zig-zag, and back to the stowed pose) with the planner told
to treat unknown space as free (so the swept volume does not depend on the cameras). Every
executed sample's arm body (the link capsules, 2 cm grid) is looked up in the octree:
``unseen_fraction`` is the share of swept voxels that no camera had observed — space the
arm would enter blind. The mounts in :data:`amber.common.robot.DEPTH_SENSORS` are the
chosen candidate.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from amber.common.geometry import SE2
from amber.common.robot import DEPTH_SENSORS, MOUNTS, DepthMount
from amber.common.world import load_world
from amber.services.arm_planner.core import ArmPlanner, ArmPlannerConfig
from amber.services.arm_planner.occupancy_world import OccupancyConfig
from amber.services.arm_planner.planners import ArmPlannerError
from amber.services.sim.core import SimConfig, Simulation
from amber.services.sim.node import resolve_world

FRONT = DepthMount("depth_sensor", MOUNTS.depth_xyz, MOUNTS.depth_pitch)
CANDIDATES: dict[str, tuple[DepthMount, ...]] = {
    "front_only": (FRONT,),
    "front+up_0.45": (FRONT, DepthMount("depth_upper", (0.30, 0.0, 1.20), -0.45)),
    "front+mast_1.8_down": (FRONT, DepthMount("depth_mast", (-0.20, 0.0, 1.80), 0.70)),
    "front+mast_2.0_down": (FRONT, DepthMount("depth_mast", (-0.30, 0.0, 2.00), 0.75)),
    "front+mast_2.0_steep": (FRONT, DepthMount("depth_mast", (-0.30, 0.0, 2.00), 0.90)),
    "front+mast_2.0_0.8": (FRONT, DepthMount("depth_mast", (-0.30, 0.0, 2.00), 0.80)),
    "front+mast_2.2_0.9": (FRONT, DepthMount("depth_mast", (-0.30, 0.0, 2.20), 0.90)),
    "front_level+mast_2.0_steep": (
        DepthMount("depth_sensor", MOUNTS.depth_xyz, 0.0),
        DepthMount("depth_mast", (-0.30, 0.0, 2.00), 0.90),
    ),
    "chosen": DEPTH_SENSORS,
}
HEIGHTS = (0.5, 0.9, 1.3)
COLUMNS = np.linspace(-0.44, 0.44, 5)
BASE_TO_FACE = 0.82
STANDOFF = 0.12


def facing_wall(x: float, y: float, z: float) -> np.ndarray:
    """Detector pose at (x, y, z) in base_link with its axis along +x."""
    pose = np.eye(4)
    pose[:3, :3] = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    pose[:3, 3] = (x, y, z)
    return pose


def station_sweep(planner: ArmPlanner) -> list[np.ndarray]:
    """Executed joint samples of one station's scan (unknown space free)."""
    x = BASE_TO_FACE - STANDOFF
    samples: list[np.ndarray] = []
    q = planner.arm.home.copy()
    for r, z in enumerate(HEIGHTS):
        for y in COLUMNS if r % 2 == 0 else COLUMNS[::-1]:
            try:
                result = planner.plan(goal_pose=facing_wall(x, float(y), z), start=q)
            except ArmPlannerError:
                continue
            samples += list(result.trajectory.positions)
            q = result.goal_q
    with contextlib.suppress(ArmPlannerError):
        samples += list(planner.plan(goal_q=planner.arm.home, start=q).trajectory.positions)
    return samples


def measure(
    mounts: tuple[DepthMount, ...], stations: list[tuple[float, float, float]]
) -> dict[str, Any]:
    """Unseen share of the swept voxels over the stations for one set of mounts."""
    world = load_world(resolve_world(Path("worlds/default_room.toml")))
    sim = Simulation(world, SimConfig(seed=1).noiseless())
    swept_total = unseen_total = 0
    per_station = []
    for x, y, yaw in stations:
        planner = ArmPlanner(
            ArmPlannerConfig(occupancy=OccupancyConfig(unknown_is_occupied=False)), seed=1
        )
        sim.teleport_base(x, y, yaw)
        sim.set_arm_configuration(planner.arm.home)
        odom = SE2(x, y, yaw)
        for mount in mounts:
            cloud = sim.points(mount)
            pts = np.frombuffer(cloud.data, dtype="<f4").reshape(-1, 3).astype(np.float64)
            planner.add_cloud(pts, mount.transform(), odom, sim.time, planner.arm.home)
        planner.refresh_world(odom, planner.arm.home)
        samples = station_sweep(planner)
        body = np.vstack([planner._body_points(q, odom) for q in samples[::2]])
        res = planner.world.config.resolution
        keys = np.unique(np.floor(body / res).astype(np.int64), axis=0)
        keys = keys[(keys[:, 2] + 0.5) * res >= planner.world.config.floor_margin]
        centres = np.asarray((keys + 0.5) * res, dtype=np.float64)
        # The stowed arm's own body is known free before it moves (refresh_world marks it).
        labels = planner.world.labels_odom(centres)
        unseen = int(np.count_nonzero(labels == -1))
        swept_total += len(centres)
        unseen_total += unseen
        per_station.append({"station": [x, y, yaw], "swept_voxels": len(centres), "unseen": unseen})
        if unseen:
            local = centres[labels == -1] - np.array([x, y, 0.0])
            hist_z = np.histogram(local[:, 2], bins=[0, 0.4, 0.8, 1.2, 1.6, 2.0, 2.4])[0]
            hist_x = np.histogram(local[:, 0], bins=[-0.6, 0.0, 0.3, 0.45, 0.6, 0.8, 1.0])[0]
            per_station[-1]["unseen_by_z"] = hist_z.tolist()
            per_station[-1]["unseen_by_x"] = hist_x.tolist()
    return {
        "mounts": [
            {"frame": m.frame, "xyz": list(m.xyz), "pitch": m.pitch, "yaw": m.yaw} for m in mounts
        ],
        "swept_voxels": swept_total,
        "unseen_voxels": unseen_total,
        "unseen_fraction": unseen_total / swept_total if swept_total else float("nan"),
        "stations": per_station,
    }


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``amber bench depth_coverage``."""
    parser = argparse.ArgumentParser(prog="amber bench depth_coverage", description=__doc__)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--candidates", nargs="*", default=list(CANDIDATES))
    parser.add_argument("--stations", type=int, default=2)
    args = parser.parse_args(argv)
    # East wall face at x = 6 (default room): two sections, one next to the box-free floor,
    # one at the wall's north end.
    stations = [(6.0 - BASE_TO_FACE, 1.2, 0.0), (6.0 - BASE_TO_FACE, 3.6, 0.0)][: args.stations]
    out = {name: measure(CANDIDATES[name], stations) for name in args.candidates}
    if args.json:
        print(json.dumps(out))
    else:
        for name, result in out.items():
            print(
                f"{name:16s} swept {result['swept_voxels']:6d}  unseen {result['unseen_voxels']:6d}"
                f"  ({result['unseen_fraction']:.1%})"
            )
            for st in result["stations"]:
                print("   ", st)
    return 0


if __name__ == "__main__":
    sys.exit(main())
