"""``amber bench reliability [--json]``: fuzzing, the secure deployment, and stack cycles.

Everything runs as real processes over Zenoh on loopback, started by the same
:class:`~amber.supervisor.Supervisor` as ``amber up``:

* **fuzz** — the available services except the mission (``--services``) run against a
  router in this process. Malformed payloads (seeded) go to every key of
  :meth:`Keys.command_keys` those services serve: random bytes, MessagePack scalars of the
  wrong type, maps with the request's field names and wrong values (NaN, ±inf, strings,
  nested junk, negative and huge numbers), huge arrays (10⁵–2·10⁵ elements), truncated
  encodings and maps with unknown fields. Each payload is first checked to be rejected by
  the key's own schema, so none is accidentally valid. Queryable keys are queried
  (``ConsolidationMode.NONE``, up to ``--concurrency`` in flight) and every reply is
  counted; subscriber-only keys (``sim/cmd/base_velocity``) get a put. ``fuzz_crashes``
  counts queries that got no reply, plus services that died or no longer answered a
  valid request afterwards. Server-side check for the put fuzz: the sim's ground truth did
  not move.
* **security** — the secure router (``deploy/secure/router.json5``) in this process and
  the sim as client ``sim``. ``unauthenticated_denied``: a session without (or with wrong)
  credentials cannot be opened, and the robot did not move. ``viewer_denied``: ``viewer``
  publishing forward commands for 2 sim s does not move the robot (ground truth), and its
  ``sim/srv/control`` pause gets no reply and does not pause the sim (clock).
  ``operator_allowed``: ``operator``'s pause is answered and the sim's clock shows it
  paused, resume likewise (the mission's start/cancel/resume keys are covered once the
  mission service exists). ``planner_allowed`` is the positive control: ``base_planner``
  commands do move the robot.
* **stack cycles** — ``--cycles`` times: start the whole available stack (``--cycle-
  services``, default every available service), wait until all are alive, stop it
  (SIGTERM, SIGKILL after the deadline; ``stack_stop_sigkilled`` counts, per service, the
  stops that needed the SIGKILL). After each stop, ``/proc`` is scanned for any
  process carrying this run's marker in its environment (so grandchildren count too):
  ``leftover_processes`` is the total found. ``clean_stops`` counts the stops where every
  service exited on SIGTERM and nothing was left.

* **kills** — the whole stack at rtf 4 runs a short mission (:data:`KILL_SPEC`). At
  four moments spread over it (after 1/5, 2/5, 3/5, 4/5 of the points, plus a seeded
  random 0–4 s) localisation, the base planner, the arm planner and then the mission
  service itself get ``kill -9`` (their process group). The supervisor restarts each;
  after the mission service's restart the mission is resumed over Zenoh. Then the store
  is compared with the plan: ``lost_measurements`` = planned points without a row,
  ``duplicated_measurements`` = extra rows for a point (or rows for unplanned points);
  ``kill_fault_rows`` counts rows whose reason blames a dependency (a fault must pause
  the mission, never be stored as a result).
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import dataclasses
import errno
import itertools
import json
import math
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import zenoh

from amber.common.bus import ZENOH_TIMEOUT_REPLY, Latest, TypedPublisher, subscribe
from amber.common.codec import decode
from amber.common.errors import CodecError
from amber.common.keys import Keys
from amber.common.messages import actions, arm_planner, base_planner, core, localization, mission
from amber.common.session import SessionOptions, open_session

ROOT = Path(__file__).resolve().parents[2]
SECURE_DIR = ROOT / "deploy" / "secure"


# ------------------------------------------------------------------ payloads
def request_types(keys: Keys) -> dict[str, type[msgspec.Struct] | None]:
    """The request type each command key decodes (None: the request carries no payload)."""
    types: dict[str, type[msgspec.Struct] | None] = {
        keys.sim_cmd_base_velocity: core.Twist,
        keys.sim_cmd_arm_trajectory: core.JointTrajectory,
        keys.sim_srv_control: core.ControlRequest,
        keys.localization_srv_set_pose: localization.SetPoseRequest,
        keys.localization_srv_map: None,
        keys.base_planner_srv_plan: base_planner.PlanRequest,
        keys.arm_planner_srv_ik: arm_planner.IkRequest,
        keys.arm_planner_srv_plan: arm_planner.PlanRequest,
        keys.scan_mission_srv_start: mission.StartRequest,
        keys.scan_mission_srv_status: mission.MissionRef,
        keys.scan_mission_srv_cancel: mission.MissionRef,
        keys.scan_mission_srv_resume: mission.MissionRef,
        keys.scan_mission_srv_list: mission.ListRequest,
    }
    for action, goal in (
        (keys.base_planner_navigate, base_planner.NavigateGoal),
        (keys.arm_planner_move, arm_planner.MoveGoal),
    ):
        types[action.goal] = goal
        types[action.cancel] = actions.CancelRequest
        types[action.result] = actions.ResultRequest
    return types


PUT_ONLY_KEYS = ("sim/cmd/base_velocity", "sim/cmd/pace")
"""Command keys that are subscribers only (no queryable): fuzzed with puts."""


def _junk_value(rng: random.Random, depth: int = 0) -> Any:
    """A value of a random type, biased towards what breaks numeric fields."""
    choice = rng.randrange(12)
    if choice == 0:
        return math.nan
    if choice == 1:
        return rng.choice([math.inf, -math.inf])
    if choice == 2:
        return rng.choice([-1e308, 1e308, -1.0, -(2**63), 2**64 - 1])
    if choice == 3:
        return "".join(rng.choice("abcxyz\x00\xff☢") for _ in range(rng.randrange(0, 40)))
    if choice == 4:
        return rng.randbytes(rng.randrange(0, 64))
    if choice == 5:
        return None
    if choice == 6:
        return rng.choice([True, False])
    if choice == 7 and depth < 3:
        return [_junk_value(rng, depth + 1) for _ in range(rng.randrange(0, 6))]
    if choice == 8 and depth < 3:
        return {f"k{rng.randrange(9)}": _junk_value(rng, depth + 1) for _ in range(3)}
    if choice == 9:
        return [math.nan] * rng.randrange(1, 50)
    if choice == 10:
        return rng.randrange(-(2**31), 2**31)
    return rng.uniform(-1e6, 1e6)


def _field_names(message_type: type[msgspec.Struct] | None) -> list[str]:
    if message_type is None:
        return ["command", "stamp", "frame_id"]
    return [f.encode_name for f in msgspec.structs.fields(message_type)]


def malformed_payload(rng: random.Random, message_type: type[msgspec.Struct] | None) -> bytes:
    """One malformed payload for ``message_type`` (one of seven kinds, chosen by ``rng``)."""
    kind = rng.randrange(100)
    names = _field_names(message_type)
    if kind < 20:  # random bytes
        return rng.randbytes(rng.choice([0, 1, 2, 7, 64, rng.randrange(0, 4096)]))
    if kind < 32:  # a scalar / array of the wrong type
        return msgspec.msgpack.encode(_junk_value(rng))
    if kind < 72:  # the request's field names with wrong values in at least one
        body = {name: _junk_value(rng) for name in names if rng.random() < 0.8}
        if not body and names:
            body[rng.choice(names)] = math.nan
        return msgspec.msgpack.encode(body)
    if kind < 80:  # NaN / inf in every field
        return msgspec.msgpack.encode(
            {name: rng.choice([math.nan, math.inf, -math.inf]) for name in names}
        )
    if kind < 82:  # huge arrays: a top-level array or a field holding one
        size = rng.randrange(100_000, 200_000)
        if rng.random() < 0.5:
            return msgspec.msgpack.encode([0.5] * size)
        return msgspec.msgpack.encode({rng.choice(names): [1.0] * size} if names else [1] * size)
    if kind < 92:  # a truncated map
        full = msgspec.msgpack.encode({name: _junk_value(rng) for name in names})
        return full[: rng.randrange(0, max(1, len(full)))]
    # unknown fields next to junk in the known ones
    body = {name: _junk_value(rng) for name in names}
    body[f"unknown_{rng.randrange(1000)}"] = _junk_value(rng)
    return msgspec.msgpack.encode(body)


def is_malformed(payload: bytes, message_type: type[msgspec.Struct] | None) -> bool:
    """True if the key's schema rejects ``payload`` (a key without a request is always so)."""
    if message_type is None:
        return True
    try:
        decode(payload, message_type)
    except CodecError:
        return True
    return False


def malformed_payloads(
    rng: random.Random, message_type: type[msgspec.Struct] | None
) -> Iterator[bytes]:
    """Endless malformed payloads for ``message_type``, each checked by :func:`is_malformed`."""
    while True:
        payload = malformed_payload(rng, message_type)
        if is_malformed(payload, message_type):
            yield payload


# ------------------------------------------------------------------ processes
def free_endpoint() -> str:
    """A TCP endpoint on 127.0.0.1 with a port that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def processes_with_marker(marker: str) -> list[int]:
    """PIDs (from ``/proc``) whose environment holds ``AMBER_BENCH_MARKER=<marker>``."""
    needle = f"AMBER_BENCH_MARKER={marker}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            environ = (entry / "environ").read_bytes()
        except OSError:  # gone meanwhile, or not ours to read
            continue
        if needle in environ.split(b"\0"):
            found.append(int(entry.name))
    return found


@dataclass
class RunningStack:
    """A router session in this process and services started by the supervisor."""

    session: zenoh.Session
    keys: Keys
    endpoint: str
    supervisor: Any
    view: Any
    marker: str

    def wait_all_alive(self, timeout_s: float) -> bool:
        """Supervise until every service is alive (True) or ``timeout_s`` passes (False)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.supervisor.poll()
            if self.supervisor.all_alive():
                return True
            time.sleep(0.1)  # supervision period
        return False


def router_connected(session: zenoh.Session) -> bool:
    """True while a client ``session`` is connected to a router."""
    return bool(list(session.info.routers_zid()))


def wait_port_open(endpoint: str, timeout_s: float) -> bool:
    """Wait (wall clock) until ``tcp/HOST:PORT`` accepts a TCP connection."""
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError), socket.create_connection((host, int(port)), 0.5):
            return True
        time.sleep(0.1)  # retry period
    return False


ROUTER = "router"
"""Name of the supervised router process (``separate_router``)."""


@contextlib.contextmanager
def running_stack(
    services: Sequence[str],
    log_dir: Path,
    *,
    robot: str,
    secure: bool = False,
    rtf: float = 1.0,
    extra: dict[str, str] | None = None,
    separate_router: bool = False,
    listen_extra: Sequence[str] = (),
) -> Iterator[RunningStack]:
    """Start ``services`` under the supervisor against a router in this process.

    With ``separate_router`` the router is instead a supervised process of its own
    (``amber router``, restarted like any service), every service and this process's
    session are its clients, and the router counts as alive while this session is
    connected to it. ``listen_extra``: more endpoints the in-process router listens on
    (another host's side of a link).
    """
    from amber.cli import LivelinessView, map_path_for, open_router_session, read_credentials
    from amber.common.world import load_world
    from amber.processes import LaunchContext, ProcessSpec, available_processes
    from amber.supervisor import Supervisor, SupervisorOptions

    world_path = ROOT / "worlds" / "default_room.toml"
    world = load_world(world_path)
    specs = [spec for spec in available_processes() if spec.name in services]
    specs = [
        dataclasses.replace(
            spec,
            needs=tuple(n for n in spec.needs if n in services)
            + ((ROUTER,) if separate_router else ()),
        )
        for spec in specs
    ]
    context = LaunchContext(
        world=world,
        world_path=world_path,
        map_path=map_path_for(world.name),
        real_time_factor=rtf,
        seed=1,
        extra=dict(extra or {}),
    )
    endpoint = free_endpoint()
    marker = uuid.uuid4().hex
    options = SessionOptions(mode="router", listen=[endpoint, *listen_extra], robot=robot)
    child_args = ["--connect", endpoint, "--robot", robot]
    service_args: dict[str, list[str]] = {}
    service_env = {spec.name: {"AMBER_BENCH_MARKER": marker} for spec in specs}
    if secure:
        options.config = SECURE_DIR / "router.json5"
        credentials = read_credentials(SECURE_DIR / "credentials.txt")
        child_args += ["--mode", "client"]
        for spec in specs:
            service_args[spec.name] = ["--user", spec.name]
            service_env[spec.name]["AMBER_PASSWORD"] = credentials[spec.name]
    if separate_router:
        assert not secure, "the separate router runs the open configuration"
        child_args += ["--mode", "client"]
        specs.insert(0, ProcessSpec(ROUTER, lambda _ctx: ["--listen", endpoint], command=ROUTER))
        service_env[ROUTER] = {"AMBER_BENCH_MARKER": marker}
    holder: list[Callable[[str], bool]] = [lambda _name: False]
    supervisor = Supervisor(
        specs,
        context,
        SupervisorOptions(
            log_dir=log_dir,
            common_args=child_args,
            service_args=service_args,
            service_env=service_env,
            stop_deadline_s=10.0,
        ),
        lambda name: holder[0](name),
    )
    try:
        if separate_router:
            supervisor.poll()  # the router has no needs: it starts now
            if not wait_port_open(endpoint, 60.0):
                raise RuntimeError(f"the supervised router did not listen on {endpoint}")
            session_cm: Any = open_session(
                SessionOptions(mode="client", connect=[endpoint], robot=robot)
            )
        else:
            session_cm = open_router_session(options)
        with session_cm as session:
            view = LivelinessView(session, robot)
            if separate_router:
                holder[0] = lambda name: (
                    router_connected(session) if name == ROUTER else view.is_alive(name)
                )
            else:
                holder[0] = view.is_alive
            try:
                yield RunningStack(session, Keys(robot), endpoint, supervisor, view, marker)
            finally:
                supervisor.stop()  # while this session (or router) is still open
    finally:
        supervisor.stop()


# ----------------------------------------------------------------------- fuzz
@dataclass
class FuzzResult:
    """Counts of a fuzz run."""

    inputs: int = 0
    queries: int = 0
    puts: int = 0
    ok_replies: int = 0
    error_replies: int = 0
    no_reply: int = 0
    error_codes: Counter[str] = field(default_factory=Counter)
    per_key: dict[str, int] = field(default_factory=dict)
    no_reply_keys: Counter[str] = field(default_factory=Counter)
    dead_services: list[str] = field(default_factory=list)
    unresponsive_services: list[str] = field(default_factory=list)
    robot_moved_m: float = 0.0
    skipped_keys: list[str] = field(default_factory=list)
    never_served: list[str] = field(default_factory=list)
    ready_s: float = 0.0
    duration_s: float = 0.0

    @property
    def crashes(self) -> int:
        """Queries without a reply, keys never served, services that died or stopped answering."""
        return (
            self.no_reply
            + len(self.never_served)
            + len(self.dead_services)
            + len(self.unresponsive_services)
        )


def _answered(replies: Any) -> bool:
    """True if any reply came from the service (not Zenoh's own timeout reply)."""
    answered = False
    for reply in replies:
        if reply.ok is not None or (
            reply.err is not None and bytes(reply.err.payload.to_bytes()) != ZENOH_TIMEOUT_REPLY
        ):
            answered = True
    return answered


def _collect(handler: Any, key: str, result: FuzzResult) -> None:
    got = False
    for reply in handler:
        if reply.ok is not None:
            got = True
            result.ok_replies += 1
            continue
        raw = bytes(reply.err.payload.to_bytes()) if reply.err is not None else b""
        if raw == ZENOH_TIMEOUT_REPLY:  # Zenoh's own reply: the service did not answer
            continue
        got = True
        result.error_replies += 1
        try:
            result.error_codes[decode(raw, core.ErrorReply).code] += 1
        except CodecError:
            result.error_codes["<undecodable error reply>"] += 1
    if not got:
        result.no_reply += 1
        result.no_reply_keys[key] += 1


def _probe(stack: RunningStack, service: str) -> bool:
    """A valid request the service must answer (any reply counts), or its liveliness."""
    keys = stack.keys
    probes: dict[str, tuple[str, bytes | None]] = {
        "sim": (keys.sim_srv_control, msgspec.msgpack.encode({"command": "status"})),
        "localization": (keys.localization_srv_map, None),
        "base_planner": (
            keys.base_planner_navigate.result,
            msgspec.msgpack.encode({"goal_id": "probe"}),
        ),
        "arm_planner": (
            keys.arm_planner_move.result,
            msgspec.msgpack.encode({"goal_id": "probe"}),
        ),
    }
    if service not in probes:
        return bool(stack.view.is_alive(service))
    key, payload = probes[service]
    replies = stack.session.get(
        key, payload=payload, consolidation=zenoh.ConsolidationMode.NONE, timeout=10.0
    )
    return _answered(replies)


def _wait_served(session: zenoh.Session, key: str, timeout_s: float) -> bool:
    """Wait (wall clock) until a query on ``key`` gets any reply."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        replies = session.get(
            key, payload=b"", consolidation=zenoh.ConsolidationMode.NONE, timeout=2.0
        )
        if _answered(replies):
            return True
        time.sleep(0.2)  # retry period
    return False


def fuzz(
    stack: RunningStack, services: Sequence[str], inputs: int, seed: int, concurrency: int
) -> FuzzResult:
    """Send ``inputs`` malformed payloads spread over the command keys of ``services``."""
    keys = stack.keys
    types = request_types(keys)
    result = FuzzResult()
    targets = []
    for key in keys.command_keys():
        owner = key.split("/")[1]
        if owner not in services or key not in types:
            result.skipped_keys.append(key)
            continue
        targets.append(key)
    rng = random.Random(seed)
    generators = {
        key: malformed_payloads(random.Random(rng.random()), types[key]) for key in targets
    }
    truth: Latest[core.Odometry] = Latest()
    _sub = subscribe(stack.session, keys.sim_ground_truth, core.Odometry, truth)
    start_pose = truth.wait(timeout=30.0).pose.pose.position if "sim" in services else None
    put_only = {f"{keys.robot}/{suffix}" for suffix in PUT_ONLY_KEYS}
    publishers = {key: stack.session.declare_publisher(key) for key in targets if key in put_only}
    # A service's liveliness token is declared before its body declares its queryables:
    # wait until each queried key answers (an empty request) before fuzzing it.
    ready_started = time.monotonic()
    for key in [k for k in targets if k not in publishers]:
        if not _wait_served(stack.session, key, timeout_s=90.0):
            result.never_served.append(key)
    result.ready_s = time.monotonic() - ready_started
    targets = [k for k in targets if k not in result.never_served]
    in_flight: list[tuple[Any, str]] = []
    started = time.monotonic()
    for i in range(inputs):
        key = targets[i % len(targets)]
        payload = next(generators[key])
        result.inputs += 1
        result.per_key[key] = result.per_key.get(key, 0) + 1
        if key in publishers:
            publishers[key].put(payload)
            result.puts += 1
            if result.puts % 50 == 0:
                time.sleep(0.01)  # let the subscriber keep up: fuzz, not a flood test
            continue
        handler = stack.session.get(
            key, payload=payload, consolidation=zenoh.ConsolidationMode.NONE, timeout=20.0
        )
        result.queries += 1
        in_flight.append((handler, key))
        if len(in_flight) >= concurrency:
            for pending, pending_key in in_flight:
                _collect(pending, pending_key, result)
            in_flight.clear()
    for pending, pending_key in in_flight:
        _collect(pending, pending_key, result)
    result.duration_s = time.monotonic() - started
    # Server side: every service still runs and answers a valid request.
    for name, proc in stack.supervisor.processes.items():
        if proc.popen is None or proc.popen.poll() is not None or proc.restarts:
            result.dead_services.append(name)
        elif not _probe(stack, name):
            result.unresponsive_services.append(name)
    if start_pose is not None:
        end = truth.wait(timeout=10.0).pose.pose.position
        result.robot_moved_m = math.hypot(end.x - start_pose.x, end.y - start_pose.y)
    return result


# ------------------------------------------------------------------- security
def security(log_dir: Path) -> dict[str, Any]:
    """The secure deployment's denials and allowances, each with server-side evidence."""
    from amber.cli import read_credentials
    from amber.common.bus import call
    from amber.common.errors import ConfigError, ServiceUnavailable

    credentials = read_credentials(SECURE_DIR / "credentials.txt")
    out: dict[str, Any] = {}
    services = ["sim", "scan_mission"]
    extra = {"results_dir": str(log_dir / "results")}
    with running_stack(
        services, log_dir, robot="amber", secure=True, rtf=2.0, extra=extra
    ) as stack:
        if not stack.wait_all_alive(90.0):
            return {"error": "secured sim and mission service did not come alive"}
        keys = stack.keys
        truth: Latest[core.Odometry] = Latest()
        clock: Latest[core.Clock] = Latest()
        _subs = [
            subscribe(stack.session, keys.sim_ground_truth, core.Odometry, truth),
            subscribe(stack.session, keys.sim_clock, core.Clock, clock),
        ]

        def client(user: str | None, password: str | None = None) -> SessionOptions:
            if user is not None and password is None:
                password = credentials[user]
            return SessionOptions(
                mode="client", connect=[stack.endpoint], user=user, password=password
            )

        def position() -> tuple[float, float]:
            p = truth.wait(timeout=10.0).pose.pose.position
            return p.x, p.y

        def moved_while(action: Callable[[], None], sim_s: float = 2.0) -> float:
            x0, y0 = position()
            end = clock.wait(timeout=10.0).stamp + sim_s
            while clock.wait(timeout=10.0).stamp < end:
                action()
                time.sleep(0.05)  # command period, 20 Hz
            t = clock.wait(timeout=10.0).stamp
            clock.wait(lambda c: c.stamp >= t + 1.5, timeout=20.0)  # watchdog brakes
            x1, y1 = position()
            return math.hypot(x1 - x0, y1 - y0)

        # Unauthenticated: no session at all; the robot stays put meanwhile.
        refused = 0
        x0, y0 = position()
        for options in (client(None), client("operator", "wrong-password")):
            try:
                with open_session(options):
                    pass
            except ConfigError:
                refused += 1
        t = clock.wait(timeout=10.0).stamp
        clock.wait(lambda c: c.stamp >= t + 1.0, timeout=20.0)
        x1, y1 = position()
        out["unauthenticated_denied"] = refused == 2 and math.hypot(x1 - x0, y1 - y0) < 1e-3

        forward = core.Twist(linear_x=0.3)
        with open_session(client("viewer")) as viewer:
            seen: Latest[core.Clock] = Latest()
            _vsub = subscribe(viewer, keys.sim_clock, core.Clock, seen)
            viewer_reads = True
            try:
                seen.wait(timeout=10.0)
            except ServiceUnavailable:
                viewer_reads = False
            publisher = TypedPublisher(viewer, keys.sim_cmd_base_velocity, core.Twist)
            viewer_moved = moved_while(lambda: publisher.put(forward))
            try:
                call(
                    viewer,
                    keys.sim_srv_control,
                    core.ControlRequest(command="pause"),
                    core.ControlReply,
                    timeout=2.0,
                )
                viewer_query_answered = True
            except ServiceUnavailable:
                viewer_query_answered = False
            t = clock.wait(timeout=10.0).stamp
            after = clock.wait(lambda c: c.stamp >= t + 0.5, timeout=20.0)
        out["viewer_denied"] = (
            viewer_moved < 1e-3 and not viewer_query_answered and not after.paused
        )
        out["viewer_can_subscribe"] = viewer_reads
        out["viewer_moved_m"] = round(viewer_moved, 6)

        with open_session(client("operator")) as operator:
            try:
                paused = call(
                    operator,
                    keys.sim_srv_control,
                    core.ControlRequest(command="pause"),
                    core.ControlReply,
                    timeout=5.0,
                ).paused
                clock.wait(lambda c: c.paused, timeout=5.0)  # server side
                resumed = not call(
                    operator,
                    keys.sim_srv_control,
                    core.ControlRequest(command="resume"),
                    core.ControlReply,
                    timeout=5.0,
                ).paused
                clock.wait(lambda c: not c.paused, timeout=5.0)
                out["operator_allowed"] = paused and resumed
            except ServiceUnavailable:
                out["operator_allowed"] = False
        out.update(_mission_key_access(stack, client))
        out["operator_allowed"] = bool(out["operator_allowed"]) and out["operator_mission_allowed"]
        out["viewer_denied"] = bool(out["viewer_denied"]) and out["viewer_mission_denied"]
        out["operator_allowed_note"] = (
            "sim/srv/control pause/resume seen on the sim clock; scan_mission start, cancel "
            "and resume answered and the started mission listed by the mission service"
        )

        with open_session(client("base_planner")) as planner:
            publisher = TypedPublisher(planner, keys.sim_cmd_base_velocity, core.Twist)
            planner_moved = moved_while(lambda: publisher.put(forward))
        out["planner_allowed"] = planner_moved > 0.2
        out["planner_moved_m"] = round(planner_moved, 3)
    return out


def _mission_key_access(
    stack: RunningStack, client: Callable[[str | None], SessionOptions]
) -> dict[str, Any]:
    """Mission start/cancel/resume as ``viewer`` (denied) and ``operator`` (allowed).

    Server-side evidence: the mission service's own listing (read by the operator) holds
    the operator's mission and not the viewer's. A denied query gets no reply at all (it
    never reaches the service); an allowed one gets the service's answer, which may be an
    error (cancel of a mission that is not running, here: the stack has no localisation,
    so the started mission ends ``failed`` while planning).
    """
    from amber.common.bus import call
    from amber.common.errors import RemoteError, ServiceUnavailable

    keys = stack.keys

    def attempts(session: zenoh.Session, mission_id: str) -> dict[str, bool]:
        """Per key: whether the mission service answered (a reply or an error reply)."""
        requests: list[tuple[str, str, msgspec.Struct]] = [
            (
                "start",
                keys.scan_mission_srv_start,
                mission.StartRequest(spec=mission.MissionSpec(walls=[0]), mission_id=mission_id),
            ),
            ("cancel", keys.scan_mission_srv_cancel, mission.MissionRef(mission_id=mission_id)),
            ("resume", keys.scan_mission_srv_resume, mission.MissionRef(mission_id=mission_id)),
        ]
        answered: dict[str, bool] = {}
        for name, key, request in requests:
            try:
                call(session, key, request, mission.MissionProgress, timeout=5.0)
                answered[name] = True
            except RemoteError:
                answered[name] = True
            except ServiceUnavailable:
                answered[name] = False
        return answered

    with open_session(client("viewer")) as viewer:
        viewer_answers = attempts(viewer, "viewer-attempt")
    with open_session(client("operator")) as operator:
        operator_answers = attempts(operator, "operator-attempt")
        listing = call(
            operator,
            keys.scan_mission_srv_list,
            mission.ListRequest(),
            mission.MissionListing,
            timeout=5.0,
        )
    listed = {m.mission_id for m in listing.missions}
    return {
        "viewer_mission_denied": not any(viewer_answers.values())
        and "viewer-attempt" not in listed,
        "operator_mission_allowed": all(operator_answers.values()) and "operator-attempt" in listed,
        "viewer_mission_answers": viewer_answers,
        "operator_mission_answers": operator_answers,
    }


# --------------------------------------------------------------------- cycles
def stack_cycles(services: Sequence[str], cycles: int, log_dir: Path) -> dict[str, Any]:
    """Start and stop the stack ``cycles`` times; leftover processes found via ``/proc``."""
    durations_up: list[float] = []
    durations_down: list[float] = []
    leftovers = 0
    failed = 0
    sigkilled: Counter[str] = Counter()
    clean = 0
    for _ in range(cycles):
        started = time.monotonic()
        with running_stack(services, log_dir, robot="relcycle") as stack:
            if stack.wait_all_alive(120.0):
                durations_up.append(time.monotonic() - started)
            else:
                failed += 1
            stopping = time.monotonic()
        durations_down.append(time.monotonic() - stopping)
        sigkilled.update(stack.supervisor.killed_at_stop)
        found = processes_with_marker(stack.marker)
        leftovers += len(found)
        clean += not stack.supervisor.killed_at_stop and not found
    durations_up.sort()
    durations_down.sort()
    return {
        "stack_cycles": cycles - failed,
        "stack_cycles_attempted": cycles,
        "leftover_processes": leftovers,
        "clean_stops": clean,
        "stack_stop_sigkilled": dict(sigkilled),
        "stack_services": list(services),
        "stack_up_median_s": round(durations_up[len(durations_up) // 2], 2)
        if durations_up
        else None,
        "stack_down_max_s": round(durations_down[-1], 2) if durations_down else None,
    }


# ----------------------------------------------------------------------- kills
#: The short mission the kills happen in: one wall of default_room (wall 1, x = 6 m, the
#: sources' wall), two heights, coarse spacing — several stations, a few minutes at rtf 4.
KILL_SPEC = mission.MissionSpec(
    walls=[1], spacing=0.25, heights=[0.8, 1.2], mode="stop", followups=False, name="kills"
)
KILL_VICTIMS = ("localization", "base_planner", "arm_planner", "scan_mission")
KILL_SERVICES = ("sim", "localization", "base_planner", "arm_planner", "scan_mission")
#: Row reasons that would mean a fault was stored as a result instead of pausing.
FAULT_WORDS = ("stale", "unavailable", "timed out", "timeout", "no reply", "dependency")


def _supervise_until(stack: RunningStack, done: Callable[[], bool], timeout_s: float) -> bool:
    """Run supervision passes (restarts) until ``done()`` (True) or ``timeout_s`` (False)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        stack.supervisor.poll()
        if done():
            return True
        time.sleep(0.2)  # supervision period
    return False


def _mission_call(
    stack: RunningStack, key: str, mission_id: str, timeout: float = 5.0
) -> mission.MissionProgress | None:
    """``key`` (status, resume, ...) for ``mission_id``; None while the mission service
    does not answer or refuses."""
    from amber.common.bus import call
    from amber.common.errors import AmberError

    try:
        return call(
            stack.session,
            key,
            mission.MissionRef(mission_id=mission_id),
            mission.MissionProgress,
            timeout=timeout,
        )
    except AmberError:
        return None


END_STATES = ("completed", "canceled", "failed")
"""Mission states after which it no longer moves (a failed one may be resumed)."""


class MissionWatch:
    """One mission of a running stack, watched by polling its status over Zenoh.

    Every wait runs supervision passes (the supervisor restarts what died) until its
    condition holds or its timeout passes. ``latest`` is the last status the mission
    service answered (kept while it does not answer, e.g. during a kill or an outage);
    ``states`` the distinct states seen in order.
    """

    def __init__(self, stack: RunningStack, mission_id: str) -> None:
        self.stack = stack
        self.mission_id = mission_id
        self.latest: mission.MissionProgress | None = None
        self.states: list[str] = []

    def start(self, spec: mission.MissionSpec) -> None:
        """Start the mission (``srv/start``) with ``spec``."""
        from amber.common.bus import call

        call(
            self.stack.session,
            self.stack.keys.scan_mission_srv_start,
            mission.StartRequest(spec=spec, mission_id=self.mission_id),
            mission.MissionProgress,
            timeout=30.0,
        )

    def call(self, key: str, timeout: float = 5.0) -> mission.MissionProgress | None:
        """``key`` (status, resume, ...) for this mission; its answer is noted."""
        progress = _mission_call(self.stack, key, self.mission_id, timeout=timeout)
        if progress is not None:
            self.latest = progress
            if not self.states or self.states[-1] != progress.state:
                self.states.append(progress.state)
        return progress

    def poll(self, predicate: Callable[[mission.MissionProgress], bool]) -> bool:
        """Ask the status once; True if the latest known status satisfies ``predicate``."""
        self.call(self.stack.keys.scan_mission_srv_status)
        return self.latest is not None and predicate(self.latest)

    def wait(self, predicate: Callable[[mission.MissionProgress], bool], timeout_s: float) -> bool:
        """Supervise and poll until ``predicate`` holds (True) or ``timeout_s`` (False)."""
        return _supervise_until(self.stack, lambda: self.poll(predicate), timeout_s)

    def wait_planned(self, timeout_s: float = 600.0) -> int | None:
        """Wait until the mission has its plan; the planned points (None: it never had
        one before it ended or the timeout)."""
        self.wait(lambda p: p.points.planned > 0 or p.state in END_STATES, timeout_s)
        if self.latest is None or self.latest.points.planned <= 0:
            return None
        return self.latest.points.planned

    def wait_points(self, target: int, timeout_s: float) -> bool:
        """Wait until ``target`` points are done or the mission ended."""
        return self.wait(lambda p: p.points.done >= target or p.state in END_STATES, timeout_s)

    def wait_ended(self, timeout_s: float) -> bool:
        """Wait until the mission is in an end state."""
        return self.wait(lambda p: p.state in END_STATES, timeout_s)

    @property
    def ended(self) -> bool:
        """True if the latest known status is an end state."""
        return self.latest is not None and self.latest.state in END_STATES

    @property
    def state(self) -> str:
        """The latest known state (``unknown`` before any answer)."""
        return self.latest.state if self.latest is not None else "unknown"

    @property
    def done(self) -> int:
        """Points done by the latest known status (-1 before any answer)."""
        return self.latest.points.done if self.latest is not None else -1


def kills(
    log_dir: Path,
    seed: int,
    timeout_s: float = 1800.0,
    spec: mission.MissionSpec = KILL_SPEC,
    *,
    rtf: float = 4.0,
) -> dict[str, Any]:
    """kill -9 each of localisation, base planner, arm planner and the mission service at
    seeded random moments of a short mission, resume the mission after its own kill,
    and count against the plan what the store holds."""
    from amber.common.messages.core import SafetyStatus
    from amber.processes import launch_pose_file
    from amber.services.scan_mission.node import SafetyTracker

    rng = random.Random(seed)
    results_dir = log_dir / "results"
    started = time.monotonic()
    mission_id = f"kills-{uuid.uuid4().hex[:8]}"
    events: list[dict[str, Any]] = []
    out: dict[str, Any] = {"kill_mission_id": mission_id}
    extra = {"results_dir": str(results_dir), "pose_file": launch_pose_file(log_dir)}
    with running_stack(KILL_SERVICES, log_dir, robot="relkill", rtf=rtf, extra=extra) as stack:
        if not stack.wait_all_alive(180.0):
            return {**out, "kill_error": "stack did not come alive"}
        # The arm against the TRUE world over the whole run (the sim's safety controller).
        safety = SafetyTracker()
        safety_sub = subscribe(stack.session, stack.keys.sim_safety, SafetyStatus, safety)
        safety.begin()
        watch = MissionWatch(stack, mission_id)
        watch.start(spec)
        planned = watch.wait_planned()
        if planned is None:
            return {**out, "kill_error": "the mission was not planned"}
        for index, victim in enumerate(KILL_VICTIMS):
            # spread over the mission: after a share of the points, plus a random delay
            target = max(1, round(planned * (index + 1) / (len(KILL_VICTIMS) + 1)))
            if not watch.wait_points(target, timeout_s):
                return {
                    **out,
                    "kill_error": f"no progress before killing {victim}",
                    "kill_events": events,
                }
            if watch.ended:
                break
            delay = rng.uniform(0.0, 4.0)
            _supervise_until(stack, lambda: False, delay)
            proc = stack.supervisor.processes[victim]
            if proc.popen is None:
                continue
            done_before = watch.done
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.popen.pid, signal.SIGKILL)
            killed_at = time.monotonic()
            event: dict[str, Any] = {
                "service": victim,
                "points_done_before": done_before,
                "delay_s": round(delay, 2),
            }

            # gone, then restarted by the supervisor and alive again
            def gone(name: str = victim) -> bool:
                return not stack.view.is_alive(name)

            def alive(name: str = victim) -> bool:
                return bool(stack.view.is_alive(name))

            _supervise_until(stack, gone, 30.0)
            back = _supervise_until(stack, alive, 180.0)
            event["restarted_alive"] = back
            event["back_after_s"] = round(time.monotonic() - killed_at, 1)
            if victim == "scan_mission" and back:

                def resumed(key: str = stack.keys.scan_mission_srv_resume) -> bool:
                    return watch.call(key, timeout=10.0) is not None

                event["resumed"] = _supervise_until(stack, resumed, 60.0)
            events.append(event)
        finished = watch.wait_ended(timeout_s)
        out["kill_mission_state"] = watch.state
        out["kill_mission_finished"] = finished
        out["kill_restarts"] = {n: p.restarts for n, p in stack.supervisor.processes.items()}
        true_world = safety.evaluation() or {}
        out["arm_contacts"] = true_world.get("arm_contacts")
        out["min_arm_clearance_m"] = true_world.get("min_arm_clearance_m")
        out["protective_stops"] = true_world.get("protective_stops")
        del safety_sub
    out.update(
        kills=len(events),
        kill_events=events,
        kill_states_seen=watch.states,
        **store_figures(results_dir, mission_id, "kill"),
        kill_wall_s=round(time.monotonic() - started, 1),
    )
    return out


def store_figures(results_dir: Path, mission_id: str, prefix: str) -> dict[str, Any]:
    """The mission's stored rows against its plan.

    ``lost_measurements`` = planned points without a row, ``duplicated_measurements`` =
    extra rows for a point plus rows for unplanned points; ``<prefix>_fault_rows`` counts
    rows whose reason blames a dependency (a fault must pause, never be stored).
    """
    from amber.services.scan_mission.service import STORE_NAME
    from amber.services.scan_mission.store import ResultsStore

    with ResultsStore(results_dir / STORE_NAME) as store:
        plan = store.plan(mission_id)
        rows = store.rows(mission_id)
    planned_ids = {p.point_id for p in plan.points}
    ids = [int(r["point_id"]) for r in rows]
    fault_rows = [
        r
        for r in rows
        if r["status"] != "measured" and any(w in r["reason"].lower() for w in FAULT_WORDS)
    ]
    stamps = [float(r["stamp"]) for r in rows if r["status"] == "measured"]
    return {
        f"{prefix}_points_planned": len(planned_ids),
        f"{prefix}_points_measured": sum(r["status"] == "measured" for r in rows),
        f"{prefix}_points_unreachable": sum(r["status"] == "unreachable" for r in rows),
        f"{prefix}_points_skipped": sum(r["status"] == "skipped" for r in rows),
        "lost_measurements": len(planned_ids - set(ids)),
        "duplicated_measurements": len(ids)
        - len(set(ids))
        + sum(i not in planned_ids for i in ids),
        f"{prefix}_fault_rows": len(fault_rows),
        f"{prefix}_fault_reasons": sorted({r["reason"][:120] for r in fault_rows}),
        f"{prefix}_stamps_increasing": all(b > a for a, b in itertools.pairwise(stamps)),
    }


# ---------------------------------------------------------------------- router
MISSION_STATES = ("planning", "running", "paused", "completed", "canceled", "failed")


def mission_log_states(log_path: Path, mission_id: str) -> list[str]:
    """The state changes the mission node logged for ``mission_id``, in order.

    The node logs ``mission ID STATE: detail`` on each change (its log outlives the
    outages a subscriber in this process misses).
    """
    if not log_path.exists():
        return []
    prefix = f"mission {mission_id} "
    states = []
    for line in log_path.read_text(errors="replace").splitlines():
        _, found, rest = line.partition(prefix)
        state = rest.split(":", 1)[0]
        if found and state in MISSION_STATES:
            states.append(state)
    return states


def router_failure(
    log_dir: Path,
    seed: int,
    router_kills: int = 2,
    timeout_s: float = 1800.0,
    spec: mission.MissionSpec = KILL_SPEC,
    *,
    rtf: float = 4.0,
) -> dict[str, Any]:
    """kill -9 the supervised Zenoh router ``router_kills`` times during a short mission.

    Every service and this process are clients of the router (as on several hosts,
    ``deploy/MULTI_HOST.md``), so its death cuts every link: the supervisor restarts it,
    every service must reconnect by itself (none is restarted), the mission pauses while
    its dependencies are unreachable and resumes on its own. Counted against the plan
    like the kills.
    """
    from amber.processes import launch_pose_file

    rng = random.Random(seed)
    results_dir = log_dir / "results"
    started = time.monotonic()
    mission_id = f"router-{uuid.uuid4().hex[:8]}"
    events: list[dict[str, Any]] = []
    states: list[str] = []
    out: dict[str, Any] = {"router_mission_id": mission_id}
    extra = {"results_dir": str(results_dir), "pose_file": launch_pose_file(log_dir)}
    with running_stack(
        KILL_SERVICES, log_dir, robot="relrouter", rtf=rtf, extra=extra, separate_router=True
    ) as stack:
        if not stack.wait_all_alive(180.0):
            return {**out, "router_error": "stack did not come alive"}

        def on_state(progress: mission.MissionProgress) -> None:
            if progress.mission_id == mission_id and (not states or states[-1] != progress.state):
                states.append(progress.state)

        _sub = subscribe(
            stack.session, stack.keys.scan_mission_state, mission.MissionProgress, on_state
        )
        watch = MissionWatch(stack, mission_id)
        watch.start(spec)
        planned = watch.wait_planned()
        if planned is None:
            return {**out, "router_error": "the mission was not planned"}
        router = stack.supervisor.processes[ROUTER]
        services = [n for n in stack.supervisor.processes if n != ROUTER]
        restarts_before = {n: stack.supervisor.processes[n].restarts for n in services}
        for index in range(router_kills):
            target = max(1, round(planned * (index + 1) / (router_kills + 1)))
            if not watch.wait_points(target, timeout_s):
                return {**out, "router_error": f"no progress before router kill {index + 1}"}
            if watch.ended:
                break
            delay = rng.uniform(0.0, 4.0)
            _supervise_until(stack, lambda: False, delay)
            if router.popen is None:
                continue
            done_before = watch.done
            with contextlib.suppress(ProcessLookupError):
                os.killpg(router.popen.pid, signal.SIGKILL)
            killed_at = time.monotonic()
            event: dict[str, Any] = {"points_done_before": done_before, "delay_s": round(delay, 2)}
            _supervise_until(stack, lambda: not router_connected(stack.session), 30.0)
            event["router_back"] = _supervise_until(
                stack, lambda: router_connected(stack.session), 120.0
            )
            event["router_back_after_s"] = round(time.monotonic() - killed_at, 1)
            event["services_reconnected"] = _supervise_until(
                stack, stack.supervisor.all_alive, 120.0
            )
            event["services_back_after_s"] = round(time.monotonic() - killed_at, 1)
            events.append(event)
        finished = watch.wait_ended(timeout_s)
        out["router_mission_state"] = watch.state
        out["router_mission_finished"] = finished
        out["router_restarts"] = router.restarts
        # Reconnected by themselves: no service was restarted (hang watchdog, crash).
        out["router_service_restarts"] = {
            n: stack.supervisor.processes[n].restarts - restarts_before[n] for n in services
        }
    logged = mission_log_states(log_dir / "scan_mission.log", mission_id)
    out.update(
        router_kills=len(events),
        router_events=events,
        router_states_seen=states,
        router_logged_states=logged,
        router_pauses=logged.count("paused"),
        **store_figures(results_dir, mission_id, "router"),
        router_wall_s=round(time.monotonic() - started, 1),
    )
    return out


# --------------------------------------------------------------------- network
#: The link between the robot and the operator host: one-way delay, jitter, loss (each
#: direction; ``tc netem`` on both ends of the veth pair, or the TAP relay's equivalent).
NETEM = ("delay", "50ms", "10ms", "loss", "2%")
#: The same link for :mod:`amber.bench.linkemu` (where the kernel has no netem).
LINK = {"delay_ms": 50.0, "jitter_ms": 10.0, "loss": 0.02}
#: Wall seconds the link stays down in the partition.
PARTITION_S = 20.0
#: Wall seconds after the cut by which the robot must have stopped: the Zenoh lease
#: (3 s) for the console token to vanish, one operator poll, the base's braking.
STOP_GRACE_S = 6.0
#: Displacement (m) and joint motion (rad) below which the robot counts as standing still.
STILL_M = 0.01
STILL_RAD = 0.01
#: TCP connects timed across the link (its round trip, ``link_rtt_ms``).
RTT_PROBES = 20


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


def _ip_steps(steps: Sequence[Sequence[str]]) -> None:
    for step in steps:
        result = _ip(*step)
        if result.returncode != 0:
            raise RuntimeError(f"ip {' '.join(step)}: {result.stderr.strip()}")


@dataclass
class OperatorHost:
    """A network namespace joined to this one by an emulated link (the operator's host).

    ``emulator`` says how the link's delay and loss are made: ``"netem"`` (a veth pair
    with ``tc netem`` on both ends) or ``"tap_relay"`` (a TAP in each namespace and
    :mod:`amber.bench.linkemu` forwarding frames between them, where the kernel has no
    netem); ``netem_error`` is why netem could not be used.
    """

    namespace: str
    robot_if: str
    operator_if: str
    robot_ip: str
    operator_ip: str
    emulator: str = ""
    netem_error: str = ""
    relay: subprocess.Popen[bytes] | None = None
    relay_stats_file: Path | None = None

    def run(self, argv: Sequence[str], **kwargs: Any) -> subprocess.Popen[bytes]:
        """Start ``argv`` inside the operator's namespace."""
        return subprocess.Popen(["ip", "netns", "exec", self.namespace, *argv], **kwargs)

    def link(self, up: bool) -> None:
        """Bring the robot's end of the link up or down (a cut the operator cannot see
        coming: its end stays up)."""
        result = _ip("link", "set", self.robot_if, "up" if up else "down")
        if result.returncode != 0:
            raise RuntimeError(f"ip link set {self.robot_if}: {result.stderr.strip()}")

    def round_trips(self, count: int = RTT_PROBES) -> list[float | None]:
        """Times (ms) of ``count`` TCP connects from the operator's side to a listener on
        the robot's side: one round trip of the link each (None: the connect failed)."""
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as server:
            server.bind((self.robot_ip, 0))
            server.listen(count)
            port = server.getsockname()[1]
            probe = subprocess.Popen(
                [
                    "ip",
                    "netns",
                    "exec",
                    self.namespace,
                    sys.executable,
                    "-m",
                    "amber.bench.linkemu",
                    "--probe",
                    f"{self.robot_ip}:{port}",
                    "--count",
                    str(count),
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
            )
            server.settimeout(1.0)
            while probe.poll() is None:
                with contextlib.suppress(TimeoutError):
                    conn, _ = server.accept()
                    conn.close()
            stdout = probe.stdout.read() if probe.stdout else b""
        times = json.loads(stdout or b"[]")
        return [None if t is None else round(1000.0 * t, 1) for t in times]

    def stop_relay(self) -> dict[str, Any]:
        """Stop the TAP relay (if any) and return its counters."""
        if self.relay is None:
            return {}
        if self.relay.poll() is None:
            self.relay.terminate()
            try:
                self.relay.wait(10)
            except subprocess.TimeoutExpired:
                self.relay.kill()
                self.relay.wait(10)
        self.relay = None
        try:
            return dict(json.loads(self.relay_stats_file.read_text()))  # type: ignore[union-attr]
        except (OSError, ValueError):
            return {}


def namespaces_unavailable() -> str:
    """Why network namespaces cannot be made here ("" if they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root (CI runs as root)"
    if shutil.which("ip") is None:
        return "iproute2 (ip) is not installed"
    return ""


def _netem_link(host: OperatorHost, netem: Sequence[str]) -> str:
    """A veth pair with ``tc netem`` on both ends; "" on success, else why not (the
    veth is removed again)."""
    _ip_steps(
        [
            ["link", "add", host.robot_if, "type", "veth", "peer", "name", host.operator_if],
            ["link", "set", host.operator_if, "netns", host.namespace],
        ]
    )
    errors = []
    for prefix, dev in (
        ([], host.robot_if),
        (["ip", "netns", "exec", host.namespace], host.operator_if),
    ):
        result = subprocess.run(
            [*prefix, "tc", "qdisc", "add", "dev", dev, "root", "netem", *netem],
            capture_output=True,
            text=True,
            timeout=30,
        )
        if result.returncode != 0:
            errors.append(f"tc netem on {dev}: {result.stderr.strip()}")
    if errors:
        _ip("link", "del", host.robot_if)  # removes its peer too
    return "; ".join(errors)


def _tap_link(host: OperatorHost, log_dir: Path, seed: int) -> None:
    """A TAP on each side and the relay between them (:mod:`amber.bench.linkemu`)."""
    host.relay_stats_file = log_dir / f"linkemu-{host.robot_if}.json"
    host.relay = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "amber.bench.linkemu",
            "--tap",
            host.robot_if,
            "--tap",
            host.operator_if,
            "--delay-ms",
            f"{LINK['delay_ms']:g}",
            "--jitter-ms",
            f"{LINK['jitter_ms']:g}",
            "--loss",
            f"{LINK['loss']:g}",
            "--seed",
            str(seed),
            "--stats-file",
            str(host.relay_stats_file),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
    )
    ready = host.relay.stdout.readline() if host.relay.stdout else b""
    if ready.strip() != b"ready":
        err = host.relay.stderr.read().decode(errors="replace") if host.relay.stderr else ""
        host.stop_relay()
        raise RuntimeError(f"the TAP relay did not start: {err.strip()[-300:]}")
    _ip_steps([["link", "set", host.operator_if, "netns", host.namespace]])


@contextlib.contextmanager
def operator_host(
    rng: random.Random, log_dir: Path, netem: Sequence[str] = NETEM
) -> Iterator[OperatorHost]:
    """Make the operator's namespace and the emulated link (netem where the kernel has
    it, else the TAP relay); remove both on exit."""
    tag = f"{rng.randrange(16**6):06x}"
    subnet = f"10.{rng.randrange(100, 250)}.{rng.randrange(256)}"
    host = OperatorHost(f"amber-op-{tag}", f"amr{tag}", f"amo{tag}", f"{subnet}.1", f"{subnet}.2")
    ns = ["netns", "exec", host.namespace, "ip"]
    try:
        _ip_steps([["netns", "add", host.namespace]])
        host.netem_error = _netem_link(host, netem)
        if host.netem_error:
            _tap_link(host, log_dir, rng.randrange(2**31))
            host.emulator = "tap_relay"
        else:
            host.emulator = "netem"
        _ip_steps(
            [
                ["addr", "add", f"{host.robot_ip}/24", "dev", host.robot_if],
                ["link", "set", host.robot_if, "up"],
                [*ns, "addr", "add", f"{host.operator_ip}/24", "dev", host.operator_if],
                [*ns, "link", "set", host.operator_if, "up"],
                [*ns, "link", "set", "lo", "up"],
            ]
        )
        yield host
    finally:
        host.stop_relay()
        _ip("link", "del", host.robot_if)  # removes its peer too (veth; a TAP goes with the relay)
        _ip("netns", "del", host.namespace)


def _still(
    samples: Sequence[tuple[float, float, float, tuple[float, ...]]], start: float, end: float
) -> tuple[float, float]:
    """Largest base displacement (m) and joint change (rad) between samples in [start, end]."""
    window = [s for s in samples if start <= s[0] <= end]
    if len(window) < 2:
        return math.inf, math.inf
    x0, y0, joints0 = window[0][1], window[0][2], window[0][3]
    moved = max(math.hypot(x - x0, y - y0) for _, x, y, _ in window)
    turned = max(
        (abs(a - b) for _, _, _, joints in window for a, b in zip(joints, joints0, strict=False)),
        default=0.0,
    )
    return moved, turned


def network(
    log_dir: Path,
    seed: int,
    timeout_s: float = 1800.0,
    spec: mission.MissionSpec = KILL_SPEC,
    partition_s: float = PARTITION_S,
    *,
    rtf: float = 4.0,
    one_mission: bool = False,
) -> dict[str, Any]:
    """The robot and the operator on two hosts: this namespace and one made for the
    operator, joined by an emulated link (:data:`NETEM`: ``tc netem`` on a veth pair
    where the kernel has netem, else the TAP relay of :mod:`amber.bench.linkemu`;
    ``link_emulator`` says which). ``link_rtt_ms`` are TCP connect times across it.

    The robot's stack runs here (router in this process, also listening on the robot's
    end of the link); the operator's console is ``amber mission start --wait`` in its
    namespace, a Zenoh client of the robot's router (``deploy/MULTI_HOST.md``). The
    mission service runs with ``--require-operator``.

    * ``netem_mission_completed``: a mission started from the operator's side across the
      emulated link completes (the console exits 0) with every planned point stored once.
    * ``partition_recovered``: during a second mission the link is cut for
      ``partition_s`` (robot end down). The mission must pause, the robot (sim ground
      truth, joint states) stand still from :data:`STOP_GRACE_S` after the cut until the
      link returns, and the mission complete after it with every point stored once.

    ``one_mission`` (the integration test, to stay short): the cut happens during the
    first mission, so one mission shows both.
    """
    from amber.processes import launch_pose_file

    why = namespaces_unavailable()
    if why:
        return {"network_skipped": why}
    rng = random.Random(seed)
    results_dir = log_dir / "results"
    log_dir.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    out: dict[str, Any] = {}
    extra = {
        "results_dir": str(results_dir),
        "pose_file": launch_pose_file(log_dir),
        "require_operator": "1",
    }
    try:
        host_cm = operator_host(rng, log_dir)
        host = host_cm.__enter__()
    except RuntimeError as exc:
        return {"network_skipped": f"cannot make the operator's namespace: {exc}"}
    try:
        port = int(free_endpoint().rsplit(":", 1)[1])
        robot_endpoint = f"tcp/{host.robot_ip}:{port}"
        out["link_emulator"] = host.emulator
        out["link_spec"] = " ".join(NETEM)
        if host.netem_error:
            out["netem_error"] = host.netem_error
        rtt = host.round_trips()
        finite = sorted(t for t in rtt if t is not None)
        out.update(
            link_rtt_ms=rtt,
            link_rtt_ms_median=finite[len(finite) // 2] if finite else None,
            link_rtt_failed=sum(t is None for t in rtt),
        )
        with running_stack(
            KILL_SERVICES,
            log_dir,
            robot="relnet",
            rtf=rtf,
            extra=extra,
            listen_extra=[robot_endpoint],
        ) as stack:
            if not stack.wait_all_alive(180.0):
                return {**out, "network_error": "stack did not come alive"}
            truth: Latest[core.Odometry] = Latest()
            joints: Latest[core.JointState] = Latest()
            samples: list[tuple[float, float, float, tuple[float, ...]]] = []

            def on_truth(odom: core.Odometry) -> None:
                truth(odom)
                state = joints.get()
                p = odom.pose.pose.position
                samples.append((time.monotonic(), p.x, p.y, tuple(state.position) if state else ()))

            _subs = [
                subscribe(stack.session, stack.keys.sim_ground_truth, core.Odometry, on_truth),
                subscribe(stack.session, stack.keys.sim_joint_states, core.JointState, joints),
            ]

            def console(mission_id: str) -> tuple[subprocess.Popen[bytes], Path]:
                """The operator's console, started in its namespace."""
                log_path = log_dir / f"console-{mission_id}.log"
                with log_path.open("wb") as log_file:
                    proc = host.run(
                        [
                            sys.executable,
                            "-m",
                            "amber.cli",
                            "mission",
                            "start",
                            "--walls",
                            *[str(w) for w in spec.walls],
                            "--spacing",
                            f"{spec.spacing:g}",
                            *(
                                ["--heights", *[f"{h:g}" for h in spec.heights]]
                                if spec.heights
                                else []
                            ),
                            # --mode is the session's here: the scan mode has its alias
                            "--scan-mode",
                            spec.mode,
                            *([] if spec.followups else ["--no-followups"]),
                            "--id",
                            mission_id,
                            "--wait",
                            "--timeout",
                            f"{timeout_s:g}",
                            "--mode",
                            "client",
                            "--connect",
                            robot_endpoint,
                            "--robot",
                            stack.keys.robot,
                        ],
                        cwd=ROOT,
                        stdout=log_file,
                        stderr=subprocess.STDOUT,
                        stdin=subprocess.DEVNULL,
                        env=dict(os.environ, PYTHONUNBUFFERED="1"),
                        start_new_session=True,
                    )
                return proc, log_path

            def finish(proc: subprocess.Popen[bytes]) -> int | None:
                ended = _supervise_until(stack, lambda: proc.poll() is not None, timeout_s)
                if not ended:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait(10)
                    return None
                return proc.returncode

            def cut_during(mission_id: str) -> dict[str, Any]:
                """Cut the link for ``partition_s`` after a third of the mission's points."""
                watch = MissionWatch(stack, mission_id)
                planned = watch.wait_planned()
                if planned is None:
                    return {"network_error": "the partition mission was not planned"}
                watch.wait_points(max(1, planned // 3), timeout_s)
                cut_at = time.monotonic()
                host.link(up=False)
                paused_during_cut = False
                try:
                    # Waits for the pause (a condition); the cut itself lasts partition_s.
                    while time.monotonic() - cut_at < partition_s:
                        stack.supervisor.poll()
                        paused_during_cut |= watch.poll(lambda p: p.state == "paused")
                        time.sleep(0.5)  # status poll period during the cut
                finally:
                    host.link(up=True)
                restored_at = time.monotonic()
                moved, turned = _still(samples, cut_at + STOP_GRACE_S, restored_at)
                return {
                    "paused": paused_during_cut,
                    "moved": moved,
                    "turned": turned,
                    "states": watch.states,
                }

            def run_mission(prefix: str, cut: bool) -> dict[str, Any]:
                mission_id = f"{prefix}-{uuid.uuid4().hex[:8]}"
                proc, _log = console(mission_id)
                partition = cut_during(mission_id) if cut else {}
                if "network_error" in partition:
                    finish(proc)
                    return partition
                code = finish(proc)
                status = _mission_call(stack, stack.keys.scan_mission_srv_status, mission_id)
                figures = store_figures(results_dir, mission_id, prefix)
                lost = figures.pop("lost_measurements")
                duplicated = figures.pop("duplicated_measurements")
                completed = (
                    code == 0
                    and status is not None
                    and status.state == "completed"
                    and lost == 0
                    and duplicated == 0
                )
                result: dict[str, Any] = {
                    f"{prefix}_mission_id": mission_id,
                    f"{prefix}_console_exit": code,
                    f"{prefix}_mission_state": status.state if status else "unknown",
                    **figures,
                    f"{prefix}_lost_measurements": lost,
                    f"{prefix}_duplicated_measurements": duplicated,
                    f"{prefix}_completed": completed,
                }
                if cut:
                    still = partition["moved"] <= STILL_M and partition["turned"] <= STILL_RAD
                    result.update(
                        partition_s=partition_s,
                        partition_paused=partition["paused"],
                        partition_robot_still=still,
                        partition_moved_m=round(partition["moved"], 4),
                        partition_joints_moved_rad=round(partition["turned"], 4),
                        partition_states_seen=partition["states"],
                        partition_recovered=partition["paused"] and still and completed,
                    )
                return result

            # --- a whole mission across the emulated link (with the cut: one_mission)
            first = run_mission("netem", cut=one_mission)
            out.update(first)
            if "network_error" in first:
                return out
            out["netem_mission_completed"] = first["netem_completed"]
            if not one_mission:
                # --- the same mission with the link cut for partition_s
                out.update(run_mission("partition", cut=True))
        out["link_relay_counters"] = host.stop_relay()
    finally:
        host_cm.__exit__(None, None, None)
    counters = out.get("link_relay_counters") or {}
    frames = sum(counters.get(d, {}).get("frames_in", 0) for d in ("a_to_b", "b_to_a"))
    dropped = sum(counters.get(d, {}).get("dropped", 0) for d in ("a_to_b", "b_to_a"))
    if frames:
        out["link_frames"] = frames
        out["link_loss_observed"] = round(dropped / frames, 4)
    out["network_wall_s"] = round(time.monotonic() - started, 1)
    return out


# ----------------------------------------------------------------- sim restart
#: Wall seconds after the sim is back over which the localised pose is compared with the
#: sim's ground truth (the re-initialised filter must track the robot, not a stale pose).
RESTART_TRACK_S = 15.0
#: Largest localisation error (m) after the restart that counts as re-localised.
RESTART_POSE_ERROR_M = 0.15


def restart_jump_bound_m() -> float:
    """The largest true-pose jump (m) a sim restart may show.

    The restarted sim continues from its last stored state, so the motion since that store
    is lost: at most one save period (:data:`SAVE_PERIOD_S`) plus one ground-truth period
    (the last truth sample seen before the kill may be that much newer), at the base's
    top speed (the DWA's ``max_speed``). With the shipped 0.1 s, 50 Hz and 0.6 m/s:
    0.072 m. A robot standing still shows ~0.
    """
    from amber.services.base_planner.dwa import DwaConfig
    from amber.services.sim.core import SimConfig
    from amber.services.sim.state_file import SAVE_PERIOD_S

    truth_period_s = 1.0 / SimConfig().ground_truth_hz
    return DwaConfig().max_speed * (SAVE_PERIOD_S + truth_period_s)


def sim_restart(
    log_dir: Path,
    seed: int,
    timeout_s: float = 1800.0,
    spec: mission.MissionSpec = KILL_SPEC,
    *,
    rtf: float = 4.0,
) -> dict[str, Any]:
    """kill -9 the sim (the robot's driver) once during a short mission.

    The supervisor restarts it; with its launch's state file (``--state-file``) it
    continues where the robot was (clock, base, arm) in a new odometry epoch.
    Shown: the mission pauses while the sim is away and resumes by itself
    (``sim_restart_paused``, logged states); localisation, not restarted, re-initialises
    from its last pose on the new epoch (its log) and afterwards tracks the robot
    (``sim_restart_pose_error_max_m``: localised vs true pose at the same stamps over
    :data:`RESTART_TRACK_S`); the robot did not jump (``sim_restart_jump_m``, true pose
    before the kill vs after the restart, within :func:`restart_jump_bound_m`); the mission completes with every point stored
    once. ``sim_restart_recovered`` is all of these.
    """
    from amber.processes import launch_pose_file, launch_sim_state_file

    rng = random.Random(seed)
    results_dir = log_dir / "results"
    started = time.monotonic()
    mission_id = f"simrestart-{uuid.uuid4().hex[:8]}"
    out: dict[str, Any] = {"sim_restart_mission_id": mission_id}
    extra = {
        "results_dir": str(results_dir),
        "pose_file": launch_pose_file(log_dir),
        "sim_state_file": launch_sim_state_file(log_dir),
    }
    truth: list[tuple[float, float, float, float]] = []  # (wall, stamp, x, y)
    localised: list[tuple[float, float, float]] = []  # (stamp, x, y)

    def on_truth(odom: core.Odometry) -> None:
        p = odom.pose.pose.position
        truth.append((time.monotonic(), odom.stamp, p.x, p.y))

    def on_pose(pose: core.PoseWithCovariance) -> None:
        p = pose.pose.pose.position
        localised.append((pose.stamp, p.x, p.y))

    with running_stack(KILL_SERVICES, log_dir, robot="relsim", rtf=rtf, extra=extra) as stack:
        if not stack.wait_all_alive(180.0):
            return {**out, "sim_restart_error": "stack did not come alive"}
        _subs = [
            subscribe(stack.session, stack.keys.sim_ground_truth, core.Odometry, on_truth),
            subscribe(
                stack.session, stack.keys.localization_pose, core.PoseWithCovariance, on_pose
            ),
        ]
        watch = MissionWatch(stack, mission_id)
        watch.start(spec)
        planned = watch.wait_planned()
        if planned is None:
            return {**out, "sim_restart_error": "the mission was not planned"}
        watch.wait_points(max(1, planned // 3), timeout_s)
        if watch.ended:
            return {**out, "sim_restart_error": "the mission ended before the restart"}
        delay = rng.uniform(0.0, 4.0)
        _supervise_until(stack, lambda: False, delay)
        sim = stack.supervisor.processes["sim"]
        restarts_before = {n: p.restarts for n, p in stack.supervisor.processes.items()}
        out["sim_restart_points_before"] = watch.done
        before = truth[-1] if truth else None
        assert sim.popen is not None
        with contextlib.suppress(ProcessLookupError):
            os.killpg(sim.popen.pid, signal.SIGKILL)
        killed_at = time.monotonic()
        _supervise_until(stack, lambda: not stack.view.is_alive("sim"), 30.0)
        back = _supervise_until(stack, lambda: bool(stack.view.is_alive("sim")), 180.0)
        back_at = time.monotonic()
        out["sim_restart_back"] = back
        out["sim_restart_back_after_s"] = round(back_at - killed_at, 1)
        _supervise_until(stack, lambda: any(t[0] > back_at for t in truth), 60.0)
        after = next((t for t in truth if t[0] > killed_at), None)
        if before is not None and after is not None:
            out["sim_restart_clock_before_s"] = round(before[1], 2)
            out["sim_restart_clock_after_s"] = round(after[1], 2)
            out["sim_restart_jump_m"] = round(
                math.hypot(after[2] - before[2], after[3] - before[3]), 4
            )
        _supervise_until(stack, lambda: time.monotonic() - back_at >= RESTART_TRACK_S, 60.0)
        tracked_until = time.monotonic()
        finished = watch.wait_ended(timeout_s)
        out["sim_restart_mission_state"] = watch.state
        out["sim_restart_mission_finished"] = finished
        out["sim_restart_service_restarts"] = {
            n: p.restarts - restarts_before[n] for n, p in stack.supervisor.processes.items()
        }
    # Localised vs true pose at (within 20 ms of) the same stamps, over the tracking window.
    window = sorted((t[1], t[2], t[3]) for t in truth if back_at <= t[0] <= tracked_until)
    stamps = [w[0] for w in window]
    errors = []
    for stamp, x, y in localised:
        i = bisect.bisect_left(stamps, stamp)
        near = [j for j in (i - 1, i) if 0 <= j < len(window)]
        if not near:
            continue
        j = min(near, key=lambda k: abs(stamps[k] - stamp))
        if abs(stamps[j] - stamp) <= 0.02:
            errors.append(math.hypot(x - window[j][1], y - window[j][2]))
    out["sim_restart_pose_samples"] = len(errors)
    out["sim_restart_pose_error_max_m"] = round(max(errors), 4) if errors else None
    loc_log = (log_dir / "localization.log").read_text(errors="replace")
    out["sim_restart_localization_reinitialised"] = (
        "odometry restarted: re-initialising from the last pose" in loc_log
    )
    sim_log = (log_dir / "sim.log").read_text(errors="replace")
    out["sim_restart_from_stored_state"] = "restarted from the stored state" in sim_log
    logged = mission_log_states(log_dir / "scan_mission.log", mission_id)
    out["sim_restart_logged_states"] = logged
    out["sim_restart_paused"] = "paused" in logged
    figures = store_figures(results_dir, mission_id, "sim_restart")
    out.update(figures)
    restarts = out["sim_restart_service_restarts"]
    out["sim_restart_recovered"] = bool(
        back
        and out["sim_restart_from_stored_state"]
        and out["sim_restart_localization_reinitialised"]
        and restarts.get("sim") == 1
        and all(v == 0 for n, v in restarts.items() if n != "sim")
        and out.get("sim_restart_jump_m", math.inf) <= restart_jump_bound_m()
        and errors
        and max(errors) <= RESTART_POSE_ERROR_M
        and out["sim_restart_paused"]
        and out["sim_restart_mission_state"] == "completed"
        and figures["lost_measurements"] == 0
        and figures["duplicated_measurements"] == 0
        and figures["sim_restart_fault_rows"] == 0
    )
    out["sim_restart_wall_s"] = round(time.monotonic() - started, 1)
    return out


# ------------------------------------------------------------------- full disk
#: Size of the tmpfs the full-disk phase puts the results directory on.
DISK_SIZE = "16m"
#: Chunk the filler file grows by until the file system is full, bytes.
FILL_CHUNK = 64 * 1024


def mount_namespace_unavailable() -> str:
    """Why a private mount namespace with a tmpfs cannot be made here ("" if it can)."""
    if os.geteuid() != 0:
        return "mounting a tmpfs needs root (CI runs as root)"
    if shutil.which("unshare") is None:
        return "unshare (util-linux) is not installed"
    return ""


def fill_disk(path: Path) -> int:
    """Grow ``path`` until its file system is full (ENOSPC); returns the bytes written."""
    written = 0
    chunk = b"\0" * FILL_CHUNK
    with path.open("wb", buffering=0) as filler:
        while True:
            try:
                written += filler.write(chunk) or 0
            except OSError as exc:
                if exc.errno != errno.ENOSPC:
                    raise
                break
    # The last partial chunk: fill to the last byte.
    with path.open("ab", buffering=0) as filler:
        for size in (4096, 512, 1):
            while True:
                try:
                    written += filler.write(b"\0" * size) or 0
                except OSError:
                    break
    return written


def disk_full(
    log_dir: Path,
    seed: int,
    timeout_s: float = 1800.0,
    spec: mission.MissionSpec = KILL_SPEC,
    *,
    rtf: float = 4.0,
) -> dict[str, Any]:
    """The results directory on a small tmpfs that fills during a mission.

    Runs in a private mount namespace (``unshare --mount``: the tmpfs is visible to this
    phase's processes only and vanishes with them). After a third of the mission's
    points the tmpfs is filled to the last byte. Shown: the mission stops ``failed``
    with code ``disk_full`` and a detail naming the directory and its file system
    (``disk_full_error``); ``PRAGMA integrity_check`` of the store is ``ok``; after the
    filler is removed, ``resume`` completes the mission with every planned point stored
    once. ``disk_full_clean_error`` is all of these.
    """
    why = mount_namespace_unavailable()
    if why:
        return {"disk_full_skipped": why}
    log_dir.mkdir(parents=True, exist_ok=True)
    code = (
        "import json, sys\n"
        "from pathlib import Path\n"
        "from amber.bench.reliability import _disk_full_inside\n"
        "from amber.common.messages.mission import MissionSpec\n"
        "import msgspec\n"
        "spec = msgspec.json.decode(sys.argv[5].encode(), type=MissionSpec)\n"
        "print('RESULT ' + json.dumps(_disk_full_inside(Path(sys.argv[1]), int(sys.argv[2]),"
        " float(sys.argv[3]), spec, rtf=float(sys.argv[4]))), flush=True)\n"
    )
    argv = [
        "unshare",
        "--mount",
        "--propagation",
        "private",
        "--",
        sys.executable,
        "-c",
        code,
        str(log_dir),
        str(seed),
        f"{timeout_s:g}",
        f"{rtf:g}",
        msgspec.json.encode(spec).decode(),
    ]
    result = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, check=False)
    for line in result.stdout.splitlines():
        if line.startswith("RESULT "):
            return dict(json.loads(line.removeprefix("RESULT ")))
    if "unshare" in result.stderr and result.returncode != 0 and "RESULT" not in result.stdout:
        tail = result.stderr.strip()[-400:]
        if "Operation not permitted" in tail:
            return {"disk_full_skipped": f"cannot make a mount namespace: {tail}"}
    return {"disk_full_error": f"phase exited {result.returncode}: {result.stderr.strip()[-800:]}"}


def _disk_full_inside(
    log_dir: Path, seed: int, timeout_s: float, spec: mission.MissionSpec, *, rtf: float
) -> dict[str, Any]:
    """The full-disk phase's body, run inside its private mount namespace."""
    import sqlite3

    from amber.processes import launch_pose_file
    from amber.services.scan_mission.service import STORE_NAME

    started = time.monotonic()
    disk = log_dir / "disk"
    disk.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={DISK_SIZE}", "amber-results", str(disk)],
        capture_output=True,
        text=True,
        check=False,
    )
    if mounted.returncode != 0:
        return {"disk_full_skipped": f"cannot mount a tmpfs: {mounted.stderr.strip()}"}
    results_dir = disk / "results"
    mission_id = f"disk-{uuid.uuid4().hex[:8]}"
    out: dict[str, Any] = {"disk_full_mission_id": mission_id, "disk_size": DISK_SIZE}
    extra = {"results_dir": str(results_dir), "pose_file": launch_pose_file(log_dir)}
    filler = disk / "filler"
    with running_stack(KILL_SERVICES, log_dir, robot="reldisk", rtf=rtf, extra=extra) as stack:
        if not stack.wait_all_alive(180.0):
            return {**out, "disk_full_error": "stack did not come alive"}
        watch = MissionWatch(stack, mission_id)
        watch.start(spec)
        planned = watch.wait_planned()
        if planned is None:
            return {**out, "disk_full_error": "the mission was not planned"}
        watch.wait_points(max(1, planned // 3), timeout_s)
        out["disk_full_points_before_fill"] = watch.done
        out["disk_filled_bytes"] = fill_disk(filler)
        filled_at = time.monotonic()
        stopped = watch.wait_ended(timeout_s)
        status = watch.latest
        out["disk_full_stop_after_s"] = round(time.monotonic() - filled_at, 1)
        out["disk_full_state"] = status.state if status else "unknown"
        out["disk_full_error_code"] = status.error_code if status else ""
        out["disk_full_detail"] = status.detail if status else ""
        out["disk_full_points_at_stop"] = status.points.done if status else -1
        named = (
            str(disk.resolve()) in out["disk_full_detail"] and "tmpfs" in out["disk_full_detail"]
        )
        out["disk_full_error"] = bool(
            stopped
            and status is not None
            and status.state == "failed"
            and status.error_code == "disk_full"
            and named
        )
        # The store on the full disk, read-only (the service still holds it open).
        with contextlib.closing(
            sqlite3.connect(f"file:{results_dir / STORE_NAME}?mode=ro", uri=True)
        ) as db:
            out["disk_full_integrity"] = str(db.execute("PRAGMA integrity_check").fetchone()[0])
            out["disk_full_rows_at_stop"] = int(
                db.execute(
                    "SELECT COUNT(*) FROM measurements WHERE mission_id = ?", (mission_id,)
                ).fetchone()[0]
            )
        filler.unlink()
        resumed = watch.call(stack.keys.scan_mission_srv_resume, timeout=30.0)
        out["disk_full_resumed"] = resumed is not None
        # running again (the failed state was only held in memory), then to its end
        finished = (
            resumed is not None
            and watch.wait(lambda p: p.state not in END_STATES, 60.0)
            and watch.wait_ended(timeout_s)
        )
        out["disk_full_resume_state"] = watch.state if finished else "unknown"
        report = results_dir / mission_id / "report.html"
        out["disk_full_report_written"] = _supervise_until(
            stack, lambda: report.exists() and report.stat().st_size > 0, 300.0
        )
    figures = store_figures(results_dir, mission_id, "disk_full")
    out.update(figures)
    out["disk_full_clean_error"] = bool(
        out["disk_full_error"]
        and out["disk_full_integrity"] == "ok"
        and out["disk_full_resume_state"] == "completed"
        and figures["lost_measurements"] == 0
        and figures["duplicated_measurements"] == 0
    )
    subprocess.run(["umount", str(disk)], capture_output=True, check=False)
    out["disk_full_wall_s"] = round(time.monotonic() - started, 1)
    return out


# ------------------------------------------------------------------------ soak
#: The soak's mission: every wall of default_room swept at two heights (cells every
#: 0.5 m), no follow-ups. A whole room (every wall, every station, the base around the
#: room) but coarser than the mission's defaults (rows 0.1 m apart across the band, then
#: follow-ups): three default whole-room missions under one stack take ≥ 30 min even on a
#: quiet machine (``--soak-heights`` alone and ``--soak-followups`` run them). The detector
#: stays 0.2 m from the wall (the mission's default 0.12): at 0.12 m the first whole-room
#: soak mission ended in an arm contact with a wall in both modes (docs/BENCHMARKS.md).
SOAK_SPEC = mission.MissionSpec(
    walls="all",
    spacing=0.5,
    heights=[0.8, 1.2],
    mode="sweep",
    standoff=0.2,
    followups=False,
    name="soak",
)
#: Largest RSS growth of any service between the end of the first and the last mission.
SOAK_RSS_GROWTH_TARGET = 0.10


def process_resources(pid: int) -> dict[str, int]:
    """RSS (kB), open file descriptors and threads of ``pid`` (from ``/proc``)."""
    fields: dict[str, int] = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        name, _, value = line.partition(":")
        if name in ("VmRSS", "Threads"):
            fields[name] = int(value.split()[0])
    return {
        "rss_kb": fields.get("VmRSS", 0),
        "threads": fields.get("Threads", 0),
        "fds": len(list(Path(f"/proc/{pid}/fd").iterdir())),
    }


def soak(
    log_dir: Path,
    missions: int = 3,
    spec: mission.MissionSpec = SOAK_SPEC,
    timeout_s: float = 7200.0,
    *,
    services: Sequence[str] | None = None,
    rtf: float = 4.0,
) -> dict[str, Any]:
    """``missions`` missions back to back under one supervised stack (as ``amber up``:
    ``services`` default to every available one, the mapping service included).

    After each mission ends and its report is written, every service's RSS, open fds
    and threads are read from ``/proc``. ``soak_rss_growth`` is each service's relative
    RSS growth from the end of the first mission to the end of the last,
    ``soak_rss_growth_max`` the largest (target ≤ :data:`SOAK_RSS_GROWTH_TARGET`);
    ``soak_fd_growth`` / ``soak_thread_growth`` each service's absolute growth of fds
    and threads over the same span (target 0), ``..._max`` the largest. A service
    restart during the soak would reset its figures, so restarts are reported too.
    """
    from amber.processes import available_processes, launch_pose_file

    if services is None:
        services = [p.name for p in available_processes()]
    results_dir = log_dir / "results"
    started = time.monotonic()
    extra = {"results_dir": str(results_dir), "pose_file": launch_pose_file(log_dir)}
    out: dict[str, Any] = {"soak_spec": msgspec.to_builtins(spec), "soak_services": list(services)}
    samples: list[dict[str, dict[str, int]]] = []
    mission_ids: list[str] = []
    mission_wall_s: list[float] = []
    ends: list[dict[str, str]] = []
    completed = 0
    reports = 0
    with running_stack(services, log_dir, robot="relsoak", rtf=rtf, extra=extra) as stack:
        if not stack.wait_all_alive(180.0):
            return {**out, "soak_error": "stack did not come alive"}
        for _ in range(missions):
            mission_started = time.monotonic()
            mission_id = f"soak-{uuid.uuid4().hex[:8]}"
            mission_ids.append(mission_id)
            watch = MissionWatch(stack, mission_id)
            watch.start(spec)
            if not watch.wait_ended(timeout_s):
                out["soak_error"] = f"mission {mission_id} did not end"
                break
            completed += watch.state == "completed"
            ends.append(
                {"state": watch.state, "detail": watch.latest.detail if watch.latest else ""}
            )
            # The end of a mission includes its report (written after the final state):
            # sampling before it would count the report's first use of matplotlib as growth.
            page = results_dir / mission_id / "report.html"

            def written(path: Path = page) -> bool:
                return path.exists() and path.stat().st_size > 0

            reports += _supervise_until(stack, written, 600.0)
            mission_wall_s.append(round(time.monotonic() - mission_started, 1))
            sample: dict[str, dict[str, int]] = {}
            for name, proc in stack.supervisor.processes.items():
                if proc.popen is not None:
                    with contextlib.suppress(OSError):
                        sample[name] = process_resources(proc.popen.pid)
            samples.append(sample)
        restarts = {n: p.restarts for n, p in stack.supervisor.processes.items()}
    lost = duplicated = 0
    points: list[dict[str, int]] = []
    for mission_id in mission_ids:
        figures = store_figures(results_dir, mission_id, "soak")
        lost += figures["lost_measurements"]
        duplicated += figures["duplicated_measurements"]
        points.append(
            {
                "planned": figures["soak_points_planned"],
                "measured": figures["soak_points_measured"],
                "unreachable": figures["soak_points_unreachable"],
                "skipped": figures["soak_points_skipped"],
            }
        )
    out.update(
        soak_missions=completed,
        soak_missions_attempted=missions,
        soak_reports=reports,
        soak_mission_ends=ends,
        soak_mission_wall_s=mission_wall_s,
        soak_mission_points=points,
        soak_samples=samples,
        soak_restarts=restarts,
        soak_lost_measurements=lost,
        soak_duplicated_measurements=duplicated,
    )
    out.update(soak_growth(samples))
    out["soak_wall_s"] = round(time.monotonic() - started, 1)
    return out


def soak_growth(samples: Sequence[dict[str, dict[str, int]]]) -> dict[str, Any]:
    """Per-service growth from the first sample to the last: RSS relative, fds and threads
    absolute, each with its largest over the services (empty with fewer than 2 samples)."""
    if len(samples) < 2:
        return {}
    first, final = samples[0], samples[-1]
    names = [n for n in first if n in final]
    rss = {n: round(final[n]["rss_kb"] / first[n]["rss_kb"] - 1.0, 4) for n in names}
    fds = {n: final[n]["fds"] - first[n]["fds"] for n in names}
    threads = {n: final[n]["threads"] - first[n]["threads"] for n in names}
    return {
        "soak_rss_growth": rss,
        "soak_rss_growth_max": max(rss.values(), default=None),
        "soak_rss_growth_target": SOAK_RSS_GROWTH_TARGET,
        "soak_fd_growth": fds,
        "soak_fd_growth_max": max(fds.values(), default=None),
        "soak_thread_growth": threads,
        "soak_thread_growth_max": max(threads.values(), default=None),
    }


# ----------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None) -> int:
    """``amber bench reliability``."""
    from amber.common.clock import RTF_MAX, parse_real_time_factor
    from amber.processes import available_processes

    parser = argparse.ArgumentParser(prog="amber bench reliability", description=__doc__)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--fuzz-inputs", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--concurrency", type=int, default=32, help="fuzz queries in flight")
    parser.add_argument(
        "--services",
        default="sim,localization,base_planner,arm_planner",
        help="services fuzzed (the mission is not ready yet)",
    )
    parser.add_argument("--cycles", type=int, default=20)
    parser.add_argument(
        "--cycle-services", help="services of the stack cycles (default: every available)"
    )
    parser.add_argument("--log-dir", type=Path, default=Path("logs/bench_reliability"))
    parser.add_argument("--soak-missions", type=int, default=3, help="missions in the soak")
    parser.add_argument(
        "--soak-spacing", type=float, default=SOAK_SPEC.spacing, help="soak missions' spacing, m"
    )
    parser.add_argument(
        "--soak-heights",
        type=float,
        nargs="*",
        default=SOAK_SPEC.heights,
        help="soak missions' rows, m (`--soak-heights` alone: the mission's default rows)",
    )
    parser.add_argument("--soak-mode", choices=("stop", "sweep", "drive"), default=SOAK_SPEC.mode)
    parser.add_argument(
        "--soak-standoff",
        type=float,
        default=SOAK_SPEC.standoff,
        help="soak missions' detector-to-wall distance, m",
    )
    parser.add_argument(
        "--soak-followups",
        action=argparse.BooleanOptionalAction,
        default=SOAK_SPEC.followups,
        help="follow-up scans in the soak missions",
    )
    parser.add_argument(
        "--soak-rtf",
        type=parse_real_time_factor,
        default=RTF_MAX,
        help="the sim's real-time factor in the soak (default `max`, adaptive, as `amber demo`)",
    )
    parser.add_argument(
        "--skip",
        default="",
        help="comma list of kills,router,network,disk,simrestart,soak,fuzz,security,cycles to skip",
    )
    args = parser.parse_args(list(argv) if argv is not None else None)
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    available = [spec.name for spec in available_processes()]
    services = [s for s in args.services.split(",") if s in available]
    cycle_services = (
        [s for s in args.cycle_services.split(",") if s in available]
        if args.cycle_services
        else available
    )
    started = time.monotonic()
    report: dict[str, Any] = {}
    totals = {"lost_measurements": 0, "duplicated_measurements": 0}

    def add_mission_phase(prefix: str, figures: dict[str, Any]) -> None:
        """Phase figures, with its lost/duplicated counts prefixed and added to the totals."""
        for name in totals:
            if name in figures:
                count = figures.pop(name)
                report[f"{prefix}_{name}"] = count
                totals[name] += count
        report.update(figures)

    if "kills" not in skip:
        add_mission_phase("kill", kills(args.log_dir / "kills", args.seed))
    if "router" not in skip:
        add_mission_phase("router", router_failure(args.log_dir / "router", args.seed))
    if "network" not in skip:
        net = network(args.log_dir / "network", args.seed)
        for name in totals:
            for phase in ("netem", "partition"):
                totals[name] += net.get(f"{phase}_{name}", 0)
        report.update(net)
    if "simrestart" not in skip:
        add_mission_phase("sim_restart", sim_restart(args.log_dir / "simrestart", args.seed))
    if "disk" not in skip:
        add_mission_phase("disk_full", disk_full(args.log_dir / "disk", args.seed))
    if "soak" not in skip:
        spec = msgspec.structs.replace(
            SOAK_SPEC,
            spacing=args.soak_spacing,
            heights=args.soak_heights or None,
            mode=args.soak_mode,
            standoff=args.soak_standoff,
            followups=args.soak_followups,
        )
        figures = soak(args.log_dir / "soak", args.soak_missions, spec, rtf=args.soak_rtf)
        for name in totals:
            totals[name] += figures.get(f"soak_{name}", 0)
        report.update(figures)
    if "fuzz" not in skip:
        with running_stack(services, args.log_dir / "fuzz", robot="relfuzz") as stack:
            if not stack.wait_all_alive(120.0):
                report["fuzz_error"] = "stack did not come alive"
            else:
                result = fuzz(stack, services, args.fuzz_inputs, args.seed, args.concurrency)
                report.update(
                    fuzz_inputs=result.inputs,
                    fuzz_crashes=result.crashes,
                    fuzz_queries=result.queries,
                    fuzz_puts=result.puts,
                    fuzz_error_replies=result.error_replies,
                    fuzz_ok_replies=result.ok_replies,
                    fuzz_no_reply=result.no_reply,
                    fuzz_no_reply_keys=dict(result.no_reply_keys),
                    fuzz_error_codes=dict(result.error_codes),
                    fuzz_dead_services=result.dead_services,
                    fuzz_unresponsive_services=result.unresponsive_services,
                    fuzz_robot_moved_m=round(result.robot_moved_m, 6),
                    fuzz_keys=len(result.per_key),
                    fuzz_skipped_keys=result.skipped_keys,
                    fuzz_never_served_keys=result.never_served,
                    fuzz_wait_served_s=round(result.ready_s, 1),
                    fuzz_services=services,
                    fuzz_wall_s=round(result.duration_s, 1),
                )
    if "security" not in skip:
        report.update(security(args.log_dir / "security"))
    if "cycles" not in skip:
        report.update(stack_cycles(cycle_services, args.cycles, args.log_dir / "cycles"))
    # Over every mission phase of the bench that ran.
    report.update(totals)
    report["wall_s"] = round(time.monotonic() - started, 1)
    if args.json:
        print(json.dumps(report))
    else:
        for key, value in report.items():
            print(f"{key:28s} {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
