"""The ``amber`` command line.

Sub-commands: ``demo``, ``up``, ``service NAME``, ``mission ...``, ``map build``,
``status``, ``bench NAME``, ``router``, ``record``, ``view``, ``console``, ``params NAME``.
Heavy imports happen inside each command so ``amber --help`` is instant.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from amber.common.errors import AmberError
from amber.common.session import SessionOptions, add_session_args

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_WORLD = Path("worlds/default_room.toml")
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


def _resolve(path: Path) -> Path:
    """A path relative to the working directory, else to the project checkout."""
    if path.exists() or path.is_absolute():
        return path
    candidate = ROOT / path
    return candidate if candidate.exists() else path


def map_path_for(world_name: str) -> Path:
    """Where the map of a world lives: ``maps/<world name>.yaml``."""
    return _resolve(Path("maps")) / f"{world_name}.yaml"


def ensure_map(world_path: Path, world_name: str) -> Path:
    """The world's map, built first from simulated lidar if it does not exist yet."""
    map_path = map_path_for(world_name)
    if map_path.exists():
        return map_path
    try:
        map_cli = importlib.import_module("amber.mapbuild.cli")
    except ModuleNotFoundError:
        return map_path
    print(f"no map for {world_name} yet: exploring it to build {map_path} (SLAM)", file=sys.stderr)
    map_path.parent.mkdir(parents=True, exist_ok=True)
    code = map_cli.main(["build", "--world", str(world_path), "--out", str(map_path)])
    if code != 0:
        raise AmberError(
            f"map build for {world_path} failed (exit {code})", code="map_build_failed"
        )
    return map_path


def cmd_service(argv: list[str]) -> int:
    """``amber service NAME [args]``: run one service in the foreground."""
    from amber.common.launcher import run_service

    return run_service(argv)


def cmd_bench(argv: list[str]) -> int:
    """``amber bench NAME [--json]``."""
    if not argv or argv[0] in ("-h", "--help"):
        names = sorted(
            p.stem
            for p in (Path(__file__).parent / "bench").glob("*.py")
            if not p.stem.startswith("_")
        )
        print("usage: amber bench NAME [--json]\nbenchmarks: " + ", ".join(names))
        return 0 if argv else 2
    try:
        module = importlib.import_module(f"amber.bench.{argv[0]}")
    except ModuleNotFoundError:
        print(f"amber: unknown benchmark {argv[0]!r}", file=sys.stderr)
        return 2
    return int(module.main(argv[1:]))


def cmd_map(argv: list[str]) -> int:
    """``amber map build --world W --out maps/NAME.yaml``."""
    module = importlib.import_module("amber.mapbuild.cli")
    return int(module.main(argv))


def cmd_mission(argv: list[str]) -> int:
    """``amber mission start|status|cancel|resume|list|report``."""
    module = importlib.import_module("amber.services.scan_mission.cli")
    return int(module.main(argv))


def _wait_for_signal() -> threading.Event:
    stop = threading.Event()

    def on_signal(_signum: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return stop


def read_credentials(path: Path) -> dict[str, str]:
    """A Zenoh user/password dictionary file: one ``user:password`` a line.

    Blank lines and lines starting with ``#`` are skipped.

    Raises:
        AmberError: if the file is missing or a line has no ``:``.
    """
    if not path.is_file():
        raise AmberError(f"credentials file not found: {path}", code="invalid_config")
    credentials: dict[str, str] = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise AmberError(f"{path}:{number}: expected user:password", code="invalid_config")
        credentials[user] = password
    return credentials


def dictionary_file_of(options: SessionOptions) -> Path | None:
    """The user/password dictionary of a router config, resolved against the config's folder.

    Zenoh resolves a relative ``dictionary_file`` against the working directory; AMBER's
    configs name it relative to the config file so they work from any directory.
    """
    if options.config is None:
        return None
    import zenoh

    try:
        raw = zenoh.Config.from_file(str(options.config)).get_json(
            "transport/auth/usrpwd/dictionary_file"
        )
    except Exception:
        return None  # build_config reports an invalid file with its own message
    name = json.loads(raw) if raw else None
    if not name:
        return None
    path = Path(name)
    return path if path.is_absolute() else (options.config.parent / path).resolve()


class _RouterSession:
    """Context manager: a router session whose dictionary file path is resolved."""

    def __init__(self, options: SessionOptions) -> None:
        self.options = options
        self.session: Any = None

    def __enter__(self) -> Any:
        import zenoh

        from amber.common.errors import ConfigError
        from amber.common.session import build_config

        config = build_config(self.options)
        dictionary = dictionary_file_of(self.options)
        if dictionary is not None:
            if not dictionary.is_file():
                raise ConfigError(f"credentials dictionary not found: {dictionary}")
            config.insert_json5(
                "transport/auth/usrpwd/dictionary_file", json.dumps(str(dictionary))
            )
        try:
            self.session = zenoh.open(config)
        except Exception as exc:
            raise ConfigError(f"cannot open Zenoh router session: {exc}") from exc
        return self.session

    def __exit__(self, *exc: object) -> None:
        self.session.close()


def open_router_session(options: SessionOptions) -> _RouterSession:
    """Open a router session (``with open_router_session(options) as session:``)."""
    return _RouterSession(options)


def cmd_router(argv: list[str]) -> int:
    """``amber router``: a Zenoh router (Python session in ``mode: router``)."""
    from amber.common.node import setup_logging, wait_for_stop

    parser = argparse.ArgumentParser(prog="amber router", description="Run a Zenoh router.")
    add_session_args(parser)
    args = parser.parse_args(argv)
    setup_logging("router")
    options = SessionOptions.from_args(args)
    if options.mode is None:
        options.mode = "router"
    if not options.listen and options.config is None:
        options.listen = [DEFAULT_ROUTER]
    stop = _wait_for_signal()
    with open_router_session(options):
        logging.getLogger("amber.router").info(
            "router listening on %s%s",
            ", ".join(options.listen) or "(config)",
            f" with config {options.config}" if options.config else "",
        )
        wait_for_stop(stop)
    return 0


class LivelinessView:
    """Which services of a robot are alive, from a liveliness subscriber with history."""

    def __init__(self, session: Any, robot: str) -> None:
        import zenoh

        self._alive: set[str] = set()
        self._lock = threading.Lock()
        self._robot = robot

        def on_token(sample: Any) -> None:
            parts = str(sample.key_expr).split("/")
            if len(parts) != 3:
                return
            with self._lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    self._alive.add(parts[1])
                else:
                    self._alive.discard(parts[1])

        self._subscriber = session.liveliness().declare_subscriber(
            f"{robot}/*/alive", on_token, history=True
        )

    def is_alive(self, service: str) -> bool:
        """True if ``service``'s token is present."""
        with self._lock:
            return service in self._alive

    def alive(self) -> set[str]:
        """Every service whose token is present."""
        with self._lock:
            return set(self._alive)


def add_stack_args(parser: argparse.ArgumentParser) -> None:
    """Flags shared by ``amber up`` and ``amber demo``."""
    parser.add_argument(
        "--world", type=Path, default=DEFAULT_WORLD, help="world file (default %(default)s)"
    )
    parser.add_argument(
        "--rtf", type=float, default=1.0, help="sim real-time factor; 0 = as fast as possible"
    )
    parser.add_argument("--seed", type=int, default=1, help="sim random seed")
    parser.add_argument("--log-dir", type=Path, default=Path("logs"), help="per-service logs")
    parser.add_argument("--only", help="comma-separated subset of services to start")
    add_session_args(parser)


def _config_listen(options: SessionOptions) -> list[str]:
    """The listen endpoints named in ``options.config`` (empty if none)."""
    import zenoh

    if options.config is None:
        return []
    raw = zenoh.Config.from_file(str(options.config)).get_json("listen/endpoints")
    value = json.loads(raw) if raw else []
    return [str(e) for e in value] if isinstance(value, list) else []


def open_stack(args: argparse.Namespace) -> tuple[Any, Any, Any]:
    """Build the launch context, router session options and process list for ``up``/``demo``.

    With ``args.secure`` (a folder holding ``router.json5`` and its credentials dictionary),
    this process is the secure router and every service is started as a client with its
    own user name (``--user <service>``) and password (``AMBER_PASSWORD`` in its
    environment, read from the dictionary).
    """
    from amber.common.world import load_world
    from amber.processes import (
        LaunchContext,
        available_processes,
        launch_pose_file,
        launch_sim_state_file,
    )

    world_path = _resolve(args.world)
    world = load_world(world_path)
    specs = available_processes()
    if args.only:
        wanted = {name.strip() for name in args.only.split(",") if name.strip()}
        unknown = wanted - {spec.name for spec in specs}
        if unknown:
            raise AmberError(
                f"--only names unknown or unavailable services: {', '.join(sorted(unknown))}",
                code="invalid_config",
            )
        specs = [spec for spec in specs if spec.name in wanted]
    map_path = map_path_for(world.name)
    if any(spec.name != "sim" for spec in specs):
        map_path = ensure_map(world_path, world.name)
    context = LaunchContext(
        world=world,
        world_path=world_path,
        map_path=map_path,
        real_time_factor=args.rtf,
        seed=args.seed,
        extra={
            "pose_file": launch_pose_file(args.log_dir),
            "sim_state_file": launch_sim_state_file(args.log_dir),
        },
    )
    options = SessionOptions.from_args(args)
    secure_dir: Path | None = getattr(args, "secure", None)
    if secure_dir is not None:
        if options.connect:
            raise AmberError(
                "--secure makes this process the router: do not combine it with --connect",
                code="invalid_config",
            )
        options.config = options.config or _resolve(secure_dir) / "router.json5"
        options.mode = "router"
    if options.connect:
        child_connect = options.connect
    else:
        options.mode = options.mode or "router"
        options.listen = options.listen or ([] if _config_listen(options) else [DEFAULT_ROUTER])
        child_connect = [
            endpoint.replace("0.0.0.0", "127.0.0.1")
            for endpoint in (options.listen or _config_listen(options))
        ]
    child = SessionOptions(
        robot=options.robot, connect=child_connect, user=options.user, password=options.password
    )
    if secure_dir is not None:
        # Every service is a client of this router (the ACL polices only routed traffic).
        child.mode = "client"
    common_args = child.to_args()
    service_args: dict[str, list[str]] = {}
    service_env: dict[str, dict[str, str]] = {}
    if secure_dir is not None:
        dictionary = dictionary_file_of(options)
        if dictionary is None:
            raise AmberError(
                f"{options.config} names no transport/auth/usrpwd/dictionary_file",
                code="invalid_config",
            )
        credentials = read_credentials(dictionary)
        for spec in specs:
            if spec.name not in credentials:
                raise AmberError(
                    f"{dictionary} has no password for service user {spec.name!r}",
                    code="invalid_config",
                )
            service_args[spec.name] = ["--user", spec.name]
            service_env[spec.name] = {"AMBER_PASSWORD": credentials[spec.name]}
    return context, options, (specs, common_args, service_args, service_env)


def cmd_up(argv: list[str]) -> int:
    """``amber up``: every available service under supervision, in the foreground."""
    from amber.common.node import setup_logging
    from amber.common.session import open_session
    from amber.supervisor import Supervisor, SupervisorOptions

    parser = argparse.ArgumentParser(
        prog="amber up", description="Run all services under supervision."
    )
    add_stack_args(parser)
    parser.add_argument(
        "--secure",
        type=Path,
        metavar="DIR",
        help="run the secure deployment: DIR/router.json5 (auth + ACL) for this router, "
        "each service a client with its own user (e.g. deploy/secure)",
    )
    args = parser.parse_args(argv)
    setup_logging("up")
    context, options, (specs, common_args, service_args, service_env) = open_stack(args)
    stop = _wait_for_signal()
    session_cm = open_router_session(options) if options.mode == "router" else open_session(options)
    with session_cm as session:
        view = LivelinessView(session, options.robot)
        supervisor = Supervisor(
            specs,
            context,
            SupervisorOptions(
                log_dir=args.log_dir,
                common_args=common_args,
                service_args=service_args,
                service_env=service_env,
            ),
            view.is_alive,
        )
        names = ", ".join(spec.name for spec in specs)
        print(
            f"amber up: {names} on {context.world.name}; logs in {args.log_dir}/; Ctrl-C stops",
            file=sys.stderr,
        )
        try:
            supervisor.run(until=stop.is_set)
        finally:
            supervisor.stop()
    return 0


def cmd_status(argv: list[str]) -> int:
    """``amber status``: services alive, rates, last errors."""
    from amber.common.bus import subscribe
    from amber.common.keys import SERVICES, Keys
    from amber.common.messages.core import Status
    from amber.common.session import open_session

    parser = argparse.ArgumentParser(prog="amber status", description="Show service health.")
    add_session_args(parser)
    parser.add_argument(
        "--wait", type=float, default=2.5, help="seconds to listen for status messages"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    options = SessionOptions.from_args(args)
    keys = Keys(options.robot)
    statuses: dict[str, Status] = {}
    with open_session(options) as session:
        _subscriber = subscribe(
            session, keys.all_status, Status, lambda s: statuses.__setitem__(s.service, s)
        )
        view = LivelinessView(session, options.robot)
        time.sleep(args.wait)  # status is published at 1 Hz: listen for a few periods
        alive = view.alive()
    found = alive | set(statuses)
    # Every known service is listed, so one that is frozen or gone (no token, no status)
    # shows as DOWN instead of silently missing; unknown extra names are listed too.
    names = [n for n in SERVICES if found] + sorted(found - set(SERVICES))
    if args.json:
        print(
            json.dumps(
                {
                    n: {
                        "alive": n in alive,
                        **(
                            {
                                "state": statuses[n].state,
                                "rates": statuses[n].rates,
                                "nominal_rates": {
                                    meter: nominal
                                    for meter in statuses[n].rates
                                    if (nominal := nominal_rate(n, meter)) is not None
                                },
                                "last_error": statuses[n].last_error,
                            }
                            if n in statuses
                            else {}
                        ),
                    }
                    for n in names
                }
            )
        )
        return 0 if found else 1
    if not found:
        print("no AMBER services found (is `amber up` running? --connect ENDPOINT?)")
        return 1
    for name in names:
        status = statuses.get(name)
        rates = (
            ", ".join(_rate_text(name, k, v) for k, v in sorted(status.rates.items()))
            if status
            else ""
        )
        state = status.state if status else "no status"
        error = f"  last error: {status.last_error}" if status and status.last_error else ""
        print(f"{name:14s} {'alive' if name in alive else 'DOWN ':5s} {state:9s} {rates}{error}")
    return 0


SLOW_RATE_SHARE = 0.8
"""A measured rate below this share of its topic's nominal rate is flagged ``slow``."""


def nominal_rate(service: str, meter: str) -> float | None:
    """The topic table's nominal rate (Hz) for a service's rate meter, if it is a topic.

    A meter is named after the topic's last part (``scan``), or with ``_out`` for what the
    service publishes (``pose_out``).
    """
    from amber.common.topics import TOPICS

    names = {f"{service}/{meter}", f"{service}/{meter.removesuffix('_out')}"}
    for entry in TOPICS:
        if entry.name in names and service in entry.publishers:
            return entry.rate_hz
    return None


def _rate_text(service: str, meter: str, rate: float) -> str:
    nominal = nominal_rate(service, meter)
    if nominal is None:
        return f"{meter} {rate:.1f} Hz"
    slow = " slow" if rate < SLOW_RATE_SHARE * nominal else ""
    return f"{meter} {rate:.1f}/{nominal:g} Hz{slow}"


COMMANDS: dict[str, Any] = {
    "demo": "amber.demo",
    "up": cmd_up,
    "service": cmd_service,
    "mission": cmd_mission,
    "map": cmd_map,
    "status": cmd_status,
    "bench": cmd_bench,
    "router": cmd_router,
    "record": "amber.record",
    "view": "amber.view.live",
    "console": "amber.console.cli",
    "params": "amber.paramfiles",
}

USAGE = """usage: amber COMMAND [options]

commands:
  demo      start everything, run the demo mission, write results, stop everything
  up        all services under supervision, in the foreground
  service   run one service (amber service NAME --help)
  mission   start|status|cancel|resume|list|report a mission over Zenoh
  map       explore a world and save its SLAM map (amber map build --world W [--out maps/N.yaml])
  status    services alive, rates, last errors
  bench     benchmarks (amber bench NAME [--json])
  router    a Zenoh router (Python session in router mode; --config deploy/secure/router.json5)
  record    record the bus to an MCAP file for Foxglove (amber record --out F.mcap)
  view      live Foxglove view: WebSocket server with the robot in 3D (amber view --port 8765)
  console   operator web console: missions, live progress, map, heatmaps (--port 8080)
  params    a service's params file with its defaults and docs (amber params NAME)
"""


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``amber`` console script."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if args else 2
    command = COMMANDS.get(args[0])
    if command is None:
        print(f"amber: unknown command {args[0]!r}\n\n{USAGE}", file=sys.stderr)
        return 2
    try:
        if isinstance(command, str):
            return int(importlib.import_module(command).main(args[1:]))  # type: ignore[attr-defined]
        return command(args[1:])
    except AmberError as exc:
        print(f"amber {args[0]}: {exc.code}: {exc.message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
