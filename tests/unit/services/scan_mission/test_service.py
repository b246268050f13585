"""MissionService: start/status/cancel/resume/list with fake movers, reports on completion."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from amber.common.geometry import SE2
from amber.common.messages.mission import ListRequest, MissionRef, MissionSpec, StartRequest
from amber.services.scan_mission.errors import MissionBusy, MissionError, UnknownMission
from amber.services.scan_mission.runner import MissionRunner
from amber.services.scan_mission.service import MissionService, ServiceConfig
from amber.services.scan_mission.store import ResultsStore
from amber.services.sim.radiation import PointSource

from .fakes import FakeArm, FakeRobot, fakes
from .synthetic import rasterise

ROOM = [(0.0, 0.0), (3.0, 0.0), (3.0, 2.4), (0.0, 2.4)]
SPEC = MissionSpec(spacing=0.3, heights=[0.6, 1.1], mode="stop")


class GatedArm(FakeArm):
    """Blocks its first move until the test opens the gate."""

    def __init__(self, robot: FakeRobot, gate: threading.Event, entered: threading.Event) -> None:
        super().__init__(robot)
        self.gate, self.entered = gate, entered

    def move_to(
        self, tool_pose: np.ndarray, *, planner: str = "rrt_connect", ik_seed: int = 0
    ) -> None:
        self.entered.set()
        assert self.gate.wait(30.0)
        super().move_to(tool_pose, planner=planner, ik_seed=ik_seed)


def _service(
    tmp_path: Path,
    gate: threading.Event | None = None,
    entered: threading.Event | None = None,
    get_map: object = None,
) -> MissionService:
    robot = FakeRobot(
        outline=ROOM, sources=[PointSource((3.03, 1.2, 0.9), 5.0)], pose=SE2(1.5, 1.2, 0.0)
    )
    grid = rasterise(ROOM)

    def make_runner(store: ResultsStore, mission_id: str) -> MissionRunner:
        parts = fakes(robot)
        if gate is not None and entered is not None:
            parts["arm"] = GatedArm(robot, gate, entered)
        return MissionRunner(store, mission_id, **parts)  # type: ignore[arg-type]

    return MissionService(
        ServiceConfig(results_dir=tmp_path),
        get_map=get_map or (lambda: grid),  # type: ignore[arg-type]
        get_pose=lambda: robot.pose,
        make_runner=make_runner,
    )


def test_start_runs_to_completion_and_writes_the_report(tmp_path: Path) -> None:
    service = _service(tmp_path)
    try:
        started = service.start(StartRequest(spec=SPEC, mission_id="room1"))
        assert started.mission_id == "room1" and started.state == "planning"
        assert service.wait(60)
        status = service.status(MissionRef())
        assert status.state == "completed" and status.fraction == 1.0
        assert status.points.planned > 0
        summary = json.loads((tmp_path / "room1" / "summary.json").read_text())
        assert summary["status"] == "completed" and len(summary["sources"]) == 1
        assert (tmp_path / "room1" / "measurements.csv").is_file()
        with pytest.raises(MissionError):
            service.resume(MissionRef(mission_id="room1"))  # nothing left to do
        with pytest.raises(UnknownMission):
            service.status(MissionRef(mission_id="nope"))
    finally:
        service.shutdown()


def test_busy_cancel_resume_and_list(tmp_path: Path) -> None:
    gate, entered = threading.Event(), threading.Event()
    service = _service(tmp_path, gate, entered)
    try:
        service.start(StartRequest(spec=SPEC, mission_id="a"))
        assert entered.wait(30)
        with pytest.raises(MissionBusy):
            service.start(StartRequest(spec=SPEC, mission_id="b"))
        service.cancel(MissionRef())
        gate.set()
        assert service.wait(60)
        assert service.status(MissionRef(mission_id="a")).state == "canceled"
        done_before = service.status(MissionRef(mission_id="a")).points.done
        assert done_before < service.status(MissionRef(mission_id="a")).points.planned
        with pytest.raises(MissionError):
            service.cancel(MissionRef(mission_id="a"))  # not running
        service.resume(MissionRef(mission_id="a"))
        assert service.wait(60)
        final = service.status(MissionRef(mission_id="a"))
        assert final.state == "completed" and final.points.done == final.points.planned
        listing = service.list(ListRequest())
        assert [m.mission_id for m in listing.missions] == ["a"]
    finally:
        gate.set()
        service.shutdown()


def test_start_answers_at_once_and_plans_in_the_worker(tmp_path: Path) -> None:
    map_gate, map_asked = threading.Event(), threading.Event()
    grid = rasterise(ROOM)

    def slow_map() -> object:
        # Planning that takes longer than any query timeout: start must not wait for it.
        map_asked.set()
        assert map_gate.wait(30)
        return grid

    service = _service(tmp_path, get_map=slow_map)
    try:
        started = service.start(StartRequest(spec=SPEC, mission_id="slow"))
        assert started.state == "planning" and started.mission_id == "slow"
        assert map_asked.wait(30)
        assert service.status(MissionRef()).state == "planning"
        assert service.status(MissionRef(mission_id="slow")).state == "planning"
        assert [m.state for m in service.list(ListRequest()).missions] == ["planning"]
        with pytest.raises(MissionBusy):
            service.start(StartRequest(spec=SPEC, mission_id="other"))
        map_gate.set()
        assert service.wait(60)
        final = service.status(MissionRef(mission_id="slow"))
        assert final.state == "completed" and final.points.done == final.points.planned > 0
    finally:
        map_gate.set()
        service.shutdown()


def test_planning_failure_and_cancel_while_planning_end_the_mission(tmp_path: Path) -> None:
    def no_map() -> object:
        raise MissionError("no map from the localisation", code="dependency_unavailable")

    service = _service(tmp_path, get_map=no_map)
    try:
        service.start(StartRequest(spec=SPEC, mission_id="nomap"))
        assert service.wait(30)
        status = service.status(MissionRef(mission_id="nomap"))
        assert status.state == "failed" and status.error_code == "dependency_unavailable"
        with pytest.raises(MissionError):
            service.resume(MissionRef(mission_id="nomap"))
    finally:
        service.shutdown()

    map_gate = threading.Event()
    grid = rasterise(ROOM)

    def gated_map() -> object:
        assert map_gate.wait(30)
        return grid

    service = _service(tmp_path / "b", get_map=gated_map)
    try:
        service.start(StartRequest(spec=SPEC, mission_id="c"))
        assert service.cancel(MissionRef(mission_id="c")).state == "planning"
        map_gate.set()
        assert service.wait(30)
        assert service.status(MissionRef(mission_id="c")).state == "canceled"
        assert not service.store.has_mission("c")  # nothing was stored or run
    finally:
        map_gate.set()
        service.shutdown()


def test_resume_right_after_cancel_waits_for_the_report_instead_of_failing(
    tmp_path: Path,
) -> None:
    gate, entered = threading.Event(), threading.Event()
    service = _service(tmp_path, gate, entered)
    report_gate, reporting = threading.Event(), threading.Event()
    write_report = service.write_report

    def slow_report(mission_id: str, out_dir: Path | None = None) -> Path:
        reporting.set()
        assert report_gate.wait(30)
        return write_report(mission_id, out_dir)

    service.write_report = slow_report  # type: ignore[method-assign]
    try:
        service.start(StartRequest(spec=SPEC, mission_id="r"))
        assert entered.wait(30)
        service.cancel(MissionRef())
        gate.set()
        assert reporting.wait(30)
        assert service.status(MissionRef(mission_id="r")).state == "canceled"
        threading.Timer(0.5, report_gate.set).start()
        # The mission says canceled: resume must not answer "busy" while the report is written.
        resumed = service.resume(MissionRef(mission_id="r"))
        assert resumed.mission_id == "r"
        assert service.wait(60)
        assert service.status(MissionRef(mission_id="r")).state == "completed"
    finally:
        gate.set()
        report_gate.set()
        service.shutdown()


class FillingArm(FakeArm):
    """Fills the store's "disk" after ``after`` arm moves: SQLite's ``max_page_count``
    set to the database's size, so the next write that needs a page fails with
    SQLITE_FULL, the error a full file system gives."""

    def __init__(self, robot: FakeRobot, store: ResultsStore, after: int) -> None:
        super().__init__(robot)
        self.store, self.after, self.moves = store, after, 0

    def move_to(
        self, tool_pose: np.ndarray, *, planner: str = "rrt_connect", ik_seed: int = 0
    ) -> None:
        self.moves += 1
        if self.moves == self.after:
            pages = self.store._db.execute("PRAGMA page_count").fetchone()[0]
            self.store._db.execute(f"PRAGMA max_page_count = {pages}")
        super().move_to(tool_pose, planner=planner, ik_seed=ik_seed)


def test_a_full_disk_stops_the_mission_naming_the_disk_and_resume_completes_it(
    tmp_path: Path,
) -> None:
    robot = FakeRobot(
        outline=ROOM, sources=[PointSource((3.03, 1.2, 0.9), 5.0)], pose=SE2(1.5, 1.2, 0.0)
    )
    grid = rasterise(ROOM)
    fill = [True]

    def make_runner(store: ResultsStore, mission_id: str) -> MissionRunner:
        parts = fakes(robot)
        if fill[0]:
            parts["arm"] = FillingArm(robot, store, after=4)
        return MissionRunner(store, mission_id, **parts)  # type: ignore[arg-type]

    service = MissionService(
        ServiceConfig(results_dir=tmp_path),
        get_map=lambda: grid,  # type: ignore[arg-type,return-value]
        get_pose=lambda: robot.pose,
        make_runner=make_runner,
    )
    try:
        service.start(StartRequest(spec=SPEC, mission_id="full"))
        assert service.wait(60)
        status = service.status(MissionRef(mission_id="full"))
        assert status.state == "failed" and status.error_code == "disk_full", status
        assert "results disk full" in status.detail and str(tmp_path.resolve()) in status.detail
        assert "free of" in status.detail  # the file system's free space is stated
        assert [m.state for m in service.list(ListRequest()).missions] == ["failed"]
        assert 0 < status.points.done < status.points.planned
        assert not (tmp_path / "full" / "report.html").exists()  # no report on a full disk
        db = service.store._db
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        # space freed: the same mission resumes from its stored points and completes
        db.execute("PRAGMA max_page_count = 1073741823")
        fill[0] = False
        service.resume(MissionRef(mission_id="full"))
        assert service.wait(60)
        final = service.status(MissionRef(mission_id="full"))
        assert final.state == "completed" and final.points.done == final.points.planned
        ids = [int(r["point_id"]) for r in service.store.rows("full")]
        assert len(ids) == len(set(ids)) == final.points.planned  # none lost, none doubled
        assert (tmp_path / "full" / "report.html").is_file()
    finally:
        service.shutdown()


def test_a_stop_does_not_wait_for_a_report_longer_than_its_budget(tmp_path: Path) -> None:
    service = _service(tmp_path)
    service.config.stop_report_wait_s = 0.5
    drawing, release = threading.Event(), threading.Event()

    def stuck_report(mission_id: str, out_dir: Path | None = None) -> Path:
        drawing.set()
        release.wait(60)  # a report that takes long (matplotlib on a busy machine)
        return tmp_path

    service.write_report = stuck_report  # type: ignore[method-assign]
    service.start(StartRequest(spec=SPEC, mission_id="s"))
    assert drawing.wait(60)
    began = time.monotonic()
    service.shutdown(timeout=5.0)
    try:
        assert time.monotonic() - began < 2.0  # the report's 0.5 s, not its minute
    finally:
        release.set()


def test_status_says_reporting_while_the_report_is_drawn_after_the_end_state(
    tmp_path: Path,
) -> None:
    # A client that reads the report (the demo, `amber mission report`) must not race the
    # service's report: the final fit takes minutes on a whole room, and the evaluation
    # block's safety figures exist only in the service.
    service = _service(tmp_path)
    drawing, release = threading.Event(), threading.Event()
    real_report = service.write_report

    def slow_report(mission_id: str, out_dir: Path | None = None) -> Path:
        drawing.set()
        assert release.wait(60)
        return real_report(mission_id, out_dir)

    service.write_report = slow_report  # type: ignore[method-assign]
    try:
        service.start(StartRequest(spec=SPEC, mission_id="r"))
        assert drawing.wait(60)
        status = service.status(MissionRef(mission_id="r"))
        assert status.state == "completed" and status.reporting
        release.set()
        assert service.wait(60)
        status = service.status(MissionRef(mission_id="r"))
        assert status.state == "completed" and not status.reporting
        assert (tmp_path / "r" / "summary.json").is_file()
    finally:
        release.set()
        service.shutdown()


def test_status_says_reporting_from_the_moment_the_end_state_is_published(
    tmp_path: Path,
) -> None:
    """The runner publishes its end state a moment before its thread marks the mission
    ended; a follower that asked then was told "not reporting", wrote its scored report
    and had it overwritten by the service's (a corridor run lost its source scores)."""
    robot = FakeRobot(
        outline=ROOM, sources=[PointSource((3.03, 1.2, 0.9), 5.0)], pose=SE2(1.5, 1.2, 0.0)
    )
    published, release = threading.Event(), threading.Event()
    holder: list[MissionService] = []

    class SlowToReturn(MissionRunner):
        def run(self) -> str:
            state = super().run()
            published.set()  # the end state is out; the thread has not returned yet
            assert release.wait(60)
            return state

    def make_runner(store: ResultsStore, mission_id: str) -> MissionRunner:
        return SlowToReturn(store, mission_id, **fakes(robot), on_progress=holder[0].note_progress)  # type: ignore[arg-type]

    grid = rasterise(ROOM)
    service = MissionService(
        ServiceConfig(results_dir=tmp_path),
        get_map=lambda: grid,  # type: ignore[arg-type]
        get_pose=lambda: robot.pose,
        make_runner=make_runner,
    )
    holder.append(service)
    try:
        service.start(StartRequest(spec=SPEC, mission_id="r"))
        assert published.wait(60)
        status = service.status(MissionRef(mission_id="r"))
        assert status.state == "completed" and status.reporting
        release.set()
        assert service.wait(60)
        assert not service.status(MissionRef(mission_id="r")).reporting
    finally:
        release.set()
        service.shutdown()
