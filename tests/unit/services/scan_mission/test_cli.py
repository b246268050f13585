"""``amber mission``: offline report from the store, spec from file and flags, progress bar."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from amber.common.errors import ConfigError
from amber.common.geometry import SE2
from amber.common.messages.mission import MissionProgress, MissionSpec, PointCounts
from amber.services.scan_mission import cli
from amber.services.scan_mission.runner import MissionRunner
from amber.services.scan_mission.service import STORE_NAME
from amber.services.scan_mission.stations import plan_room
from amber.services.scan_mission.store import ResultsStore
from amber.services.sim.radiation import PointSource

from .fakes import FakeRobot, fakes
from .synthetic import rasterise

ROOM = [(0.0, 0.0), (3.0, 0.0), (3.0, 2.4), (0.0, 2.4)]


def test_report_command_rewrites_the_report_from_the_store(tmp_path: Path) -> None:
    spec = MissionSpec(spacing=0.3, heights=[0.7])
    with ResultsStore(tmp_path / STORE_NAME) as store:
        store.create_mission("offline", spec, plan_room(rasterise(ROOM), spec, SE2(1.5, 1.2, 0.0)))
        robot = FakeRobot(
            outline=ROOM, sources=[PointSource((3.03, 1.2, 0.7), 5.0)], pose=SE2(1.5, 1.2, 0.0)
        )
        assert MissionRunner(store, "offline", **fakes(robot)).run() == "completed"  # type: ignore[arg-type]
    assert cli.main(["report", "--results-dir", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "offline" / "summary.json").read_text())
    assert (
        summary["mission_id"] == "offline"
        and summary["points"]["measured"] == summary["points"]["planned"]
    )
    assert cli.main(["report", "--results-dir", str(tmp_path / "nothing")]) == 1


def test_spec_from_file_and_flags(tmp_path: Path) -> None:
    spec_file = tmp_path / "spec.toml"
    spec_file.write_text("walls = [0, 2]\nspacing = 0.05\nheights = [0.4, 0.8]\n")
    args = argparse.Namespace(
        spec=str(spec_file),
        walls=None,
        goal=None,
        spacing=None,
        heights=None,
        standoff=0.06,
        overlap=None,
        dwell=2.0,
        world=None,
        name=None,
    )
    spec = cli._spec_from_args(args)
    assert (
        spec.walls == [0, 2]
        and spec.spacing == 0.05
        and spec.standoff == 0.06
        and spec.dwell == 2.0
    )
    args.walls = ["all"]
    assert cli._spec_from_args(args).walls == "all"
    args.heights = [1.0, 0.5]
    with pytest.raises(ConfigError):
        cli._spec_from_args(args)


def test_progress_line() -> None:
    progress = MissionProgress(
        mission_id="m",
        state="running",
        station=2,
        stations=10,
        points=PointCounts(planned=100, measured=40, unreachable=2),
        fraction=0.42,
        detail="scanning",
    )
    line = cli.progress_line(progress, width=10)
    assert (
        line.startswith("[####------]")
        and "42/100" in line
        and "station 3/10" in line
        and "unreachable 2" in line
    )


def test_progress_line_omits_the_station_counter_during_follow_ups() -> None:
    progress = MissionProgress(
        mission_id="m",
        state="running",
        station=11,
        stations=10,
        points=PointCounts(planned=100, measured=98, unreachable=2),
        fraction=1.0,
        detail="follow-up 2 (wall 1): driving",
    )
    line = cli.progress_line(progress, width=10)
    assert "station" not in line.split("running:")[0] and "follow-up 2" in line


@pytest.mark.parametrize(
    ("argv", "scan_mode", "session_mode"),
    [
        (["--mode", "stop"], "stop", None),
        (["--scan-mode", "stop"], "stop", None),
        (["--mode", "client"], None, "client"),
        (["--mode", "client", "--mode", "sweep"], "sweep", "client"),
        ([], None, None),
    ],
)
def test_mission_start_mode_is_the_scan_mode_or_the_session_mode(
    monkeypatch: pytest.MonkeyPatch,
    argv: list[str],
    scan_mode: str | None,
    session_mode: str | None,
) -> None:
    seen: list[argparse.Namespace] = []
    monkeypatch.setattr(cli, "_remote", lambda args: seen.append(args) or 0)
    assert cli.main(["start", *argv]) == 0
    (args,) = seen
    assert (args.scan_mode, args.mode) == (scan_mode, session_mode)
    assert cli._spec_from_args(args).mode == (scan_mode or "sweep")


def test_mission_start_rejects_an_unknown_mode(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli.main(["start", "--mode", "zigzag"])
    assert "invalid choice" in capsys.readouterr().err
