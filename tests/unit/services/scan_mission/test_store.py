"""Results store: durability, uniqueness, honest rows, resume after a crash (kill -9)."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from amber.common.geometry import SE2
from amber.common.messages.mission import MeasurementRecord, MissionSpec
from amber.services.scan_mission.errors import StoreError, UnknownMission
from amber.services.scan_mission.runner import MissionRunner
from amber.services.scan_mission.stations import plan_room
from amber.services.scan_mission.store import ResultsStore
from amber.services.sim.radiation import PointSource

from .fakes import FakeRobot, fakes
from .synthetic import rasterise

ROOM = [(0.0, 0.0), (3.0, 0.0), (3.0, 2.4), (0.0, 2.4)]
SERVICES_TESTS = Path(__file__).resolve().parents[1]


def _create(store: ResultsStore, mission_id: str, spec: MissionSpec) -> None:
    store.create_mission(mission_id, spec, plan_room(rasterise(ROOM), spec, SE2(1.5, 1.2, 0.0)))


def _record(mission_id: str, point_id: int, **kw: object) -> MeasurementRecord:
    base = {"x": 1.0, "y": 2.0, "z": 0.5, "u": 0.3, "v": 0.5, "wall_id": 0, "stamp": 1.0}
    base.update(kw)
    return MeasurementRecord(mission_id=mission_id, point_id=point_id, **base)  # type: ignore[arg-type]


def test_pragmas_and_plan_round_trip(tmp_path: Path) -> None:
    spec = MissionSpec(spacing=0.3, heights=[0.6, 1.1])
    with ResultsStore(tmp_path / "r.sqlite") as store:
        _create(store, "a", spec)
        plan = store.plan("a")
        assert store.mission("a").spec == spec
        assert store._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert store._db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
    with ResultsStore(tmp_path / "r.sqlite") as store:
        again = store.plan("a")
        assert [p.position for p in again.points] == [p.position for p in plan.points]
        assert [s.point_ids for s in again.stations] == [s.point_ids for s in plan.stations]
        with pytest.raises(StoreError):
            _create(store, "a", spec)
        with pytest.raises(UnknownMission):
            store.mission("nope")


def test_a_point_is_stored_once_and_unreachable_rows_carry_no_value(tmp_path: Path) -> None:
    with ResultsStore(tmp_path / "r.sqlite") as store:
        _create(store, "a", MissionSpec(spacing=0.3, heights=[1.0]))
        first = store.record(_record("a", 0, dose_rate_usv_h=1.5, counts=150, dwell_s=1.0))
        assert first is not None and first.seq == 1
        assert store.record(_record("a", 0, dose_rate_usv_h=9.9, counts=990, dwell_s=1.0)) is None
        assert store.rows("a")[0]["dose_rate_usv_h"] == 1.5
        stored = store.record(_record("a", 1, status="unreachable", reason="IK: no solution"))
        assert stored is not None and stored.seq == 2
        # The schema itself refuses a value on an unreachable row (a copied value).
        with pytest.raises(sqlite3.IntegrityError):
            store._db.execute(
                "INSERT INTO measurements (mission_id, point_id, mission_seq, wall_id, x, y, z, u, v, dose_rate_usv_h,"
                " stamp, status, reason, wall_time) VALUES ('a', 5, 3, 0, 0, 0, 0, 0, 0, 1.5, 0, 'unreachable', 'x', 0)"
            )
    with pytest.raises(ValueError):
        _record("a", 2, status="unreachable", reason="x", dose_rate_usv_h=1.0)


def test_resume_after_kill_9_loses_and_duplicates_nothing(tmp_path: Path) -> None:
    db = tmp_path / "r.sqlite"
    spec = MissionSpec(spacing=0.1, heights=[0.6, 1.1], dwell=1.0)
    with ResultsStore(db) as store:
        _create(store, "crash", spec)
        planned = store.counts("crash").planned
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([str(SERVICES_TESTS), os.environ.get("PYTHONPATH", "")]),
    )
    child = subprocess.Popen(
        [sys.executable, "-m", "scan_mission.crash_child", str(db), "crash"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    reader = sqlite3.connect(db, timeout=30)
    deadline = time.monotonic() + 60
    stored = 0
    try:
        while time.monotonic() < deadline and child.poll() is None:
            stored = reader.execute(
                "SELECT COUNT(*) FROM measurements WHERE mission_id = 'crash'"
            ).fetchone()[0]
            if stored >= 25:
                break
            time.sleep(0.002)  # polling a condition (row count), not waiting for time to pass
        assert child.poll() is None, child.stderr.read().decode() if child.stderr else ""
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.wait(timeout=30)
        reader.close()
    assert child.returncode == -signal.SIGKILL
    with ResultsStore(db) as store:
        assert store._db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        before = store.rows("crash")
        assert stored <= len(before) < planned  # killed mid-mission, nothing committed was lost
        robot = FakeRobot(
            outline=ROOM, sources=[PointSource((3.03, 1.2, 0.9), 5.0)], pose=SE2(1.5, 1.2, 0.0)
        )
        assert MissionRunner(store, "crash", **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
        after = store.rows("crash")
    assert after[: len(before)] == before
    ids = [r["point_id"] for r in after]
    assert sorted(ids) == list(range(planned))
    assert [r["seq"] for r in after] == list(range(1, planned + 1))
    assert all(r["status"] == "measured" for r in after)
