"""``amber map build --world W [--out maps/NAME.yaml]``: explore a world and save its map.

Starts the sim, the mapping service (SLAM + frontier exploration) and the base planner on
the growing SLAM map, under the supervisor on a private Zenoh router; waits until the
explorer reports that no reachable frontier is left; saves the map through
``mapping/srv/save`` (rebuilt from the optimised poses) and stops everything. The robot
drives: nothing is teleported, and nothing but the sim reads the world file. The grid's
origin and alignment follow from the start pose the operator gives (the world's
``robot.start``, as for localisation).
"""

from __future__ import annotations

import argparse
import socket
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from amber.common.errors import AmberError
from amber.common.messages.mapping import MappingState, SaveMapReply, SaveMapRequest

DEFAULT_RTF = 2.0
"""Sim real-time factor of a map build (the SLAM keeps up at this rate on two cores)."""
DEFAULT_TIMEOUT_SIM_S = 1800.0
"""Give up exploring after this many sim seconds."""


@dataclass
class BuildOutcome:
    """What one exploration run produced."""

    state: MappingState
    saved: SaveMapReply | None
    wall_s: float
    sim_s: float


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def explore(
    world_path: Path,
    out: Path,
    *,
    rtf: float = DEFAULT_RTF,
    seed: int = 1,
    log_dir: Path = Path("logs"),
    robot: str = "amber",
    timeout_sim_s: float = DEFAULT_TIMEOUT_SIM_S,
    observer: Callable[[Any, str], Any] | None = None,
    progress: Callable[[MappingState], None] | None = None,
) -> BuildOutcome:
    """Run sim + mapping (exploring) + base planner until exploration ends; save to ``out``.

    ``observer(session, robot)`` is called once the stack is alive, with the router
    session, e.g. for a benchmark to record poses (keep what it returns alive).
    """
    from amber.cli import LivelinessView
    from amber.common.bus import call
    from amber.common.keys import Keys
    from amber.common.session import SessionOptions, open_session
    from amber.common.world import load_world
    from amber.processes import LaunchContext, ProcessSpec, mapping_args, sim_args
    from amber.supervisor import Supervisor, SupervisorOptions

    world = load_world(world_path)
    specs = [
        ProcessSpec("sim", sim_args),
        ProcessSpec("mapping", lambda ctx: [*mapping_args(ctx), "--explore"], needs=("sim",)),
        ProcessSpec("base_planner", lambda _ctx: ["--live-map"], needs=("mapping",)),
    ]
    context = LaunchContext(
        world=world,
        world_path=world_path,
        map_path=out,
        real_time_factor=rtf,
        seed=seed,
    )
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    child = SessionOptions(robot=robot, connect=[endpoint])
    keys = Keys(robot)
    began = time.monotonic()
    with open_session(SessionOptions(mode="router", listen=[endpoint], robot=robot)) as session:
        view = LivelinessView(session, robot)
        supervisor = Supervisor(
            specs,
            context,
            SupervisorOptions(log_dir=log_dir, common_args=child.to_args()),
            view.is_alive,
        )
        try:
            deadline = time.monotonic() + 180.0
            supervisor.run(until=lambda: supervisor.all_alive() or time.monotonic() > deadline)
            if not supervisor.all_alive():
                missing = [s.name for s in specs if not view.is_alive(s.name)]
                raise AmberError(
                    f"services not alive after 180 s: {', '.join(missing)}; see {log_dir}/",
                    code="startup_failed",
                )
            keep = observer(session, robot) if observer is not None else None
            state = MappingState()
            next_print = 0.0
            while True:
                supervisor.run(until=lambda: True)  # one supervision pass (restarts)
                state = call(session, keys.mapping_srv_state, None, MappingState, timeout=10.0)
                if progress is not None and time.monotonic() >= next_print:
                    progress(state)
                    next_print = time.monotonic() + 10.0
                if state.exploration in ("done", "failed"):
                    break
                if state.stamp > timeout_sim_s:
                    state.detail = f"exploration not finished after {timeout_sim_s:.0f} sim s"
                    break
                time.sleep(0.5)
            saved = None
            if state.exploration == "done":
                saved = call(
                    session,
                    keys.mapping_srv_save,
                    SaveMapRequest(path=str(out.resolve())),
                    SaveMapReply,
                    timeout=120.0,
                )
            del keep
            return BuildOutcome(state, saved, time.monotonic() - began, state.stamp)
        finally:
            supervisor.stop()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ok, 1 exploration failed, 2 bad input)."""
    from amber.common.world import load_world

    parser = argparse.ArgumentParser(prog="amber map", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    build = sub.add_parser("build", help="explore a world in the sim and save its map")
    build.add_argument("--world", required=True, type=Path, help="world file (worlds/*.toml)")
    build.add_argument(
        "--out", type=Path, help="output YAML (default maps/<world name>.yaml); image beside it"
    )
    build.add_argument("--rtf", type=float, default=DEFAULT_RTF, help="sim real-time factor")
    build.add_argument("--seed", type=int, default=1, help="sim noise seed")
    build.add_argument("--log-dir", type=Path, default=Path("logs"), help="per-service logs")
    build.add_argument(
        "--timeout-sim", type=float, default=DEFAULT_TIMEOUT_SIM_S, help="sim s before giving up"
    )
    args = parser.parse_args(list(argv) if argv is not None else None)
    try:
        world = load_world(args.world)
        out = args.out or Path("maps") / f"{world.name}.yaml"

        def progress(state: MappingState) -> None:
            print(
                f"  sim {state.stamp:6.0f} s: {state.exploration}, {state.keyframes} keyframes, "
                f"{state.loop_closures} loop closures, {state.explored_area_m2:.1f} m² free, "
                f"goals {state.goals_reached} ok / {state.goals_failed} failed",
                file=sys.stderr,
            )

        outcome = explore(
            args.world,
            out,
            rtf=args.rtf,
            seed=args.seed,
            log_dir=args.log_dir,
            timeout_sim_s=args.timeout_sim,
            progress=progress,
        )
    except AmberError as exc:
        print(f"amber map build: {exc.code}: {exc.message}", file=sys.stderr)
        return 2
    s = outcome.state
    if outcome.saved is None:
        print(f"amber map build: exploration {s.exploration}: {s.detail}", file=sys.stderr)
        return 1
    m = outcome.saved
    print(
        f"{out}: {m.width}x{m.height} cells at {m.resolution} m, explored {s.explored_area_m2:.1f} m² "
        f"in {s.exploration_sim_s:.0f} sim s ({outcome.wall_s:.0f} s wall), {m.keyframes} keyframes, "
        f"{m.loop_closures} loop closures, {s.goals_reached} goals; image {Path(m.image_path).name}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
