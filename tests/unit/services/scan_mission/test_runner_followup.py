"""Follow-up scans run by the mission runner (fake movers): after the survey the
estimator's candidate gets a fine grid at two standoffs, every follow-up reading is
stored tagged with its follow-up and its measured path, its time is booked apart, and a
mission canceled during the follow-ups resumes them without losing or repeating one."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from amber.common.geometry import SE2
from amber.common.messages.mission import MeasurementRecord, MissionSpec
from amber.services.scan_mission.estimate import PoissonMLEstimator, mission_readings
from amber.services.scan_mission.followup import FollowupConfig
from amber.services.scan_mission.runner import MissionRunner, RunnerConfig
from amber.services.scan_mission.stations import plan_room
from amber.services.scan_mission.store import ResultsStore
from amber.services.sim.radiation import PointSource

from .fakes import FakeRobot, fakes
from .synthetic import rasterise

ROOM = [(0.0, 0.0), (3.0, 0.0), (3.0, 2.4), (0.0, 2.4)]
SPEC = MissionSpec(walls=[1], spacing=0.1, band=[0.7, 1.1], standoff=0.12, sweep_speed=0.35)
SOURCE = (3.02, 1.23, 0.93)


def _mission(tmp_path: Path) -> tuple[ResultsStore, str]:
    store = ResultsStore(tmp_path / "results.sqlite")
    plan = plan_room(rasterise(ROOM), SPEC, SE2(1.5, 1.2, 0.0))
    store.create_mission("f1", SPEC, plan)
    return store, "f1"


def _robot() -> FakeRobot:
    return FakeRobot(outline=ROOM, sources=[PointSource(SOURCE, 4.0)], pose=SE2(1.5, 1.2, 0.0))


def _runner(store: ResultsStore, mid: str, robot: FakeRobot, **kwargs: object) -> MissionRunner:
    config = RunnerConfig(followup=FollowupConfig(rounds=1))
    return MissionRunner(
        store,
        mid,
        config=config,
        estimator=PoissonMLEstimator(),
        **fakes(robot),  # type: ignore[arg-type]
        **kwargs,  # type: ignore[arg-type]
    )


@dataclass
class Completed:
    store: ResultsStore
    mid: str
    published: list[MeasurementRecord]


@pytest.fixture(scope="module")
def completed(tmp_path_factory: pytest.TempPathFactory) -> Completed:
    """One mission with follow-ups run to completion (shared: the estimates are slow)."""
    store, mid = _mission(tmp_path_factory.mktemp("completed"))
    published: list[MeasurementRecord] = []
    assert _runner(store, mid, _robot(), on_measurement=published.append).run() == "completed"
    return Completed(store, mid, published)


def test_followups_run_at_the_candidate_and_are_stored(completed: Completed) -> None:
    store, mid, published = completed.store, completed.mid, completed.published
    followups = store.followups(mid)
    assert len(followups) == 1
    f = followups[0]
    assert f["state"] == "done" and f["wall_id"] == 1 and f["readings"] > 20
    # The candidate the survey gave lies at the source (u along wall 1 from (3, 0)).
    assert abs(f["u"] - SOURCE[1]) < 0.05 and abs(f["z"] - SOURCE[2]) < 0.05
    wall = next(w for w in store.plan(mid).walls if w.wall_id == 1)
    readings = store.readings(mid)
    tagged = [r for r in readings if r["followup"] == f["followup"]]
    survey = [r for r in readings if r["followup"] is None]
    assert survey and len(tagged) == f["readings"]
    distances = []
    for r in tagged:
        start = np.array([r["x0"], r["y0"], r["z0"]])
        end = np.array([r["x1"], r["y1"], r["z1"]])
        mid_point = 0.5 * (start + end)
        distances.append(wall.distance(mid_point))
        # Around the candidate: within the grid's half width (plus a U-turn's radius).
        assert abs(wall.along(mid_point[:2]) - f["u"]) <= 0.08 + 0.03
        assert abs(mid_point[2] - f["z"]) <= 0.08 + 0.03
        # At the follow-up's sweep speed: ≤ 1 cm per 0.1 s reading.
        assert np.linalg.norm(end - start) <= 0.1 * 0.1 + 0.002
    # Both standoffs were swept (and the move from one to the other).
    assert min(distances) < 0.085 and max(distances) > 0.245
    # Published live, tagged as follow-up, never with a plan's point id.
    live = [m for m in published if m.kind == "followup"]
    assert len(live) == len(tagged)
    assert {m.point_id for m in live}.isdisjoint(p.point_id for p in store.plan(mid).points)
    # Their sim time is booked apart from the survey's.
    budget = store.time_budget(mid)
    followup_s = sum(v for k, v in budget.items() if k.startswith("followup_"))
    assert followup_s > 0 and abs(followup_s - f["sim_s"]) < 1.0
    # The estimator fits survey and follow-up readings together.
    assert len(mission_readings(store.rows(mid), readings)) == len(readings)


def test_followups_improve_the_estimate(completed: Completed) -> None:
    store, mid = completed.store, completed.mid
    readings = store.readings(mid)
    walls = store.plan(mid).walls
    estimator = PoissonMLEstimator()
    survey = mission_readings([], [r for r in readings if r["followup"] is None])
    before = estimator.estimate(survey, walls).sources
    after = estimator.estimate(mission_readings([], readings), walls).sources
    assert len(before) == len(after) == 1
    assert after[0].position_uncertainty < before[0].position_uncertainty
    assert after[0].strength_rel_sigma < before[0].strength_rel_sigma


def test_a_mission_canceled_in_its_followups_resumes_them(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    robot = _robot()
    holder: list[MissionRunner] = []

    def cancel_on_followup(record: MeasurementRecord) -> None:
        if record.kind == "followup":
            holder[0].cancel()

    runner = _runner(store, mid, robot, on_measurement=cancel_on_followup)
    holder.append(runner)
    assert runner.run() == "canceled"
    first = store.followups(mid)
    assert len(first) == 1 and first[0]["state"] == "planned" and first[0]["readings"] > 0
    kept = {r["seq"] for r in store.readings(mid)}
    assert _runner(store, mid, robot).run() == "completed"
    again = store.followups(mid)
    assert len(again) == 1 and again[0]["state"] == "done"
    assert again[0]["readings"] > first[0]["readings"]
    # Nothing stored before the cancel is lost; no reading is stored twice.
    after = store.readings(mid)
    assert kept <= {r["seq"] for r in after}
    stamps = [(r["stamp"], r["followup"]) for r in after]
    assert len(stamps) == len(set(stamps))


def test_no_estimator_no_followups(tmp_path: Path) -> None:
    store, mid = _mission(tmp_path)
    runner = MissionRunner(store, mid, **fakes(_robot()))  # type: ignore[arg-type]
    assert runner.run() == "completed"
    assert store.followups(mid) == []
    assert all(r["followup"] is None for r in store.readings(mid))
