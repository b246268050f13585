"""``amber console``: its API and live WebSocket over a real stack, and its refusals.

The console's hub runs in the test process on its own Zenoh client session (as
``amber console`` does); the web app is driven with Starlette's TestClient. The mission
service, the sim and localisation are real processes. On the secure stack every refusal
is checked on the server side: the mission service's own list shows no mission started
by a refused request.
"""

from __future__ import annotations

import base64
import io
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh
from conftest import ROOT, Stack, free_port
from PIL import Image
from starlette.testclient import TestClient

from amber.cli import open_router_session, read_credentials
from amber.common.bus import TypedPublisher, call
from amber.common.keys import Keys
from amber.common.messages.mission import (
    ListRequest,
    MeasurementRecord,
    MissionListing,
)
from amber.common.occupancy import load_map
from amber.common.session import SessionOptions, open_session
from amber.console.app import create_app
from amber.console.hub import ConsoleConfig, ConsoleHub

SECURE = ROOT / "deploy" / "secure"
CREDENTIALS = read_credentials(SECURE / "credentials.txt")
SPEC = {"walls": [1], "spacing": 0.5, "heights": [0.9], "followups": False}


def basic(user: str, password: str) -> dict[str, str]:
    """An HTTP Basic ``Authorization`` header."""
    token = base64.b64encode(f"{user}:{password}".encode()).decode()
    return {"Authorization": f"Basic {token}"}


def receive_until(ws: Any, kind: str, predicate: Any = None, limit: int = 2000) -> dict[str, Any]:
    """Read events until one of ``kind`` (matching ``predicate``) arrives."""
    for _ in range(limit):
        event: dict[str, Any] = ws.receive_json()
        if event["type"] == kind and (predicate is None or predicate(event)):
            return event
    raise AssertionError(f"no {kind} event in {limit} events")


def mission_ids(session: zenoh.Session, keys: Keys) -> dict[str, str]:
    """Mission id → state, as the mission service itself lists them."""
    listing = call(session, keys.scan_mission_srv_list, ListRequest(), MissionListing, timeout=10)
    return {m.mission_id: m.state for m in listing.missions}


def test_console_api_and_live_events(stack: Stack, tmp_path: Path) -> None:
    stack.start("sim", "--world", "worlds/default_room.toml", "--rtf", "2")
    stack.start(
        "localization", "--map", "maps/default_room.yaml", "--initial-pose", "3", "2.5", "0"
    )
    stack.start("scan_mission", "--results-dir", str(tmp_path / "results"))
    for service in ("sim", "localization", "scan_mission"):
        stack.wait_alive(service, timeout=90)
    options = SessionOptions(mode="client", connect=[stack.endpoint], robot=stack.keys.robot)
    with open_session(options) as session:
        hub = ConsoleHub(session, options, require_login=False)
        try:
            with TestClient(create_app(hub)) as client:
                page = client.get("/")
                assert page.status_code == 200 and "operator console" in page.text
                assert client.get("/static/console.js").status_code == 200
                assert client.get("/api/missions").json() == {"missions": []}

                # The console serves localisation's map: the same cells as the map file.
                height, width = load_map(ROOT / "maps" / "default_room.yaml").data.shape
                info = client.get("/api/map").json()
                assert info["width"] == width and info["height"] == height
                image = Image.open(io.BytesIO(client.get("/api/map.png").content))
                assert image.size == (width, height)

                bad = client.post("/api/missions", json={"spec": {"spacing": 5.0}})
                assert bad.status_code == 400 and bad.json()["error"] == "invalid_spec"
                assert client.post("/api/missions/..%2f/cancel").status_code in (400, 404)

                with client.websocket_connect("/ws") as ws:
                    snapshot = ws.receive_json()
                    assert snapshot["type"] == "snapshot" and snapshot["require_login"] is False
                    pose = receive_until(ws, "pose")["pose"]
                    assert abs(pose["x"] - 3.0) < 0.5 and abs(pose["y"] - 2.5) < 0.5
                    scan = receive_until(ws, "scan")["points"]
                    # Lidar returns land on the walls of the 7 × 6 m room, in map.
                    assert len(scan) > 50
                    assert all(-0.5 < x < 7.6 and -0.5 < y < 6.6 for x, y in scan)

                    started = client.post("/api/missions", json={"spec": SPEC, "mission_id": "c1"})
                    assert started.status_code == 200, started.text
                    assert started.json()["mission_id"] == "c1"
                    receive_until(ws, "progress", lambda e: e["progress"]["mission_id"] == "c1")

                    # A stored row arrives on the bus: the page gets it as it comes.
                    rows = TypedPublisher(
                        stack.session, stack.keys.scan_mission_measurements, MeasurementRecord
                    )
                    row = MeasurementRecord(
                        mission_id="c1",
                        point_id=7,
                        seq=1,
                        wall_id=1,
                        x=6.8,
                        y=2.0,
                        z=0.9,
                        u=2.0,
                        v=0.9,
                        dose_rate_usv_h=1.5,
                        counts=40,
                        dwell_s=1.0,
                    )
                    deadline = time.monotonic() + 10
                    while not rows._publisher.matching_status.matching:
                        assert time.monotonic() < deadline
                        time.sleep(0.05)  # polling interval of the matching status
                    rows.put(row)
                    event = receive_until(ws, "row")
                    assert event["row"]["point_id"] == 7 and event["row"]["dose_rate_usv_h"] == 1.5
                listed = client.get("/api/missions").json()["missions"]
                assert "c1" in {m["mission_id"] for m in listed}
                assert client.get("/api/missions/c1/rows").json()["rows"][0]["point_id"] == 7
                assert "c1" in mission_ids(stack.session, stack.keys)
        finally:
            hub.close()


@dataclass
class SecureMission:
    """The secure router (this process) and the mission service as user scan_mission."""

    router: zenoh.Session
    endpoint: str
    keys: Keys


@pytest.fixture
def secure_mission(tmp_path: Path) -> Iterator[SecureMission]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    options = SessionOptions(config=SECURE / "router.json5", mode="router", listen=[endpoint])
    log_path = tmp_path / "scan_mission.log"
    keys = Keys("amber")  # the ACL names the `amber/` prefix
    with open_router_session(options) as router, log_path.open("wb") as log_file:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "amber.cli",
                "service",
                "scan_mission",
                "--mode",
                "client",
                "--connect",
                endpoint,
                "--user",
                "scan_mission",
                "--results-dir",
                str(tmp_path / "results"),
            ],
            cwd=ROOT,
            stdout=log_file,
            stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1", AMBER_PASSWORD=CREDENTIALS["scan_mission"]),
            start_new_session=True,
        )
        try:
            deadline = time.monotonic() + 90
            while not any(
                r.ok is not None for r in router.liveliness().get(keys.alive("scan_mission"))
            ):
                assert proc.poll() is None, log_path.read_text()[-3000:]
                assert time.monotonic() < deadline, "scan_mission never alive"
                time.sleep(0.2)  # polling interval of the liveliness query
            yield SecureMission(router, endpoint, keys)
        finally:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)


def test_console_refuses_to_command_without_operator_credentials(
    secure_mission: SecureMission,
) -> None:
    # The console itself watches as the viewer; commands need a login.
    options = SessionOptions(
        mode="client",
        connect=[secure_mission.endpoint],
        user="viewer",
        password=CREDENTIALS["viewer"],
    )
    router, keys = secure_mission.router, secure_mission.keys
    with open_session(options) as session:
        hub = ConsoleHub(
            session, options, require_login=True, config=ConsoleConfig(command_timeout_s=3.0)
        )
        try:
            with TestClient(create_app(hub)) as client:
                # Watching needs no login: the list and the live stream work for the viewer.
                assert client.get("/api/missions").status_code == 200
                with client.websocket_connect("/ws") as ws:
                    assert ws.receive_json()["require_login"] is True

                refused = {
                    "none": client.post("/api/missions", json={"spec": SPEC, "mission_id": "n1"}),
                    "wrong": client.post(
                        "/api/missions",
                        json={"spec": SPEC, "mission_id": "w1"},
                        headers=basic("operator", "not-the-password"),
                    ),
                    "viewer": client.post(
                        "/api/missions",
                        json={"spec": SPEC, "mission_id": "v1"},
                        headers=basic("viewer", CREDENTIALS["viewer"]),
                    ),
                }
                assert refused["none"].status_code == 401
                assert refused["wrong"].status_code == 401
                assert refused["viewer"].status_code == 403, refused["viewer"].text
                assert (
                    client.post(
                        "/api/login", headers=basic("operator", "not-the-password")
                    ).status_code
                    == 401
                )
                # Server side: none of them reached the mission service.
                assert not {"n1", "w1", "v1"} & set(mission_ids(router, keys))

                operator = basic("operator", CREDENTIALS["operator"])
                assert client.post("/api/login", headers=operator).status_code == 200
                started = client.post(
                    "/api/missions", json={"spec": SPEC, "mission_id": "o1"}, headers=operator
                )
                assert started.status_code == 200, started.text
                assert "o1" in mission_ids(router, keys)

                # The viewer can neither cancel nor resume it; the operator's resume reaches
                # the service, which answers for itself.
                viewer = basic("viewer", CREDENTIALS["viewer"])
                assert client.post("/api/missions/o1/cancel", headers=viewer).status_code == 403
                # With no localisation on this stack the mission fails for want of a map.
                deadline = time.monotonic() + 60
                while mission_ids(router, keys)["o1"] != "failed":
                    assert time.monotonic() < deadline, mission_ids(router, keys)
                    time.sleep(0.2)  # poll interval of the mission list
                assert client.post("/api/missions/o1/resume", headers=viewer).status_code == 403
                assert mission_ids(router, keys)["o1"] == "failed"  # the viewer changed nothing
                resumed = client.post("/api/missions/o1/resume", headers=operator)
                # The service's own answer (never planned, so not resumable), not a refusal.
                assert resumed.status_code == 400 and resumed.json()["error"] == "not_resumable"
        finally:
            hub.close()
