"""``amber demo``: start everything, run the demo mission, write results, stop everything.

The stack runs under the same supervisor as ``amber up``, behind a Zenoh router that
this process hosts on a free loopback port (so a demo never collides with a running
``amber up``). When the scan-mission service is installed the demo runs a whole-room
mission and writes the results; otherwise it shows what the running services publish.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from amber.cli import LivelinessView, ensure_map, map_path_for
from amber.common.clock import parse_real_time_factor
from amber.common.errors import AmberError
from amber.common.node import setup_logging
from amber.common.session import SessionOptions, open_session
from amber.cpu_meter import CpuMeter

DEFAULT_RTF = "max"
"""``amber demo``'s real-time factor (a ``--rtf`` value): adaptive, as fast as every
service keeps up (docs/ARCHITECTURE.md, "Time", why)."""


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def build_parser() -> argparse.ArgumentParser:
    """Flags of ``amber demo``."""
    parser = argparse.ArgumentParser(prog="amber demo", description=__doc__)
    parser.add_argument("--world", type=Path, default=Path("worlds/default_room.toml"))
    parser.add_argument(
        "--walls", default="all", help='"all", comma-separated wall ids, or "x,y,yaw"'
    )
    parser.add_argument("--spacing", type=float, default=None, help="scan point spacing, m")
    try:
        from amber.services.scan_mission.cli import add_scan_args
    except ImportError:  # no scan-mission service installed: the demo only observes
        pass
    else:
        add_scan_args(parser)
    parser.add_argument(
        "--map",
        type=Path,
        default=None,
        help="occupancy map (map_server YAML) the localisation and base planner use "
        "(default: maps/<world name>.yaml, explored by SLAM first if missing)",
    )
    parser.add_argument("--out", type=Path, default=Path("results"), help="results directory")
    parser.add_argument(
        "--rtf",
        type=parse_real_time_factor,
        default=DEFAULT_RTF,
        help="sim real-time factor: N, 0 (as fast as possible) or max (adaptive: as fast as "
        "every service keeps up; see docs/ARCHITECTURE.md, Time) (default: %(default)s)",
    )
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--pace-hold",
        choices=("on", "off"),
        default="on",
        help="the sim paces at real time while a planner or the estimator works for the "
        "waiting robot (off: those waits cost rtf times their wall time; for comparison; "
        "docs/ARCHITECTURE.md, Pace holds) (default: %(default)s)",
    )
    parser.add_argument("--log-dir", type=Path, default=Path("logs"))
    parser.add_argument(
        "--observe-s", type=float, default=10.0, help="sim seconds to observe without a mission"
    )
    parser.add_argument("--robot", default="amber")
    return parser


def observe(session: Any, robot: str, sim_seconds: float) -> dict[str, int]:
    """Count what the sim publishes for ``sim_seconds`` of sim time and print a summary."""
    from amber.common.bus import Latest, subscribe_topic
    from amber.common.clock import SimClock
    from amber.common.keys import Keys
    from amber.common.messages import JointState, LaserScan, Odometry, PointCloud, RadiationReading
    from amber.common.topics import published_by

    keys = Keys(robot)
    clock, _clock_sub = SimClock.attach(session, keys)
    streams = {t.short: t for t in published_by("sim") if t.short != "clock"}
    latest: dict[str, Latest[Any]] = {name: Latest() for name in streams}
    subscribers = [
        subscribe_topic(session, robot, topic, latest[name]) for name, topic in streams.items()
    ]
    clock.wait_for(lambda: True, sim_timeout=0.0, wall_timeout=60.0)
    start_sim = clock.now()
    counts0 = {name: latest[name].count for name in streams}
    clock.sleep(sim_seconds, wall_timeout=sim_seconds * 20 + 30)
    elapsed = max(clock.now() - start_sim, 1e-9)
    counts = {name: latest[name].count - counts0[name] for name in streams}
    print(f"sim published over {elapsed:.1f} sim s:")
    for name in streams:
        message = latest[name].get()
        detail = ""
        if isinstance(message, LaserScan):
            finite = [r for r in message.ranges if r != float("inf")]
            detail = f"{len(message.ranges)} beams, min {min(finite, default=0):.2f} m"
        elif isinstance(message, Odometry):
            p = message.pose.pose.position
            detail = f"{message.frame_id} x={p.x:.3f} y={p.y:.3f}"
        elif isinstance(message, RadiationReading):
            detail = f"{message.dose_rate_usv_h:.3f} µSv/h, {message.counts} counts / {message.dwell_s} s"
        elif isinstance(message, PointCloud):
            detail = f"{message.width * message.height} points"
        elif isinstance(message, JointState):
            detail = f"{len(message.name)} joints"
        print(f"  {name:13s} {counts[name] / elapsed:7.1f} Hz  {detail}")
    del subscribers
    return counts


def mission_spec(args: argparse.Namespace, world_name: str) -> Any:
    """The demo's mission spec from its flags (documented defaults otherwise)."""
    from amber.services.scan_mission.spec import spec_from_mapping

    data: dict[str, Any] = {"world": world_name, "name": "demo"}
    walls = args.walls.strip()
    if walls != "all":
        parts = [p for p in walls.replace(" ", ",").split(",") if p]
        if len(parts) == 3 and any("." in p for p in parts):
            data["goal"] = [float(p) for p in parts]
        else:
            data["walls"] = [int(p) for p in parts]
    if args.spacing is not None:
        data["spacing"] = args.spacing
    for name in ("row_pitch", "band", "sweep_speed", "heights"):
        value = getattr(args, name, None)
        if value is not None:
            data[name] = list(value) if isinstance(value, (list, tuple)) else value
    if getattr(args, "scan_mode", None) is not None:
        data["mode"] = args.scan_mode
    if getattr(args, "no_followups", False):
        data["followups"] = False
    return spec_from_mapping(data, source="amber demo flags")


def run_demo_mission(
    session: Any,
    args: argparse.Namespace,
    world_path: Path,
    pids: Callable[[], Mapping[str, int]] | None = None,
) -> int:
    """Start the mission, follow it with a progress bar, then score and print the report.

    With ``pids`` (service name → pid), the services' CPU over the mission is measured
    and written to ``cpu.json`` next to ``summary.json`` (:mod:`amber.cpu_meter`).
    """
    from amber.common.bus import call
    from amber.common.clock import SimClock
    from amber.common.keys import Keys
    from amber.common.messages.mission import MissionProgress, StartRequest
    from amber.services.scan_mission import cli as mission_cli

    world_name = world_path.stem
    keys = Keys(args.robot)
    spec = mission_spec(args, world_name)
    clock, _clock_sub = SimClock.attach(session, keys)
    meter = CpuMeter(pids, clock.now) if pids is not None else None
    if meter is not None:
        clock.wait_for(lambda: True, sim_timeout=0.0, wall_timeout=60.0)
        meter.start()
        ticking = threading.Event()

        def tick() -> None:
            while not ticking.wait(1.0):
                meter.tick()

        threading.Thread(target=tick, name="cpu-meter", daemon=True).start()
    started = call(
        session,
        keys.scan_mission_srv_start,
        StartRequest(spec=spec),
        MissionProgress,
        timeout=180.0,
    )
    # The service accepts at once and plans in its worker (state "planning"); the planned
    # point count is in the progress that follows.
    print(f"mission {started.mission_id}: {started.state}", file=sys.stderr)
    final = mission_cli._follow(session, keys, started.mission_id, timeout=6 * 3600.0)
    cpu: dict[str, Any] = {}
    if meter is not None:
        ticking.set()
        meter.stop()
        cpu = meter.report()
    # Score against the world's true sources (evaluation only: the pipeline never read them).
    mission_cli.main(
        ["report", final.mission_id, "--results-dir", str(args.out), "--world", str(world_path)]
    )
    folder = args.out / final.mission_id
    if cpu:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "cpu.json").write_text(json.dumps(cpu, indent=1))
        per = ", ".join(f"{k} {v:.3f}" for k, v in cpu["cpu_s_per_sim_s"].items())
        print(
            f"  rtf achieved {cpu['real_time_factor_achieved']:.2f}; CPU s per sim s: {per}; "
            f"load {cpu['load_average'][0]:.1f}–{cpu['load_average'][1]:.1f}"
        )
    summary_path = folder / "summary.json"
    if summary_path.is_file():
        summary = json.loads(summary_path.read_text())
        points = summary.get("points", {})
        print(f"results: {folder}/")
        print(
            f"  status {summary.get('status')}: {points.get('measured')} of {points.get('planned')} "
            f"points measured, {points.get('unreachable')} unreachable, "
            f"{len(summary.get('walls', []))} walls, {len(summary.get('sources', []))} sources"
        )
        area = summary.get("area_coverage") or {}
        if area:
            band = area.get("band") or [0.0, 0.0]
            print(
                f"  mode {summary.get('spec', {}).get('mode')}, band {band[0]:.2f}–{band[1]:.2f} m, "
                f"{len(summary.get('heights', []))} rows: area coverage {area.get('overall', 0.0):.3f}, "
                f"{summary.get('sim_duration_s', 0.0):.0f} sim s"
            )
        followups = summary.get("followups") or []
        if followups:
            print(
                f"  {len(followups)} follow-up scans, {summary.get('followup_readings', 0)} readings, "
                f"{summary.get('followup_sim_s', 0.0):.0f} sim s added"
            )
        for source in summary.get("sources", []):
            x, y, z = source["position"]
            print(
                f"  source at ({x:.3f}, {y:.3f}, {z:.3f}) m, {source['dose_rate_1m']:.2f} µSv/h at 1 m"
            )
        evaluation = summary.get("evaluation")
        if evaluation:
            shown = {k: v for k, v in evaluation.items() if k != "drive_detector_true"}
            print(f"  evaluation: {json.dumps(shown)[:600]}")
    return 0 if final.state == "completed" else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; returns 0 on a completed mission (or a healthy observation)."""
    from amber.common.world import load_world
    from amber.processes import LaunchContext, available_processes, launch_pose_file
    from amber.supervisor import Supervisor, SupervisorOptions

    args = build_parser().parse_args(list(argv) if argv is not None else None)
    setup_logging("demo")

    def on_terminate(signum: int, _frame: Any) -> None:
        # Unwind through the finally below so every service is stopped, not orphaned;
        # a second signal (e.g. from a wrapper forwarding it) must not cut that short.
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, on_terminate)
    signal.signal(signal.SIGINT, on_terminate)
    world_path = (
        args.world if args.world.exists() else Path(__file__).resolve().parents[1] / args.world
    )
    world = load_world(world_path)
    specs = available_processes()
    if args.map is not None:
        if not args.map.is_file():
            print(f"amber demo: no map file {args.map}", file=sys.stderr)
            return 2
        map_path = args.map.resolve()
    elif len(specs) > 1:
        map_path = ensure_map(world_path, world.name)
    else:
        map_path = map_path_for(world.name)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    context = LaunchContext(
        world=world,
        world_path=world_path,
        map_path=map_path,
        real_time_factor=args.rtf,
        seed=args.seed,
        extra={
            "results_dir": str(args.out),
            "pose_file": launch_pose_file(args.log_dir),
            "pace_hold": args.pace_hold,
        },
    )
    child = SessionOptions(robot=args.robot, connect=[endpoint])
    with open_session(
        SessionOptions(mode="router", listen=[endpoint], robot=args.robot)
    ) as session:
        view = LivelinessView(session, args.robot)
        supervisor = Supervisor(
            specs,
            context,
            SupervisorOptions(log_dir=args.log_dir, common_args=child.to_args()),
            view.is_alive,
        )
        print(
            f"amber demo: starting {', '.join(s.name for s in specs)} on {world.name} (logs in {args.log_dir}/)",
            file=sys.stderr,
        )
        try:
            deadline = time.monotonic() + 180.0
            supervisor.run(until=lambda: supervisor.all_alive() or time.monotonic() > deadline)
            if not supervisor.all_alive():
                missing = [s.name for s in specs if not view.is_alive(s.name)]
                raise AmberError(
                    f"services not alive after 180 s: {', '.join(missing)}; see {args.log_dir}/",
                    code="startup_failed",
                )
            # Keep supervising (restarts) while the mission runs.
            watcher = threading.Thread(target=supervisor.run, name="supervisor", daemon=True)
            watcher.start()
            if any(s.name == "scan_mission" for s in specs):
                return run_demo_mission(session, args, world_path, supervisor.pids)
            observe(session, args.robot, args.observe_s)
            return 0
        finally:
            supervisor.stop()
