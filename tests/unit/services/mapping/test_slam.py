"""SLAM core: pose graph loop closure, tracking on synthetic rooms, grid rebuild and
alignment."""

from __future__ import annotations

import math

import msgspec
import numpy as np

from amber.common.geometry import SE2
from amber.services.mapping.config import LoopConfig, MappingConfig
from amber.services.mapping.posegraph import PoseGraph
from amber.services.mapping.slam import Scan, Slam, lidar_mount

from .synthetic import ANGLE_INC, ANGLE_MIN, raycast, room_segments


def test_a_loop_closure_removes_injected_odometry_drift() -> None:
    # a 4 m square driven once; every edge carries a 1° yaw and 2 % length error
    truth = [SE2()]
    for k in range(16):
        step = SE2(1.0, 0.0, math.pi / 2 if k % 4 == 3 else 0.0)
        truth.append(truth[-1] * step)
    cov = np.diag([0.02**2, 0.02**2, math.radians(1.0) ** 2])
    graph = PoseGraph(truth[0], (1e-3, 1e-3, 1e-3))
    estimate = truth[0]
    for k in range(1, len(truth)):
        true_rel = truth[k - 1].inverse() * truth[k]
        drifted = SE2(true_rel.x * 1.02, true_rel.y, true_rel.yaw + math.radians(1.0))
        estimate = estimate * drifted
        graph.add_node(estimate, drifted, cov)
    graph.optimize()
    before = graph.poses[-1].distance(truth[-1])
    # the last pose is back at the start: the scan match against the first submap says so
    loop_cov = np.diag([0.005**2, 0.005**2, math.radians(0.2) ** 2])
    graph.add_loop(0, len(truth) - 1, truth[0].inverse() * truth[-1], loop_cov, 1.345)
    graph.optimize(extra_iterations=2)
    after = graph.poses[-1].distance(truth[-1])
    assert before > 0.5
    assert after < 0.01
    errors = [p.distance(t) for p, t in zip(graph.poses, truth, strict=True)]
    assert max(errors) < 0.5 * before


HALL = room_segments(
    [(0.0, 0.0), (8.0, 0.0), (8.0, 3.0), (0.0, 3.0)],
    [(x, 0.8, x + 0.3, 1.1) for x in np.arange(2.0, 7.0, 2.5)]
    + [(x, 1.9, x + 0.2, 2.2) for x in np.arange(3.1, 7.0, 3.0)],
)


def _drive_hall(loops: bool, seed: int = 3) -> tuple[Slam, float, float]:
    """Out along an 8 m hall and back with a short-range lidar and drifting odometry;
    returns (slam, final position error, odometry-only final error)."""
    rng = np.random.default_rng(seed)
    start = SE2(1.0, 1.5, 0.0)
    loop = LoopConfig() if loops else LoopConfig(min_separation_keyframes=10**6)
    slam = Slam(start, MappingConfig(loop=loop))
    lidar = lidar_mount()
    true, odom, dt = start, SE2(), 0.1

    def scan(t: float) -> Scan:
        ranges = raycast(HALL, true * lidar, 0.01, rng, range_max=3.5)
        return Scan(t, ranges, ANGLE_MIN, ANGLE_INC, 0.1, 3.5)

    slam.process(scan(0.0), odom)
    t = 0.0
    for lin, ang, dur in [(0.3, 0.0, 6.0 / 0.3), (0.0, 0.5, math.pi / 0.5), (0.3, 0.0, 6.0 / 0.3)]:
        for _ in range(int(dur / dt)):
            true = true * SE2(lin * dt, 0.0, ang * dt)
            noise = rng.normal(0.0, 0.001)
            odom = odom * SE2(lin * dt * 1.01, 0.0, ang * dt * 1.01 + 0.01 * lin * dt + noise)
            t += dt
            slam.process(scan(t), odom)
    return slam, slam.pose.distance(true), (start * odom).distance(true)


def test_tracking_and_loop_closure_in_a_hall() -> None:
    with_loops, err_loops, err_odom = _drive_hall(True)
    _, err_front, _ = _drive_hall(False)
    assert err_odom > 0.3  # the odometry alone is far off
    assert with_loops.stats.loop_closures > 0
    assert err_loops < 0.015
    assert err_loops <= err_front + 0.002


def test_grid_is_aligned_to_the_start_pose_and_walls_land_in_their_cells() -> None:
    rng = np.random.default_rng(0)
    segments = room_segments([(0.0, 0.0), (5.0, 0.0), (5.0, 4.0), (0.0, 4.0)])
    start = SE2(2.013, 1.987, 0.0)
    slam = Slam(start)
    lidar = lidar_mount()
    odom = SE2()
    pose = start
    for k in range(80):
        ranges = raycast(segments, pose * lidar, 0.01, rng)
        slam.process(Scan(0.05 * k, ranges, ANGLE_MIN, ANGLE_INC, 0.1, 30.0), odom)
        step = SE2(0.0, 0.0, 0.08)
        pose, odom = pose * step, odom * step
    grid = slam.occupancy_map()
    res = grid.resolution
    # cell centres on a lattice through the start position
    centre = grid.grid_to_world(np.array([[0.5, 0.5]]))[0]
    offs = (centre - np.array([start.x, start.y])) / res
    assert np.allclose(offs, np.round(offs), atol=1e-6)
    occ = grid.cell_centers(grid.occupied())
    d = np.min(
        np.abs(np.column_stack([occ[:, 0], occ[:, 0] - 5.0, occ[:, 1], occ[:, 1] - 4.0])), axis=1
    )
    assert len(occ) > 250
    assert np.percentile(d, 95) <= 0.5 * res + 0.015
    # the robot's own floor and the room's middle are free
    assert grid.free()[
        tuple(np.floor(grid.world_to_grid(np.array([[2.5, 2.0]]))[0][::-1]).astype(int))
    ]


def _restart_run(announce: bool, seed: int = 5) -> tuple[float, float]:
    """Along the hall; half way the odometry's frame restarts (a new epoch: it starts
    again at an arbitrary pose) while the robot creeps 4 cm / 1°; then on. Returns the
    position error right after the restart and at the end."""
    rng = np.random.default_rng(seed)
    start = SE2(1.0, 1.5, 0.0)
    slam = Slam(start)
    lidar = lidar_mount()
    true, odom, dt, t = start, SE2(), 0.1, 0.0

    def feed() -> None:
        ranges = raycast(HALL, true * lidar, 0.01, rng, range_max=3.5)
        slam.process(Scan(t, ranges, ANGLE_MIN, ANGLE_INC, 0.1, 3.5), odom)

    feed()

    def drive(metres: float) -> None:
        nonlocal true, odom, t
        for _ in range(int(metres / (0.3 * dt))):
            true, odom, t = true * SE2(0.03, 0.0, 0.0), odom * SE2(0.03, 0.0, 0.0), t + dt
            feed()

    drive(1.5)
    true = true * SE2(0.04, 0.0, math.radians(1.0))
    odom = SE2(3.0, -2.0, 1.2)  # the new frame's first pose: unrelated to the old one
    t += dt
    if announce:
        slam.restart_odometry()
    feed()
    right_after = slam.pose.distance(true)
    drive(1.5)
    return right_after, slam.pose.distance(true)


def test_an_odometry_restart_re_anchors_instead_of_jumping() -> None:
    after, end = _restart_run(announce=True)
    assert after < 0.01
    assert end < 0.015
    # the same data without the restart being announced: the frame change is taken as motion
    jumped, _ = _restart_run(announce=False)
    assert jumped > 0.5


ROOM = room_segments(
    [(0.0, 0.0), (5.0, 0.0), (5.0, 4.0), (0.0, 4.0)],
    [(2.2, 1.8, 2.8, 2.3), (0.0, 3.4, 0.5, 4.0)],
)


def _laps(
    laps: int, cover_distance_m: float, inset_last_m: float = 0.0, seed: int = 11
) -> tuple[Slam, list[int], list[float]]:
    """The same 2.4 × 1.6 m rectangle driven ``laps`` times (turning in place at the corners)
    with drifting odometry; the last lap ``inset_last_m`` inside the others. Returns the
    SLAM, the keyframes after each lap and the position error at each lap's end."""
    rng = np.random.default_rng(seed)
    start = SE2(1.0, 0.9, 0.0)
    front = msgspec.structs.replace(MappingConfig().front, cover_distance_m=cover_distance_m)
    slam = Slam(start, MappingConfig(front=front))
    lidar = lidar_mount()
    true, odom, t = start, SE2(), 0.0
    counts: list[int] = []
    errors: list[float] = []

    def move(step: SE2) -> None:
        nonlocal true, odom, t
        true, t = true * step, t + 0.1
        odom = odom * SE2(step.x * 1.01, 0.0, step.yaw * 1.01 + 0.01 * step.x)
        ranges = raycast(ROOM, true * lidar, 0.01, rng, range_max=8.0)
        slam.process(Scan(t, ranges, ANGLE_MIN, ANGLE_INC, 0.1, 8.0), odom)

    move(SE2())
    stride, inset_steps = 0.08, round(inset_last_m / 0.08)
    for lap in range(laps):
        inset = inset_steps if lap == laps - 1 else 0
        if inset:  # left, inset, right, inset: to the inner rectangle's corner
            for turn in (1.0, -1.0):
                for _ in range(8):
                    move(SE2(0.0, 0.0, turn * math.pi / 16))
                for _ in range(inset):
                    move(SE2(stride, 0.0, 0.0))
        for leg in range(4):
            for _ in range((30 if leg % 2 == 0 else 20) - 2 * inset):
                move(SE2(stride, 0.0, 0.0))
            for _ in range(8):
                move(SE2(0.0, 0.0, math.pi / 16))
        counts.append(slam.stats.keyframes)
        errors.append(slam.pose.distance(true))
    return slam, counts, errors


def _wall_error_p95(slam: Slam) -> float:
    grid = slam.occupancy_map()
    occ = grid.cell_centers(grid.occupied())
    d = np.min(
        np.abs(np.column_stack([occ[:, 0], occ[:, 0] - 5.0, occ[:, 1], occ[:, 1] - 4.0])), axis=1
    )
    outer = d < 0.3  # the room's walls, not the boxes
    return float(np.percentile(d[outer], 95))


def test_driving_the_same_loop_again_adds_no_nodes_and_keeps_the_map() -> None:
    # Laps 1-3 on the same rectangle, lap 4 0.48 m inside it (new ground: its legs are
    # 1.44 and 0.64 m long against 2.4 and 1.6).
    bounded, counts, errors = _laps(4, cover_distance_m=0.3, inset_last_m=0.5)
    unbounded, counts_all, errors_all = _laps(2, cover_distance_m=0.0)
    # Without the bound every lap adds its keyframes again (the control).
    assert counts_all[1] >= 1.8 * counts_all[0]
    # With it, laps 2 and 3 drive over mapped places: (almost) no node is added ...
    assert counts[2] <= counts[0] + 3
    assert bounded.stats.covered > counts[0]
    # ... while new ground still adds its nodes.
    assert counts[3] - counts[2] >= 0.25 * counts[0]
    assert len(bounded.graph.poses) == counts[3]  # type: ignore[union-attr]
    # The loop at the end of lap 1 is still closed, and the pose stays as good.
    assert bounded.stats.loop_closures >= 1
    assert max(errors) < 0.01
    assert max(errors[:2]) <= max(errors_all) + 0.003
    res = bounded.occupancy_map().resolution
    assert _wall_error_p95(bounded) <= 0.5 * res + 0.015
    assert _wall_error_p95(bounded) <= _wall_error_p95(unbounded) + 0.005
