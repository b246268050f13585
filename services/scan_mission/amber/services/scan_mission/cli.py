"""``amber mission start|status|cancel|resume|list|report``: remote control of the mission.

``start`` takes a spec file (TOML/JSON) and/or flags (flags win), sends it to
``scan_mission/srv/start`` and, with ``--wait``, follows ``scan_mission/state`` with a
progress bar until the mission ends. ``report`` works offline on the results store
(re-estimates sources and rewrites the report folder); with ``--world`` it adds an
``evaluation`` block scored against the world's true sources (evaluation only).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from amber.common.errors import AmberError
from amber.common.messages.mission import (
    END_STATES,
    ListRequest,
    MissionListing,
    MissionProgress,
    MissionRef,
    MissionSpec,
    StartRequest,
)
from amber.common.session import SessionOptions, add_session_args
from amber.services.scan_mission.spec import load_spec, spec_from_mapping

REPORT_POLL_S = 1.0
"""Wall s between status queries while the service draws a report."""


SAFETY_KEYS = (
    "arm_contacts",
    "protective_stops",
    "chassis_contacts",
    "min_arm_clearance_m",
    "safety_statuses",
)
"""Evaluation keys from the sim's safety controller that a re-written report keeps."""


def _spec_from_args(args: argparse.Namespace) -> MissionSpec:
    data: dict[str, Any] = {}
    if args.spec:
        data = {k: v for k, v in _as_dict(load_spec(args.spec)).items() if k != "version"}
    if args.walls is not None:
        data["walls"] = "all" if args.walls == ["all"] else [int(w) for w in args.walls]
    if args.goal is not None:
        data["goal"] = list(args.goal)
    for name in (
        "spacing",
        "heights",
        "row_pitch",
        "band",
        "sweep_speed",
        "standoff",
        "overlap",
        "dwell",
        "world",
        "name",
    ):
        value = getattr(args, name, None)
        if value is not None:
            data[name] = list(value) if isinstance(value, (list, tuple)) else value
    if getattr(args, "scan_mode", None) is not None:
        data["mode"] = args.scan_mode
    if getattr(args, "no_followups", False):
        data["followups"] = False
    return spec_from_mapping(data, source="command line")


SCAN_MODES = ("sweep", "stop", "drive")


def add_scan_args(parser: argparse.ArgumentParser, *, mode_flag: bool = True) -> None:
    """The scan-layout flags shared by ``amber mission start`` and ``amber demo``.

    ``--mode`` (alias ``--scan-mode``) is the scan mode. With ``mode_flag=False`` only
    ``--scan-mode`` is added here: the command has Zenoh session flags, and their ``--mode``
    takes the scan modes too (``add_session_args(..., mode_shared=...)``).
    """
    parser.add_argument(
        *(("--mode", "--scan-mode") if mode_flag else ("--scan-mode",)),
        dest="scan_mode",
        choices=SCAN_MODES,
        default=None,
        help="sweep: continuous rows at --sweep-speed (default); stop: stop and measure; drive: the base drives along free wall sections while the arm servoes the detector on the row",
    )
    parser.add_argument(
        "--row-pitch", type=float, default=None, help="largest distance between rows, m (0.10)"
    )
    parser.add_argument(
        "--heights",
        type=float,
        nargs="+",
        default=None,
        help="explicit row heights, m (overrides --row-pitch and --band)",
    )
    parser.add_argument(
        "--band",
        type=float,
        nargs=2,
        metavar=("LOW", "HIGH"),
        default=None,
        help="wall band to survey, m (default: what the arm reaches at the standoff)",
    )
    parser.add_argument(
        "--sweep-speed", type=float, default=None, help="detector speed along a row, m/s"
    )
    parser.add_argument(
        "--no-followups",
        action="store_true",
        help="survey only: no follow-up scans at the candidate sources",
    )


def _as_dict(spec: MissionSpec) -> dict[str, Any]:
    import msgspec

    return dict(msgspec.to_builtins(spec))


def progress_line(progress: MissionProgress, width: int = 30) -> str:
    """One-line progress bar: ``[####----] 40% 120/300 measured 118 unreachable 2 — detail``."""
    filled = round(progress.fraction * width)
    counts = progress.points
    bar = "#" * filled + "-" * (width - filled)
    # Follow-ups run after the survey under indices past the plan's stations; their detail
    # names them, so the station counter is shown for survey stations only.
    surveying = 0 <= progress.station < progress.stations
    station = f" station {progress.station + 1}/{progress.stations}" if surveying else ""
    return (
        f"[{bar}] {progress.fraction * 100:5.1f}% {counts.done}/{counts.planned} "
        f"measured {counts.measured} unreachable {counts.unreachable}{station} {progress.state}: {progress.detail}"
    )


def _follow(session: Any, keys: Any, mission_id: str, timeout: float) -> MissionProgress:
    """Print a progress bar from ``scan_mission/state`` until the mission ends."""
    from amber.common.bus import Latest, call, subscribe

    latest: Latest[MissionProgress] = Latest()
    done = threading.Event()

    def on_state(progress: MissionProgress) -> None:
        if progress.mission_id != mission_id:
            return
        latest(progress)
        if progress.state in END_STATES:
            done.set()

    subscriber = subscribe(session, keys.scan_mission_state, MissionProgress, on_state)
    deadline = time.monotonic() + timeout
    # On a terminal the bar redraws in place; in a log (CI, supervisord, a pipe) one line
    # per station or state change instead, so the log stays readable.
    tty = sys.stderr.isatty()
    last = ""
    last_key: tuple[object, ...] = ()
    try:
        while not done.wait(1.0):
            progress = latest.get()
            if progress is not None:
                line = progress_line(progress)
                if tty and line != last:
                    print("\r" + line[:200].ljust(200), end="", file=sys.stderr, flush=True)
                    last = line
                key = (progress.state, progress.station)
                if not tty and key != last_key:
                    print(line[:200], file=sys.stderr, flush=True)
                    last_key = key
            if time.monotonic() > deadline:
                break
        final = call(
            session,
            keys.scan_mission_srv_status,
            MissionRef(mission_id=mission_id),
            MissionProgress,
        )
        if final.reporting:
            print(f"mission {mission_id} {final.state}: drawing the report", file=sys.stderr)
        # The report (and the evaluation only the service holds) is written after the end
        # state: a reader of it waits until the service has finished drawing it.
        while final.reporting and time.monotonic() < deadline:
            time.sleep(REPORT_POLL_S)
            final = call(
                session,
                keys.scan_mission_srv_status,
                MissionRef(mission_id=mission_id),
                MissionProgress,
            )
        if tty:
            print("\r" + progress_line(final)[:200].ljust(200), file=sys.stderr)
        else:
            print(progress_line(final)[:200], file=sys.stderr)
        return final
    finally:
        del subscriber


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``amber mission``."""
    parser = argparse.ArgumentParser(prog="amber mission", description="Control the scan mission.")
    sub = parser.add_subparsers(dest="command", required=True)
    start = sub.add_parser("start", help="start a mission")
    start.add_argument("--spec", help="mission spec file (.toml or .json)")
    start.add_argument("--walls", nargs="+", help='"all" or wall ids')
    start.add_argument(
        "--goal", nargs=3, type=float, metavar=("X", "Y", "YAW"), help="start station (m, m, rad)"
    )
    start.add_argument("--spacing", type=float)
    add_scan_args(start, mode_flag=False)
    start.add_argument("--standoff", type=float)
    start.add_argument("--overlap", type=float)
    start.add_argument("--dwell", type=float)
    start.add_argument("--world", help="label stored with the mission (not read)")
    start.add_argument("--name")
    start.add_argument("--id", default="", help="mission id (default: generated)")
    for name in ("status", "cancel", "resume"):
        p = sub.add_parser(name, help=f"{name} a mission")
        p.add_argument("mission_id", nargs="?", default="")
    sub.add_parser("list", help="list stored missions")
    report = sub.add_parser("report", help="rewrite a mission's report from the store (offline)")
    report.add_argument("mission_id", nargs="?", default="")
    report.add_argument("--results-dir", default="results")
    report.add_argument("--out", help="report folder (default: RESULTS_DIR/MISSION_ID)")
    report.add_argument(
        "--world", help="score the estimate against this world's sources (evaluation only)"
    )
    report.add_argument(
        "--re-estimate",
        action="store_true",
        help="fit the sources again instead of using the service's stored estimate",
    )
    report.add_argument(
        "--wall-attenuation", type=float, default=None, help="wall μ, 1/m, if known (re-fits)"
    )
    for p in (start, *[sub.choices[n] for n in ("resume",)]):
        p.add_argument("--wait", action="store_true", help="follow progress until the mission ends")
        p.add_argument("--timeout", type=float, default=24 * 3600.0, help="wall s to follow")
    for p in sub.choices.values():
        if p is not report:
            # `amber mission start --mode stop` is the scan mode, `--mode client` the session's.
            add_session_args(p, mode_shared=("scan_mode", SCAN_MODES) if p is start else None)
            p.add_argument("--json", action="store_true", help="print the reply as JSON")
    args = parser.parse_args(list(argv) if argv is not None else None)
    try:
        if args.command == "report":
            return _report(args)
        return _remote(args)
    except AmberError as exc:
        print(f"amber mission {args.command}: {exc.code}: {exc.message}", file=sys.stderr)
        return 1


def _wait_for_service(session: Any, keys: Any, timeout: float = 15.0) -> None:
    """Wait until the mission service's liveliness token is visible.

    A query sent right after the session opens can find no route to the queryable yet
    and end at once with no reply; waiting for the token first avoids that race (seen as
    a spurious "no reply" on the first command of a fresh client).
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for reply in session.liveliness().get(keys.alive("scan_mission"), timeout=1.0):
            if reply.ok is not None:
                return
        time.sleep(0.2)  # poll interval of the liveliness query, not a fixed wait
    raise AmberError("the scan_mission service is not alive", code="service_unavailable")


def _remote(args: argparse.Namespace) -> int:
    import msgspec

    from amber.common.bus import call
    from amber.common.keys import Keys
    from amber.common.session import open_session

    options = SessionOptions.from_args(args)
    keys = Keys(options.robot)
    with open_session(options) as session:
        _wait_for_service(session, keys)
        # A following console is an operator console: a mission service run with
        # --require-operator moves the robot only while one holds its token.
        console = (
            session.liveliness().declare_token(keys.operator_console(uuid.uuid4().hex[:12]))
            if getattr(args, "wait", False)
            else None
        )
        reply: MissionProgress | MissionListing
        if args.command == "start":
            reply = call(
                session,
                keys.scan_mission_srv_start,
                StartRequest(spec=_spec_from_args(args), mission_id=args.id),
                MissionProgress,
                # Accepted at once (state "planning"); the service plans in its worker.
                timeout=30.0,
            )
        elif args.command == "list":
            reply = call(session, keys.scan_mission_srv_list, ListRequest(), MissionListing)
        else:
            key = {
                "status": keys.scan_mission_srv_status,
                "cancel": keys.scan_mission_srv_cancel,
                "resume": keys.scan_mission_srv_resume,
            }[args.command]
            reply = call(
                session, key, MissionRef(mission_id=args.mission_id), MissionProgress, timeout=30.0
            )
        if isinstance(reply, MissionProgress) and getattr(args, "wait", False):
            reply = _follow(session, keys, reply.mission_id, args.timeout)
        if args.json:
            print(json.dumps(msgspec.to_builtins(reply)))
        elif isinstance(reply, MissionListing):
            for m in reply.missions:
                print(
                    f"{m.mission_id}  {m.state:9s}  {m.points.done}/{m.points.planned}  {m.detail}"
                )
        else:
            print(progress_line(reply))
        if console is not None:
            console.undeclare()
        if isinstance(reply, MissionProgress) and getattr(args, "wait", False):
            return 0 if reply.state == "completed" else 1
    return 0


def _report(args: argparse.Namespace) -> int:
    from amber.services.scan_mission.report import evaluate_sources
    from amber.services.scan_mission.service import STORE_NAME
    from amber.services.scan_mission.store import ResultsStore

    store_path = Path(args.results_dir) / STORE_NAME
    if not store_path.is_file():
        raise AmberError(f"no results store at {store_path}", code="unknown_mission")
    from amber.common.params import default_params_path, load_params
    from amber.services.scan_mission.estimate import (
        SOURCE_ESTIMATORS,
        Estimate,
        decode_estimate,
        mission_readings,
    )
    from amber.services.scan_mission.params import ScanMissionParams
    from amber.services.scan_mission.report import drive_standoff_errors, write_report

    # The service's own estimator and parameters (its params file, as the node reads it).
    params_file = default_params_path("scan_mission")
    params = load_params(
        params_file if params_file.is_file() else None,
        ScanMissionParams,
        {"estimator.attenuation_per_m": args.wall_attenuation},
    )
    estimator = SOURCE_ESTIMATORS.create(params.source_estimator, params.estimator)
    with ResultsStore(store_path) as store:
        mission_id = args.mission_id or store.latest_mission()
        if not mission_id:
            raise AmberError("no mission stored", code="unknown_mission")
        plan = store.plan(mission_id)
        saved = store.saved_estimate(mission_id, "final")
        if saved is not None and args.wall_attenuation is None and not args.re_estimate:
            # The service's own estimate of this mission (the fit of a whole room's
            # readings takes minutes: not done twice).
            estimate: Estimate | None = decode_estimate(saved)
        else:
            # Every reading with its measured path (sweeps and follow-ups), as the
            # service fits them.
            readings = mission_readings(store.rows(mission_id), store.readings(mission_id))
            estimate = estimator.estimate(readings, plan.walls) if len(readings.counts) else None
        evaluation = evaluate_sources(estimate, args.world) if args.world else None
        folder = Path(args.out) if args.out else Path(args.results_dir) / mission_id
        # Keep the true-geometry safety figures the service wrote (only the sim had them).
        previous = folder / "summary.json"
        if previous.is_file():
            kept = json.loads(previous.read_text()).get("evaluation") or {}
            safety = {k: kept[k] for k in SAFETY_KEYS if k in kept}
            if safety:
                evaluation = {**(evaluation or {}), **safety}
            driven = kept.get("drive_detector_true")
            if driven and args.world:
                evaluation = {
                    **(evaluation or {}),
                    "drive_detector_true": driven,
                    **drive_standoff_errors(
                        driven, args.world, store.mission(mission_id).spec.standoff
                    ),
                }
        files = write_report(store, mission_id, folder, estimate=estimate, evaluation=evaluation)
    print(files.summary.parent)
    return 0
