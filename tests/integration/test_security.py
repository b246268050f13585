"""The secure deployment: authentication and the default-deny ACL of deploy/secure/.

A denied message looks like "nobody there" to the sender (docs/ARCHITECTURE.md, Library facts), so every denial is
checked on the server side: the sim's ground truth (robot did not move) and its clock
(pause request not applied), observed from the router's own session, which the ACL does
not police.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh
from conftest import ROOT, free_port

from amber.cli import open_router_session, read_credentials
from amber.common.bus import Latest, TypedPublisher, call, subscribe
from amber.common.errors import ConfigError, ServiceUnavailable
from amber.common.keys import Keys
from amber.common.messages.core import Clock, ControlReply, ControlRequest, Odometry, Twist
from amber.common.session import SessionOptions, open_session

SECURE = ROOT / "deploy" / "secure"
CREDENTIALS = read_credentials(SECURE / "credentials.txt")
KEYS = Keys("amber")  # the ACL names the `amber/` prefix


class SecureStack:
    """The secure router (in this process) and a secured sim client."""

    def __init__(self, router: zenoh.Session, endpoint: str, sim: subprocess.Popen[bytes]):
        self.router = router
        self.endpoint = endpoint
        self.sim = sim
        self.truth: Latest[Odometry] = Latest()
        self.clock: Latest[Clock] = Latest()
        self._subs = [
            subscribe(router, KEYS.sim_ground_truth, Odometry, self.truth),
            subscribe(router, KEYS.sim_clock, Clock, self.clock),
        ]

    def client(self, user: str | None, password: str | None = None) -> SessionOptions:
        """Client options for ``user`` (its real password unless one is given)."""
        if user is not None and password is None:
            password = CREDENTIALS[user]
        return SessionOptions(mode="client", connect=[self.endpoint], user=user, password=password)

    def sim_time(self) -> float:
        return self.clock.wait(timeout=10.0).stamp

    def wait_sim_time(self, t: float, timeout: float = 30.0) -> None:
        self.clock.wait(lambda c: c.stamp >= t, timeout=timeout)

    def xy(self) -> tuple[float, float]:
        pose = self.truth.wait(timeout=10.0).pose.pose.position
        return pose.x, pose.y


@pytest.fixture(scope="module")
def secure(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SecureStack]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    options = SessionOptions(config=SECURE / "router.json5", mode="router", listen=[endpoint])
    log_path = tmp_path_factory.mktemp("secure") / "sim.log"
    with open_router_session(options) as router, log_path.open("wb") as log_file:
        sim = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "amber.cli",
                "service",
                "sim",
                "--mode",
                "client",
                "--connect",
                endpoint,
                "--user",
                "sim",
                "--world",
                "worlds/default_room.toml",
                "--rtf",
                "2",
                "--noiseless",
            ],
            cwd=ROOT,
            stdout=log_file,
            stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1", AMBER_PASSWORD=CREDENTIALS["sim"]),
            start_new_session=True,
        )
        stack = SecureStack(router, endpoint, sim)
        try:
            try:
                stack.clock.wait(timeout=60.0)
            except ServiceUnavailable:
                raise AssertionError(
                    f"secured sim never ran:\n{log_path.read_text()[-3000:]}"
                ) from None
            yield stack
        finally:
            os.killpg(sim.pid, signal.SIGTERM)
            try:
                sim.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(sim.pid, signal.SIGKILL)
                sim.wait(5)


def drive_for(
    stack: SecureStack, publish: Callable[[Twist], None], sim_seconds: float
) -> tuple[float, float]:
    """Publish forward commands at ~20 Hz (wall) for ``sim_seconds``; ground-truth Δx, Δy."""
    x0, y0 = stack.xy()
    end = stack.sim_time() + sim_seconds
    while stack.sim_time() < end:
        publish(Twist(linear_x=0.3, angular_z=0.0))
        time.sleep(0.05)  # command period of a real controller, not a wait for a condition
    # Let the watchdog brake the base so the next test starts at rest.
    stack.wait_sim_time(stack.sim_time() + 1.5)
    x1, y1 = stack.xy()
    return x1 - x0, y1 - y0


def test_client_without_credentials_cannot_connect(secure: SecureStack) -> None:
    with pytest.raises(ConfigError), open_session(secure.client(None)):
        pass
    with pytest.raises(ConfigError), open_session(secure.client("operator", "not-the-password")):
        pass
    with open_session(secure.client("viewer")) as session:  # the control: real creds work
        assert session.zid()


def test_viewer_cannot_move_the_robot_but_the_base_planner_can(secure: SecureStack) -> None:
    with open_session(secure.client("viewer")) as viewer:
        seen: Latest[Clock] = Latest()
        _sub = subscribe(viewer, KEYS.sim_clock, Clock, seen)
        seen.wait(timeout=10.0)  # the viewer may subscribe
        publisher = TypedPublisher(viewer, KEYS.sim_cmd_base_velocity, Twist)
        dx, dy = drive_for(secure, publisher.put, 2.0)
    assert abs(dx) < 1e-3 and abs(dy) < 1e-3, f"viewer moved the robot by ({dx}, {dy}) m"

    with open_session(secure.client("base_planner")) as planner:
        publisher = TypedPublisher(planner, KEYS.sim_cmd_base_velocity, Twist)
        dx, dy = drive_for(secure, publisher.put, 2.0)
    assert (dx * dx + dy * dy) ** 0.5 > 0.2, f"base_planner did not move the robot ({dx}, {dy})"


@pytest.mark.parametrize("user", ["viewer", "localization"])
def test_denied_query_gets_no_reply_and_changes_nothing(secure: SecureStack, user: str) -> None:
    with open_session(secure.client(user)) as session, pytest.raises(ServiceUnavailable):
        call(
            session,
            KEYS.sim_srv_control,
            ControlRequest(command="pause"),
            ControlReply,
            timeout=2.0,
        )
    # Server side: the sim was not paused; its clock kept running.
    t0 = secure.sim_time()
    clock = secure.clock.wait(lambda c: c.stamp > t0 + 0.5, timeout=10.0)
    assert not clock.paused


def test_operator_may_pause_and_resume_the_sim(secure: SecureStack) -> None:
    with open_session(secure.client("operator")) as session:
        reply = call(
            session,
            KEYS.sim_srv_control,
            ControlRequest(command="pause"),
            ControlReply,
            timeout=5.0,
        )
        assert reply.paused
        secure.clock.wait(lambda c: c.paused, timeout=5.0)  # server side: it is paused
        reply = call(
            session,
            KEYS.sim_srv_control,
            ControlRequest(command="resume"),
            ControlReply,
            timeout=5.0,
        )
        assert not reply.paused
    secure.clock.wait(lambda c: not c.paused, timeout=5.0)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")
def test_tls_option_accepts_clients_that_trust_the_ca_only(tmp_path: Path) -> None:
    subprocess.run(
        ["sh", str(SECURE / "gen_tls.sh"), str(tmp_path), "localhost", "127.0.0.1"],
        check=True,
        capture_output=True,
        timeout=60,
    )
    endpoint = f"tls/localhost:{free_port()}"
    # The secure router plus the TLS snippet of docs/SECURITY.md.
    config = tmp_path / "router-tls.json5"
    config.write_text(
        (SECURE / "router.json5")
        .read_text()
        .replace(
            'dictionary_file: "credentials.txt"', f'dictionary_file: "{SECURE}/credentials.txt"'
        )
        .replace(
            "link: { tx: { lease: 3000 } },",
            "link: { tx: { lease: 3000 }, tls: { listen_certificate: "
            f'"{tmp_path}/router.pem", listen_private_key: "{tmp_path}/router.key" }} }},',
        )
    )
    options = SessionOptions(config=config, mode="router", listen=[endpoint])
    with open_router_session(options):
        trusted = tmp_path / "viewer-tls.json5"
        trusted.write_text(
            "{ mode: 'client', connect: { endpoints: ['" + endpoint + "'] },"
            " scouting: { multicast: { enabled: false } },"
            " transport: { auth: { usrpwd: { user: 'viewer', password: '"
            + CREDENTIALS["viewer"]
            + "' } }, link: { tls: { root_ca_certificate: '"
            + str(tmp_path / "ca.pem")
            + "' } } } }"
        )
        with open_session(SessionOptions(config=trusted)) as session:
            assert session.zid()
        untrusting = SessionOptions(
            mode="client", connect=[endpoint], user="viewer", password=CREDENTIALS["viewer"]
        )
        # Same credentials, but the client does not trust the CA.
        with pytest.raises(ConfigError), open_session(untrusting):
            pass


def processes_connected_to(endpoint: str) -> list[int]:
    """PIDs whose command line names ``endpoint`` (services started for it)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError):
                if endpoint.encode() in (entry / "cmdline").read_bytes():
                    found.append(int(entry.name))
    return found


def test_amber_up_secure_runs_the_stack_as_authenticated_clients(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    up = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "amber.cli",
            "up",
            "--secure",
            "deploy/secure",
            "--listen",
            endpoint,
            "--only",
            "sim",
            "--log-dir",
            str(tmp_path),
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        viewer = SessionOptions(
            mode="client", connect=[endpoint], user="viewer", password=CREDENTIALS["viewer"]
        )
        deadline = time.monotonic() + 90
        while True:
            assert up.poll() is None, (tmp_path / "sim.log").read_text()[-2000:]
            try:
                with open_session(viewer) as session:
                    clock: Latest[Clock] = Latest()
                    _sub = subscribe(session, KEYS.sim_clock, Clock, clock)
                    clock.wait(timeout=5.0)  # the secured sim runs and the viewer sees it
                    break
            except (ConfigError, ServiceUnavailable):
                assert time.monotonic() < deadline, "secure stack never came up"
                time.sleep(0.2)  # retry period while the router and sim start
        with (
            pytest.raises(ConfigError),
            open_session(SessionOptions(mode="client", connect=[endpoint])),
        ):
            pass
    finally:
        os.killpg(up.pid, signal.SIGTERM)
        up.wait(30)
    assert up.returncode == 0
    assert processes_connected_to(endpoint) == []


def test_only_the_operator_may_hold_a_console_token(secure: SecureStack) -> None:
    """scan_mission --require-operator trusts a console token: the viewer cannot forge one."""
    import threading

    seen: set[str] = set()
    arrived = threading.Event()

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            seen.add(str(sample.key_expr))
            arrived.set()

    with (
        open_session(secure.client("scan_mission")) as mission,
        open_session(secure.client("viewer")) as viewer,
        open_session(secure.client("operator")) as operator,
    ):
        _sub = mission.liveliness().declare_subscriber(
            "amber/operator/*/console", on_token, history=True
        )
        _forged = viewer.liveliness().declare_token("amber/operator/forged/console")
        _console = operator.liveliness().declare_token("amber/operator/c1/console")
        assert arrived.wait(10.0)
        # the viewer's token was declared first: had the router passed it, it would be here
        secure.wait_sim_time(secure.sim_time() + 1.0)
        assert seen == {"amber/operator/c1/console"}


def test_mapping_runs_as_its_own_user_and_only_the_operator_saves(
    secure: SecureStack, tmp_path: Path
) -> None:
    """The secured mapping service reads scan/odom and publishes its pose and map; anyone
    may read the map, but only the operator may make it write a file."""
    from amber.common.messages.core import OccupancyGrid, PoseWithCovariance
    from amber.common.messages.mapping import SaveMapReply, SaveMapRequest

    poses: Latest[PoseWithCovariance] = Latest()
    maps: Latest[OccupancyGrid] = Latest()
    _subs = [
        subscribe(secure.router, KEYS.mapping_pose, PoseWithCovariance, poses),
        subscribe(secure.router, KEYS.mapping_map, OccupancyGrid, maps),
    ]
    log_path = tmp_path / "mapping.log"
    with log_path.open("wb") as log_file:
        mapping = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "amber.cli",
                "service",
                "mapping",
                "--mode",
                "client",
                "--connect",
                secure.endpoint,
                "--user",
                "mapping",
                "--initial-pose",
                "3.0",
                "2.5",
                "0.0",
            ],
            cwd=ROOT,
            stdout=log_file,
            stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1", AMBER_PASSWORD=CREDENTIALS["mapping"]),
            start_new_session=True,
        )
        try:
            try:
                # it received scans and odometry and published its pose and map
                first = maps.wait(timeout=60.0)
                # the pose of a later scan: the node holds that map for queries by then
                poses.wait(lambda p: p.stamp > first.stamp, timeout=10.0)
            except ServiceUnavailable:
                raise AssertionError(
                    f"secured mapping never published:\n{log_path.read_text()[-3000:]}"
                ) from None
            with open_session(secure.client("viewer")) as viewer:
                grid = call(viewer, KEYS.mapping_srv_map, None, OccupancyGrid, timeout=10.0)
                assert grid.info.width > 0 and grid.frame_id == "map"
                denied = tmp_path / "viewer.yaml"
                with pytest.raises(ServiceUnavailable):
                    call(
                        viewer,
                        KEYS.mapping_srv_save,
                        SaveMapRequest(path=str(denied)),
                        SaveMapReply,
                        timeout=2.0,
                    )
                assert not denied.exists()
            with open_session(secure.client("operator")) as operator:
                saved = tmp_path / "operator.yaml"
                call(
                    operator,
                    KEYS.mapping_srv_save,
                    SaveMapRequest(path=str(saved)),
                    SaveMapReply,
                    timeout=30.0,
                )
                assert saved.is_file()
        finally:
            os.killpg(mapping.pid, signal.SIGTERM)
            try:
                mapping.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(mapping.pid, signal.SIGKILL)
                mapping.wait(5)
