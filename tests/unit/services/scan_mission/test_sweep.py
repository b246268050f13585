"""Sweep mode with fake movers: rows swept at the spec's speed, every reading stored with
its measured path, the points' cells filled from them, a cut path continued, resumes
that never store a reading twice, and the time budget."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from amber.common.geometry import SE2
from amber.common.messages.mission import MissionSpec
from amber.services.scan_mission.runner import MissionRunner, MoveTiming, NextMove
from amber.services.scan_mission.stations import plan_room
from amber.services.scan_mission.store import ResultsStore
from amber.services.sim.radiation import PointSource

from .fakes import FakeArm, FakeRobot, fakes
from .synthetic import rasterise

ROOM = [(0.0, 0.0), (3.0, 0.0), (3.0, 2.4), (0.0, 2.4)]
SPEC = MissionSpec(walls=[1], spacing=0.1, band=[0.7, 1.1], standoff=0.08, sweep_speed=0.2)


def _mission(tmp_path: Path, spec: MissionSpec = SPEC) -> tuple[ResultsStore, str]:
    store = ResultsStore(tmp_path / "results.sqlite")
    plan = plan_room(rasterise(ROOM), spec, SE2(1.5, 1.2, 0.0))
    store.create_mission("s1", spec, plan)
    return store, "s1"


def _robot(**kwargs: object) -> FakeRobot:
    return FakeRobot(
        outline=ROOM,
        sources=[PointSource((3.03, 1.2, 0.9), 5.0)],
        pose=SE2(1.5, 1.2, 0.0),
        **kwargs,
    )  # type: ignore[arg-type]


def test_sweep_stores_every_reading_with_its_path_and_fills_every_cell(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    plan = store.plan(mid)
    assert np.allclose(plan.heights, [0.75, 0.85, 0.95, 1.05])  # 0.1 m rows centred in the band
    robot = _robot()
    assert MissionRunner(store, mid, **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    assert robot.sweeps and set(robot.sweeps) == {0.2}
    readings = store.readings(mid)
    assert len(readings) > 50
    wall = next(w for w in plan.walls if w.wall_id == 1)
    for r in readings:
        start = np.array([r["x0"], r["y0"], r["z0"]])
        end = np.array([r["x1"], r["y1"], r["z1"]])
        # 0.1 s at 0.2 m/s: the detector moved ≤ 2 cm in a window (less at a turn).
        assert np.linalg.norm(end - start) <= 0.2 * 0.1 + 0.002  # the fake logs every 5 ms
        assert abs(wall.distance(0.5 * (start + end)) - SPEC.standoff) < 0.01
        assert len(r["joints0"]) == 6 and len(r["joints1"]) == 6
        assert abs(np.linalg.norm([r["qx"], r["qy"], r["qz"], r["qw"]]) - 1.0) < 1e-9
    # Zig-zag: consecutive rows run in opposite directions along the wall.
    moving = [r for r in readings if abs(r["y1"] - r["y0"]) > 1e-4]
    directions = np.sign([r["y1"] - r["y0"] for r in moving])
    assert np.any(directions > 0) and np.any(directions < 0)
    counts = store.counts(mid)
    assert counts.planned == counts.measured > 0
    rows = store.rows(mid)
    for row in rows:
        # A point row is the readings of its cell: measured positions inside the cell.
        assert abs(row["z"] - row["v"]) <= 0.05 + 1e-6
        assert abs(wall.along(np.array([row["x"], row["y"]])) - row["u"]) <= 0.05 + 1e-6
    # The cells' counts add up to no more than the readings' (each reading fills one cell).
    assert sum(r["counts"] for r in rows) <= sum(r["counts"] for r in readings)


def test_a_cut_sweep_continues_from_the_next_pose(tmp_path: Path) -> None:
    # The arm's Cartesian path cannot pass below 0.8 m: the planner cuts the path there,
    # the runner moves to the next pose by RRT and sweeps on.
    store, mid = _mission(tmp_path)
    robot = _robot(sweep_refuses=lambda p: bool(p[2] < 0.8))
    assert MissionRunner(store, mid, **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    assert store.counts(mid).unreachable == 0
    assert robot.moves.count(("sweep", 0)) > 1
    assert ("rrt_connect", 0) in robot.moves


def test_time_budget_books_the_station_steps(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    MissionRunner(store, mid, **fakes(_robot())).run()  # type: ignore[arg-type]
    budget = store.time_budget(mid)
    assert budget["base_motion"] > 0 and budget["sweep_dwell"] > 0 and budget["arm_transit"] > 0
    assert sum(budget.values()) <= store.mission(mid).sim_elapsed + 1e-6


def test_resume_after_a_completed_sweep_adds_no_reading(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    MissionRunner(store, mid, **fakes(_robot())).run()  # type: ignore[arg-type]
    before = len(store.readings(mid))
    robot = _robot()
    assert MissionRunner(store, mid, **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    assert len(store.readings(mid)) == before
    assert not robot.sweeps


def test_stop_mode_on_the_same_grid_stores_no_readings(tmp_path: Path) -> None:
    spec = MissionSpec(walls=[1], spacing=0.1, band=[0.7, 1.1], standoff=0.08, mode="stop")
    store, mid = _mission(tmp_path, spec)
    robot = _robot()
    assert MissionRunner(store, mid, **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    assert not store.readings(mid) and not robot.sweeps
    assert store.counts(mid).measured == len(store.plan(mid).points)


class HintedArm(FakeArm):
    """A fake arm that takes the runner's hints and logs every move with the hint it got."""

    def __init__(self, robot: FakeRobot) -> None:
        super().__init__(robot)
        self.log: list[dict[str, object]] = []
        self._hint: tuple[NextMove | None, list[bool]] = (None, [])

    def hint(self, then: NextMove | None, resumable: Sequence[bool] = ()) -> None:
        self._hint = (then, list(resumable))

    def _entry(self, kind: str, **fields: object) -> dict[str, object]:
        then, resumable = self._hint
        self._hint = (None, [])
        entry = {"kind": kind, "then": then, "resumable": resumable, **fields}
        self.log.append(entry)
        return entry

    def move_to(
        self, tool_pose: np.ndarray, *, planner: str = "rrt_connect", ik_seed: int = 0
    ) -> None:
        entry = self._entry("move_to", pose=np.array(tool_pose), planner=planner)
        entry["failed"] = True
        super().move_to(tool_pose, planner=planner, ik_seed=ik_seed)
        entry["failed"] = False

    def sweep(self, tool_poses: Sequence[np.ndarray], *, speed: float) -> MoveTiming | None:
        entry = self._entry("sweep", poses=[np.array(p) for p in tool_poses], speed=speed)
        entry["failed"] = True  # not even the first pose: nothing executed, nothing planned ahead
        timing = super().sweep(tool_poses, speed=speed)
        entry["failed"] = False
        entry["reached"] = timing.reached if timing is not None else None
        return timing

    def stow(self) -> None:
        self._entry("stow")
        super().stow()


def test_every_hint_names_the_move_the_runner_sends_next(tmp_path: Path) -> None:
    # With cut sweeps (nothing below 0.8 m by a Cartesian path) and without: every move's
    # hint must be the move that follows it, so the arm planner's plan made ahead is the one asked for. A
    # cut sweep is followed by a transit to the first pose not reached that is resumable.
    log: list[dict[str, object]] = []
    for k, refuses in enumerate([lambda p: bool(p[2] < 0.8), lambda _p: False]):
        (tmp_path / str(k)).mkdir()
        store, mid = _mission(tmp_path / str(k))
        robot = _robot(sweep_refuses=refuses)
        arm = HintedArm(robot)
        kwargs = fakes(robot)
        kwargs["arm"] = arm
        assert MissionRunner(store, mid, **kwargs).run() == "completed"  # type: ignore[arg-type]
        log += [*arm.log, {"kind": "end", "then": None}]
    checked = {"sweep after a transit": 0, "stow after a sweep": 0, "transit after a cut": 0}
    for move, following in itertools.pairwise(log):
        if move.get("failed"):
            continue
        reached = move.get("reached")
        poses = move.get("poses")
        if move["kind"] == "sweep" and reached is not None and reached < len(poses):  # type: ignore[arg-type]
            flags = move["resumable"]
            assert len(flags) == len(poses)  # type: ignore[arg-type]
            index = next(k for k in range(reached, len(flags)) if flags[k])  # type: ignore[arg-type, index]
            assert following["kind"] == "move_to" and following["planner"] == "rrt_connect"
            assert np.array_equal(following["pose"], poses[index])  # type: ignore[index]
            checked["transit after a cut"] += 1
            continue
        then = move["then"]
        if then is None:
            continue
        assert isinstance(then, NextMove)
        if then.kind == "sweep":
            assert following["kind"] == "sweep" and following["speed"] == then.speed
            assert len(following["poses"]) == len(then.poses)  # type: ignore[arg-type]
            assert all(
                np.array_equal(a, b)
                for a, b in zip(following["poses"], then.poses, strict=True)  # type: ignore[call-overload]
            )
            checked["sweep after a transit"] += 1
        else:
            assert following["kind"] == "stow"
            checked["stow after a sweep"] += 1
    assert all(count > 0 for count in checked.values()), checked
