"""The mission runner with fake movers: a small room end to end, honest failures, pause, cancel."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np

from amber.common.geometry import SE2
from amber.common.messages.core import LaserScan
from amber.common.messages.mission import MissionProgress, MissionSpec
from amber.services.scan_mission.runner import MissionRunner, RunnerConfig
from amber.services.scan_mission.stations import footprint_free, plan_room
from amber.services.scan_mission.store import ResultsStore
from amber.services.sim.radiation import PointSource

from .fakes import FakeRobot, FakeSafety, FakeSensors, fakes
from .synthetic import rasterise

ROOM = [(0.0, 0.0), (3.0, 0.0), (3.0, 2.4), (0.0, 2.4)]
SPEC = MissionSpec(spacing=0.3, heights=[0.6, 1.1], standoff=0.08, dwell=1.0, mode="stop")


def _mission(
    tmp_path: Path, spec: MissionSpec = SPEC, mission_id: str = "m1"
) -> tuple[ResultsStore, str]:
    store = ResultsStore(tmp_path / "results.sqlite")
    plan = plan_room(rasterise(ROOM), spec, SE2(1.5, 1.2, 0.0))
    store.create_mission(mission_id, spec, plan)
    return store, mission_id


def _robot(**kwargs: object) -> FakeRobot:
    return FakeRobot(
        outline=ROOM,
        sources=[PointSource((3.03, 1.2, 0.9), 5.0)],
        pose=SE2(1.5, 1.2, 0.0),
        **kwargs,
    )  # type: ignore[arg-type]


def test_small_room_completes_and_stores_unreachable_points_honestly(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    plan = store.plan(mid)
    # The arm cannot reach high points near the west wall (x < 0.4 m).
    robot = _robot(arm_refuses=lambda p: bool(p[0] < 0.4 and p[2] > 1.0))
    progress: list[MissionProgress] = []
    runner = MissionRunner(store, mid, **fakes(robot), on_progress=progress.append)  # type: ignore[arg-type]
    assert runner.run() == "completed"
    rows = store.rows(mid)
    assert sorted(r["point_id"] for r in rows) == [p.point_id for p in plan.points]
    assert [r["seq"] for r in rows] == list(range(1, len(rows) + 1))
    refused = {p.point_id for p in plan.points if p.position[0] < 0.4 and p.position[2] > 1.0}
    assert refused
    by_id = {r["point_id"]: r for r in rows}
    for pid, row in by_id.items():
        if pid in refused:
            assert row["status"] == "unreachable"
            assert row["dose_rate_usv_h"] is None and row["counts"] is None
            assert "IK: no solution" in row["reason"]
        else:
            assert row["status"] == "measured" and row["counts"] > 0
            planned = plan.points[pid].position
            # Position from the held pose and the localised pose: on the planned point.
            assert np.linalg.norm(np.subtract((row["x"], row["y"], row["z"]), planned)) < 0.01
    counts = store.counts(mid)
    assert counts.planned == len(plan.points) and counts.unreachable == len(refused)
    assert counts.measured == len(plan.points) - len(refused)
    assert progress[-1].state == "completed" and progress[-1].fraction == 1.0
    # The hottest reading faces the source on the east wall.
    hottest = max((r for r in rows if r["status"] == "measured"), key=lambda r: r["counts"])
    assert hottest["x"] > 2.8 and abs(hottest["y"] - 1.2) < 0.2


def test_cartesian_first_then_rrt_fallback(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    robot = _robot(cartesian_refuses=lambda p: bool(p[2] > 1.0))
    assert MissionRunner(store, mid, **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    assert store.counts(mid).unreachable == 0
    assert ("cartesian", 0) in robot.moves and ("rrt_connect", 0) in robot.moves
    # Every Cartesian failure was followed by an RRT attempt.
    for a, b in zip(robot.moves, robot.moves[1:], strict=False):
        if a[0] == "cartesian":
            assert b[0] in {"cartesian", "rrt_connect"}


def test_unreachable_station_uses_an_alternative(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    plan = store.plan(mid)
    first = plan.stations[0].pose
    robot = _robot(base_refuses=lambda p: p == first)
    assert MissionRunner(store, mid, **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    assert (
        robot.navigations[0] == first and robot.navigations[1] == plan.stations[0].alternatives[0]
    )
    assert store.counts(mid).unreachable == 0


def test_station_without_reachable_pose_is_reported(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    plan = store.plan(mid)
    dead = plan.stations[1]
    poses = [dead.pose, *dead.alternatives]
    robot = _robot(base_refuses=lambda p: p in poses)
    assert MissionRunner(store, mid, **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    rows = {r["point_id"]: r for r in store.rows(mid)}
    assert len(rows) == len(plan.points)
    lost = [rows[pid] for pid in dead.point_ids if rows[pid]["status"] != "measured"]
    # Points the next station reaches were measured from there; the rest say why not.
    for row in lost:
        assert row["status"] == "unreachable" and "base could not reach" in row["reason"]
        assert row["dose_rate_usv_h"] is None


def test_pause_while_a_dependency_is_away(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    robot = _robot(outage=3)
    progress: list[MissionProgress] = []
    config = RunnerConfig(pause_poll_s=0.0)
    runner = MissionRunner(store, mid, **fakes(robot), config=config, on_progress=progress.append)  # type: ignore[arg-type]
    assert runner.run() == "completed"
    states = [p.state for p in progress]
    assert "paused" in states and states.index("paused") < len(states) - 1
    paused = next(p for p in progress if p.state == "paused")
    assert paused.error_code == "dependency_unavailable" and "stale" in paused.detail
    assert store.counts(mid).measured == store.counts(mid).planned


def test_dependency_gone_for_good_fails_resumably(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    robot = _robot(outage=10**9)
    config = RunnerConfig(pause_poll_s=0.0, pause_timeout_s=0.0)
    assert MissionRunner(store, mid, **fakes(robot), config=config).run() == "failed"  # type: ignore[arg-type]
    assert store.mission(mid).state == "failed"
    robot.outage = 0
    assert MissionRunner(store, mid, **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    assert store.counts(mid).measured == store.counts(mid).planned


def test_cancel_then_resume_loses_and_duplicates_nothing(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    robot = _robot()
    runner: MissionRunner | None = None

    def stop_after_ten(record: object) -> None:
        assert runner is not None
        if len(store.rows(mid)) >= 10:
            runner.cancel()

    runner = MissionRunner(store, mid, **fakes(robot), on_measurement=stop_after_ten)  # type: ignore[arg-type]
    assert runner.run() == "canceled"
    before = store.rows(mid)
    assert len(before) == 10 and store.mission(mid).state == "canceled"
    assert MissionRunner(store, mid, **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    after = store.rows(mid)
    assert after[:10] == before
    ids = [r["point_id"] for r in after]
    assert len(ids) == len(set(ids)) == store.counts(mid).planned


def test_wall_part_behind_an_obstacle_is_skipped_with_its_reason(tmp_path: Path) -> None:
    store = ResultsStore(tmp_path / "results.sqlite")
    # A cabinet 0.2 m in front of the south wall: no base pose can face that part.
    grid = rasterise(ROOM, boxes=[((1.1, 0.2), (1.9, 0.6))])
    plan = plan_room(grid, SPEC, SE2(1.5, 1.2, 0.0))
    assert plan.blocked
    store.create_mission("m", SPEC, plan)
    robot = _robot()
    assert MissionRunner(store, "m", **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    rows = {r["point_id"]: r for r in store.rows("m")}
    assert len(rows) == len(plan.points)
    for pid in plan.blocked:
        assert rows[pid]["status"] == "skipped" and rows[pid]["dose_rate_usv_h"] is None
        assert "no collision-free base pose" in rows[pid]["reason"]
    counts = store.counts("m")
    assert counts.skipped == len(plan.blocked) and counts.measured == len(plan.points) - len(
        plan.blocked
    )
    # The runner never sent the base into the obstacle: every goal is collision-free in the map.
    assert all(footprint_free(grid, pose, 0.05) for pose in robot.navigations)


def _standoff_errors(robot: FakeRobot) -> np.ndarray:
    """|true detector-to-wall distance along its axis − standoff| of every placement."""
    errors = []
    for pose in robot.placed:
        position, axis = pose[:3, 3], pose[:3, 2]
        # Distance along the detector axis to the room's walls (x = 0, 3; y = 0, 2.4).
        hits = []
        for k, bounds in ((0, (0.0, 3.0)), (1, (0.0, 2.4))):
            if abs(axis[k]) > 1e-6:
                for plane in bounds:
                    t = (plane - position[k]) / axis[k]
                    if t > 0:
                        hits.append(t)
        errors.append(abs(min(hits) - SPEC.standoff))
    return np.array(errors)


def test_lidar_lines_keep_the_standoff_despite_a_localisation_error(tmp_path: Path) -> None:
    # The localised pose is 4 cm and 3° off: points planned from the map alone would
    # put the detector into (or far from) the wall; the station's lidar lines correct it.
    error = SE2(0.04, -0.03, np.radians(3.0))
    store, mid = _mission(tmp_path, mission_id="with_lidar")
    robot = _robot(localisation_error=error)
    assert MissionRunner(store, mid, **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    with_lidar = _standoff_errors(robot)
    store2, mid2 = _mission(tmp_path / "b", mission_id="map_only")
    blind = _robot(localisation_error=error)
    config = RunnerConfig(use_lidar=False)
    assert MissionRunner(store2, mid2, **fakes(blind), config=config).run() == "completed"  # type: ignore[arg-type]
    without = _standoff_errors(blind)
    assert np.percentile(with_lidar, 95) < 0.01
    assert np.percentile(without, 95) > 0.02


def test_station_pose_correction_from_wall_lines_fixes_measurement_positions(
    tmp_path: Path,
) -> None:
    error = SE2(0.04, -0.03, np.radians(3.0))
    results = {}
    for correct in (True, False):
        store, mid = _mission(tmp_path / str(correct))
        robot = _robot(localisation_error=error)
        config = RunnerConfig(correct_pose=correct)
        assert MissionRunner(store, mid, **fakes(robot), config=config).run() == "completed"  # type: ignore[arg-type]
        rows = [r for r in store.rows(mid) if r["status"] == "measured"]
        reported = np.array([[r["x"], r["y"], r["z"]] for r in rows])
        true = np.array([pose[:3, 3] for pose in robot.placed])
        results[correct] = np.linalg.norm(reported - true, axis=1)
    # 3° at the arm's lever is centimetres; the wall lines bring it to millimetres.
    assert np.percentile(results[False], 95) > 0.03
    assert np.percentile(results[True], 95) < 0.01


def test_a_failed_stow_backs_the_arm_off_and_stows_before_the_base_drives(
    tmp_path: Path,
) -> None:
    from amber.services.scan_mission.errors import MoveFailed

    store, mid = _mission(tmp_path)
    robot = _robot()
    parts = fakes(robot)
    stowed = parts["arm"].stow  # type: ignore[attr-defined]
    events: list[str] = []
    failures = [True]

    def stow() -> None:
        events.append("stow")
        if failures and failures.pop():
            raise MoveFailed("start configuration is in collision")
        stowed()

    def retreat() -> None:
        events.append("retreat")

    navigate = parts["base"].navigate  # type: ignore[attr-defined]

    def drive(*args: object) -> None:
        events.append("drive")
        navigate(*args)

    parts["arm"].stow = stow  # type: ignore[attr-defined]
    parts["arm"].retreat = retreat  # type: ignore[attr-defined]
    parts["base"].navigate = drive  # type: ignore[attr-defined]
    progress: list[MissionProgress] = []
    assert MissionRunner(store, mid, **parts, on_progress=progress.append).run() == "completed"  # type: ignore[arg-type]
    assert any("stow failed" in p.detail for p in progress)
    assert events[:4] == ["stow", "retreat", "stow", "drive"]
    assert store.counts(mid).measured == store.counts(mid).planned


def test_an_arm_that_cannot_be_stowed_stops_the_mission_before_the_base_drives(
    tmp_path: Path,
) -> None:
    from amber.services.scan_mission.errors import MoveFailed

    store, mid = _mission(tmp_path)
    robot = _robot()
    parts = fakes(robot)

    def stow() -> None:
        raise MoveFailed("start configuration is in collision")

    parts["arm"].stow = stow  # type: ignore[attr-defined]
    assert MissionRunner(store, mid, **parts).run() == "failed"  # type: ignore[arg-type]
    assert robot.navigations == []
    assert "could not be stowed" in store.mission(mid).detail


def test_a_stow_that_ends_in_a_protective_stop_is_backed_off_before_the_base_drives(
    tmp_path: Path,
) -> None:
    """The arm planner confirms a stow by its joints (within 0.01 rad): a stop that halts
    the arm just short of the stow, touching something, would still pass. The stow is
    done only with no stop latched; else the runner unlocks, backs off and stows again."""
    store, mid = _mission(tmp_path)
    robot = _robot()
    parts = fakes(robot)
    safety = FakeSafety(robot, [])
    stowed = parts["arm"].stow  # type: ignore[attr-defined]
    retreated = parts["arm"].retreat  # type: ignore[attr-defined]
    navigate = parts["base"].navigate  # type: ignore[attr-defined]
    events: list[str] = []
    fault = "protective stop at t=9.1 s: ur5_detector_probe touched wall_2"
    stops = [fault]

    def stow() -> None:
        events.append("stow")
        stowed()
        if stops:
            safety.latched = stops.pop()  # "arrived", but a stop fired on the way

    def retreat() -> None:
        events.append("retreat")
        retreated()

    def drive(*args: object) -> None:
        events.append("drive")
        assert safety.latched is None  # never with a stop latched
        navigate(*args)

    parts["arm"].stow = stow  # type: ignore[attr-defined]
    parts["arm"].retreat = retreat  # type: ignore[attr-defined]
    parts["base"].navigate = drive  # type: ignore[attr-defined]
    runner = MissionRunner(store, mid, **parts, safety=safety)  # type: ignore[arg-type]
    assert runner.run() == "completed"
    assert events[:4] == ["stow", "retreat", "stow", "drive"]
    assert safety.unlocks == 1 and runner.protective_stops == [fault]


def test_a_stow_that_always_ends_in_a_protective_stop_fails_the_mission_unmoved(
    tmp_path: Path,
) -> None:
    store, mid = _mission(tmp_path)
    robot = _robot()
    parts = fakes(robot)
    safety = FakeSafety(robot, [])
    stowed = parts["arm"].stow  # type: ignore[attr-defined]

    def stow() -> None:
        stowed()
        safety.latched = "protective stop at t=1.0 s: ur5_detector_probe touched wall_2"

    parts["arm"].stow = stow  # type: ignore[attr-defined]
    runner = MissionRunner(store, mid, **parts, safety=safety)  # type: ignore[arg-type]
    assert runner.run() == "failed"
    assert robot.navigations == []  # the base never drove
    mission = store.mission(mid)
    assert mission.error_code == "arm_not_stowed" and "protective stop" in mission.detail


def test_a_protective_stop_while_the_base_drives_stops_the_mission_there(
    tmp_path: Path,
) -> None:
    """An arm contact during a drive (the arm at rest, stowed): no arm path to back off
    along, and driving on pushes further into what it touched. The base adapter cancels
    the drive; the runner stores the fault and fails the mission with no further drive
    and no arm move (a retreat along the pre-drive path would swing the arm out where
    nobody checked)."""
    from amber.services.scan_mission.errors import MoveFailed

    store, mid = _mission(tmp_path)
    robot = _robot()
    parts = fakes(robot)
    safety = FakeSafety(robot, [])
    navigate = parts["base"].navigate  # type: ignore[attr-defined]
    fault = "protective stop at t=40.0 s: ur5_detector_probe touched wall_2"

    def drive(*args: object) -> None:
        if len(robot.navigations) == 2:  # the third drive touches a wall with the arm
            robot.navigations.append(args[0])  # type: ignore[arg-type]
            safety.latched = fault
            raise MoveFailed(f"move canceled: {fault}", code="protective_stop")
        navigate(*args)

    parts["base"].navigate = drive  # type: ignore[attr-defined]
    progress: list[MissionProgress] = []
    runner = MissionRunner(  # type: ignore[arg-type]
        store, mid, **parts, safety=safety, on_progress=progress.append
    )
    moves_before: list[int] = []
    original_unlock = safety.unlock

    def unlock() -> None:
        moves_before.append(len(robot.moves))
        original_unlock()

    safety.unlock = unlock  # type: ignore[method-assign]
    assert runner.run() == "failed"
    assert len(robot.navigations) == 3  # nothing after the stop
    assert ("retreat", 0) not in robot.moves and moves_before == []
    mission = store.mission(mid)
    assert mission.error_code == "protective_stop" and fault in mission.detail
    assert runner.protective_stops == [fault]
    assert any(p.error_code == "protective_stop" for p in progress)


def test_stale_localisation_pauses_and_retries_the_same_station(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    plan = store.plan(mid)
    robot = _robot(base_failures=["localization_stale"] * 4, stale_after_failure=2.0)
    progress: list[MissionProgress] = []
    config = RunnerConfig(pause_poll_s=0.0)
    runner = MissionRunner(store, mid, **fakes(robot), config=config, on_progress=progress.append)  # type: ignore[arg-type]
    assert runner.run() == "completed"
    # The first station was retried (not its alternatives) until the base accepted it.
    assert robot.navigations[:5] == [plan.stations[0].pose] * 5
    paused = [p for p in progress if p.state == "paused"]
    assert paused and paused[0].error_code == "localization_stale"
    assert "localization_stale" in paused[0].detail
    counts = store.counts(mid)
    assert counts.measured == counts.planned and counts.unreachable == 0
    assert all("localization_stale" not in r["reason"] for r in store.rows(mid))


def test_stale_localisation_for_too_long_fails_resumably_without_unreachable_rows(
    tmp_path: Path,
) -> None:
    store, mid = _mission(tmp_path)
    # Every try costs 2 sim s; the pause gives up after 5 sim s (not after stations).
    robot = _robot(base_failures=["localization_stale"] * 50, stale_after_failure=2.0)
    config = RunnerConfig(pause_poll_s=0.0, pause_timeout_s=5.0)
    assert MissionRunner(store, mid, **fakes(robot), config=config).run() == "failed"  # type: ignore[arg-type]
    mission = store.mission(mid)
    assert mission.state == "failed" and mission.error_code == "localization_stale"
    assert 3 <= len(robot.navigations) <= 5
    assert len(set(robot.navigations)) == 1
    assert store.counts(mid).unreachable == 0 and store.counts(mid).measured == 0
    robot.base_failures.clear()
    assert MissionRunner(store, mid, **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    assert store.counts(mid).measured == store.counts(mid).planned


def test_a_localised_pose_that_jumped_at_a_station_is_waited_out_not_used(
    tmp_path: Path,
) -> None:
    """l_room station 19 was localised 4.95 m off on arrival and its targets were placed
    from that pose. A pose far from the goal the base planner has just reached pauses the
    mission until the localisation agrees again."""
    store, mid = _mission(tmp_path)
    plan = store.plan(mid)
    robot = _robot(localisation_jumps=3)
    progress: list[MissionProgress] = []
    config = RunnerConfig(pause_poll_s=0.0)
    runner = MissionRunner(store, mid, **fakes(robot), config=config, on_progress=progress.append)  # type: ignore[arg-type]
    assert runner.run() == "completed"
    paused = [p for p in progress if p.state == "paused"]
    assert paused and "localisation not trusted" in paused[0].detail
    assert robot.localisation_jumps == 0
    counts = store.counts(mid)
    assert counts.measured == counts.planned
    for row in store.rows(mid):
        planned = plan.points[row["point_id"]].position
        assert np.linalg.norm(np.subtract((row["x"], row["y"], row["z"]), planned)) < 0.01


class LaggingScans(FakeSensors):
    """The newest scan is 0.05 s older than the arrival, taken while the base still
    turned (0.03 rad short of its final heading); the pose history has that pose too."""

    TURN = SE2(0.0, 0.0, 0.03)

    def __init__(self, robot: FakeRobot) -> None:
        super().__init__(robot)
        self.scan_stamps: set[float] = set()

    def latest_scan(self) -> LaserScan | None:
        final = self.robot.pose
        self.robot.pose = final * self.TURN
        try:
            scan = super().latest_scan()
        finally:
            self.robot.pose = final
        assert scan is not None
        self.scan_stamps.add(self.robot.now - 0.05)
        return msgspec.structs.replace(scan, stamp=self.robot.now - 0.05)

    def pose_at(self, stamp: float) -> SE2:
        if stamp in self.scan_stamps:
            return self.robot.pose * self.TURN * self.robot.localisation_error
        return super().pose_at(stamp)


def test_a_scan_older_than_the_arrival_is_placed_by_the_pose_at_its_own_stamp(
    tmp_path: Path,
) -> None:
    """Placed by the arrival pose, a scan from the last moment of the turn gave rotated
    lines, and the station correction followed them (a two_rooms station 15 cm off)."""
    store, mid = _mission(tmp_path)
    plan = store.plan(mid)
    robot = _robot()
    parts = fakes(robot)
    parts["sensors"] = LaggingScans(robot)
    assert MissionRunner(store, mid, **parts).run() == "completed"  # type: ignore[arg-type]
    # The fake base stops exactly at its goal and localises exactly there.
    for stored in store.base_poses(mid):
        goal = min(
            robot.navigations, key=lambda g: math.hypot(g.x - stored["x"], g.y - stored["y"])
        )
        assert math.hypot(goal.x - stored["x"], goal.y - stored["y"]) < 0.005, stored
        assert abs(math.remainder(goal.yaw - stored["yaw"], math.tau)) < 0.003, stored
    for row in store.rows(mid):
        planned = plan.points[row["point_id"]].position
        assert np.linalg.norm(np.subtract((row["x"], row["y"], row["z"]), planned)) < 0.01


class TurningOnAfterArrival(FakeSensors):
    """After each goal the base turns on by 3 steps of 0.03 rad (its stop command late):
    each look at the current pose finds it one step further; an earlier stamp reads the
    pose before that step."""

    def __init__(self, robot: FakeRobot) -> None:
        super().__init__(robot)
        self.steps_left = 0
        self.before = robot.pose
        self.goals_seen = 0

    def pose_at(self, stamp: float) -> SE2:
        if len(self.robot.navigations) != self.goals_seen:
            self.goals_seen = len(self.robot.navigations)
            self.steps_left = 3
        if stamp < self.robot.now - 1e-9:
            return self.before * self.robot.localisation_error
        self.before = self.robot.pose
        if self.steps_left > 0:
            self.steps_left -= 1
            self.robot.pose = self.robot.pose * SE2(0.0, 0.0, 0.03)
        return super().pose_at(stamp)


def test_the_station_pose_is_taken_once_the_base_is_still(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    plan = store.plan(mid)
    robot = _robot()
    parts = fakes(robot)
    parts["sensors"] = TurningOnAfterArrival(robot)
    # A short window: the fake clock stands still while the runner waits (wall-bounded).
    config = RunnerConfig(use_lidar=False, settle_window_s=0.01)
    assert MissionRunner(store, mid, **parts, config=config).run() == "completed"  # type: ignore[arg-type]
    for row in store.rows(mid):
        planned = plan.points[row["point_id"]].position
        assert np.linalg.norm(np.subtract((row["x"], row["y"], row["z"]), planned)) < 0.01


def test_genuine_base_failure_still_tries_alternatives(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    plan = store.plan(mid)
    first = plan.stations[0]
    robot = _robot(base_failures=["goal_unreachable"])
    config = RunnerConfig(pause_poll_s=0.0)
    assert MissionRunner(store, mid, **fakes(robot), config=config).run() == "completed"  # type: ignore[arg-type]
    assert robot.navigations[0] == first.pose and robot.navigations[1] == first.alternatives[0]


def test_arm_planner_unavailable_pauses_but_ik_failure_is_an_honest_failure(
    tmp_path: Path,
) -> None:
    store, mid = _mission(tmp_path)
    progress: list[MissionProgress] = []
    # The first point's move finds the arm planner away, then timing out: a pause, retried.
    robot = _robot(arm_failures=["service_unavailable", "timeout"])
    config = RunnerConfig(pause_poll_s=0.0)
    runner = MissionRunner(store, mid, **fakes(robot), config=config, on_progress=progress.append)  # type: ignore[arg-type]
    assert runner.run() == "completed"
    assert [p.error_code for p in progress if p.state == "paused"][:1] == ["service_unavailable"]
    counts = store.counts(mid)
    assert counts.measured == counts.planned

    # Three ik_failed answers = every attempt at the first point failed honestly: no pause,
    # the point is deferred to the next station or stored unreachable with the reason.
    (tmp_path / "b").mkdir()
    store2, mid2 = _mission(tmp_path / "b")
    progress2: list[MissionProgress] = []
    robot2 = _robot(arm_failures=["ik_failed"] * 3)
    reseed = msgspec.structs.replace(config, reseed_after_ik_failure=True)
    runner2 = MissionRunner(
        store2, mid2, **fakes(robot2), config=reseed, on_progress=progress2.append
    )  # type: ignore[arg-type]
    assert runner2.run() == "completed"
    assert not any(p.state == "paused" for p in progress2)
    assert robot2.moves[:3] == [("rrt_connect", 0), ("rrt_connect", 1), ("rrt_connect", 2)]
    rows = store2.rows(mid2)
    assert len(rows) == len(store2.plan(mid2).points)
    for row in rows:
        if row["status"] != "measured":
            assert row["status"] == "unreachable" and "ik_failed" in row["reason"]
            assert row["dose_rate_usv_h"] is None


def test_base_reparks_against_the_real_wall_when_the_map_is_off(tmp_path: Path) -> None:
    # The map puts the east wall 3 cm beyond the real one (a wall face on a cell's
    # midline rasterises either way): stations facing it would stand 3 cm too close,
    # eating the wrist's clearance of the chassis. The lidar sees the real wall.
    mapped = [(0.0, 0.0), (3.03, 0.0), (3.03, 2.4), (0.0, 2.4)]
    store = ResultsStore(tmp_path / "results.sqlite")
    plan = plan_room(rasterise(mapped), SPEC, SE2(1.5, 1.2, 0.0))
    store.create_mission("m1", SPEC, plan)
    robot = _robot()
    assert MissionRunner(store, "m1", **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    east = [s for s in plan.stations if abs(s.pose.yaw) < 0.4 and s.pose.x > 1.5]
    assert east
    for station in east:
        wall = plan.walls[station.wall_id]
        pose = station.pose
        planned_gap = abs(float(np.dot(np.array([pose.x, pose.y]) - wall.start, wall.normal)))
        expected = planned_gap - (3.0 - pose.x)  # how much too close to the real wall
        assert expected > 0.02  # the map is off by more than the threshold here
        reparked = [
            n
            for n in robot.navigations
            if abs(n.yaw - pose.yaw) < 1e-9
            and abs(n.y - pose.y) < 0.002
            and abs((pose.x - n.x) - expected) < 0.005
        ]
        assert reparked, (pose, expected)
    # stations facing the walls the map has right are not moved
    assert len(robot.navigations) <= len(plan.stations) + len(east) + 1


def test_repark_ignores_lines_that_cannot_be_the_wall() -> None:
    """A short line close in front (the stowed arm, a box by the wall) is not the wall:
    the base must not back off by its distance."""
    from amber.services.scan_mission.runner import wall_gap_error
    from amber.services.scan_mission.scan_points import Wall

    wall = Wall(0, (0.0, 3.0), (4.0, 3.0))  # faces -y; normal into the room is -y
    planned = SE2(2.0, 2.16, np.pi / 2)
    here = SE2(2.0, 2.18, np.pi / 2)  # the base stopped 2 cm closer than planned
    real = Wall(-1, (3.5, 3.0), (0.5, 3.0))
    clutter = Wall(-1, (2.2, 2.4), (1.8, 2.4))  # 0.22 m ahead, 0.4 m long
    close_box = Wall(-1, (3.0, 2.6), (1.0, 2.6))  # 0.42 m ahead, 2 m long
    assert abs(wall_gap_error(wall, planned, [real], here) - 0.02) < 1e-9
    assert abs(wall_gap_error(wall, planned, [clutter, close_box, real], here) - 0.02) < 1e-9
    assert wall_gap_error(wall, planned, [clutter, close_box], here) == 0.0


def test_a_protective_stop_is_recorded_backed_off_and_re_planned(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    progress: list[MissionProgress] = []
    # The first move runs into something the planner did not know: the arm stops.
    robot = _robot(arm_failures=["execution_failed"])
    safety = FakeSafety(robot, ["protective stop at t=3.2 s: ur5_wrist3 touched wall_1"])
    runner = MissionRunner(  # type: ignore[arg-type]
        store, mid, **fakes(robot), safety=safety, on_progress=progress.append
    )
    assert runner.run() == "completed"
    assert safety.unlocks == 1 and runner.protective_stops == [
        "protective stop at t=3.2 s: ur5_wrist3 touched wall_1"
    ]
    assert [p.error_code for p in progress].count("protective_stop") == 1
    # Unlock, back off along the path, then the next attempt (a re-plan) for that point.
    i = robot.moves.index(("retreat", 0))
    assert robot.moves[i - 1] == ("rrt_connect", 0) and robot.moves[i + 1] == ("rrt_connect", 1)
    counts = store.counts(mid)
    assert counts.measured == counts.planned  # the mission went on


def test_a_point_that_stops_the_arm_every_time_is_marked_with_the_fault(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    robot = _robot(arm_failures=["execution_failed"] * 3)
    fault = "protective stop at t=3.2 s: detector_probe touched obstacle_0"
    safety = FakeSafety(robot, [fault] * 3)
    runner = MissionRunner(store, mid, **fakes(robot), safety=safety)  # type: ignore[arg-type]
    assert runner.run() == "completed"
    assert safety.unlocks == 3
    first = store.rows(mid)
    marked = [r for r in first if r["reason"] and fault in r["reason"]]
    assert marked and all(r["status"] == "unreachable" for r in marked)
    assert store.counts(mid).measured == store.counts(mid).planned - len(marked)


def test_no_ik_branch_for_a_pose_skips_the_re_seeded_attempts(tmp_path: Path) -> None:
    # The first RRT-Connect attempt finds no collision-free IK solution at all: the
    # re-seeded attempts (the 2nd and 3rd IK branch) have none to start from and are not
    # asked for; the point's reason says so. A plan that failed for another reason (the
    # RRT budget) is re-seeded as before.
    store, mid = _mission(tmp_path)
    robot = _robot(arm_failures=["ik_failed"])
    assert MissionRunner(store, mid, **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    assert robot.moves[:2] == [("rrt_connect", 0), ("rrt_connect", 0)]  # then the next point
    first = store.plan(mid).stations[0].point_ids[0]
    row = next(r for r in store.rows(mid) if r["point_id"] == first)
    if row["status"] == "unreachable":
        assert "rrt_connect#1: skipped (no collision-free IK branch)" in row["reason"]

    (tmp_path / "b").mkdir()
    store2, mid2 = _mission(tmp_path / "b")
    robot2 = _robot(arm_failures=["plan_failed"])
    assert MissionRunner(store2, mid2, **fakes(robot2)).run() == "completed"  # type: ignore[arg-type]
    assert robot2.moves[:2] == [("rrt_connect", 0), ("rrt_connect", 1)]
    assert store2.counts(mid2).measured == len(store2.plan(mid2).points)
