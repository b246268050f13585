"""The console's Zenoh side: what it watches and how it commands, with no web code.

The console is one more Zenoh client, like ``amber mission``: it subscribes to the
mission's state and measurements, the localised pose and the lidar scan, queries the map
and the mission list, and sends start / cancel / resume queries. It reads no file of the
services and never the sim's ground truth.

On the secure stack commands go out with the *operator's* credentials, never the
console's own: each login opens its own Zenoh client session as that user, so the
router's ACL decides, exactly as for ``amber mission``. A wrong password gets no session
(:class:`Unauthenticated`); a user the ACL does not let command (``viewer``) gets no
reply while the mission service is alive (:class:`Forbidden`).

Zenoh callbacks only store and hand events to the listeners (the web layer's queues);
no blocking work runs on Zenoh threads (DESIGN §10).
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import io
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any

import msgspec
import numpy as np

from amber.common.bus import call, subscribe
from amber.common.errors import AmberError, ConfigError, RemoteError, ServiceUnavailable
from amber.common.geometry import pose_to_matrix, quaternion_to_yaw
from amber.common.keys import Keys
from amber.common.messages import core
from amber.common.messages.mission import (
    ListRequest,
    MeasurementRecord,
    MissionListing,
    MissionProgress,
    MissionRef,
    MissionSpec,
    StartRequest,
)
from amber.common.params import require
from amber.common.robot import lidar_transform
from amber.common.session import SessionOptions, build_config

log = logging.getLogger("amber.console")

Event = dict[str, Any]
"""One event for the page: a JSON-able map with a ``type`` field."""


class ConsoleError(AmberError):
    """A console request that cannot be served (``status`` is the HTTP status)."""

    status = 400


class Unauthenticated(ConsoleError):
    """No or wrong credentials: the router gave no session."""

    status = 401


class Forbidden(ConsoleError):
    """The router's ACL did not let this user command (no reply while the service is up)."""

    status = 403


class Unavailable(ConsoleError):
    """The mission service is not running (its liveliness token is not visible)."""

    status = 503


class ConsoleConfig(msgspec.Struct, kw_only=True, frozen=True, forbid_unknown_fields=True):
    """Console tunables (``config/console.toml``; ``--port``/``--host`` override).

    Attributes:
        host: Address the web server binds to (``0.0.0.0`` for other hosts; then serve
            HTTPS, logins are HTTP Basic).
        port: HTTP port.
        scan_period_s: Wall seconds between scan-point events sent to the page (the lidar
            runs at 20 Hz; the page needs a few frames a second), s.
        scan_max_points: Most scan points per event (every n-th beam kept).
        command_timeout_s: Wall seconds to wait for a start/cancel/resume reply, s.
        query_timeout_s: Wall seconds to wait for a list/status/map reply, s.
        map_retry_s: Wall seconds between map queries until the map has been received, s.
        max_rows: Most measurement rows kept per mission for the page.
        login_ttl_s: Wall seconds an idle operator login (its Zenoh session) is kept, s.
    """

    host: str = "127.0.0.1"
    port: int = 8080
    scan_period_s: float = 0.25
    scan_max_points: int = 360
    command_timeout_s: float = 15.0
    query_timeout_s: float = 5.0
    map_retry_s: float = 2.0
    max_rows: int = 100_000
    login_ttl_s: float = 1800.0

    def __post_init__(self) -> None:
        require(0 <= self.port <= 65535, "port", "must be 0-65535")
        for name in ("scan_period_s", "command_timeout_s", "query_timeout_s", "map_retry_s"):
            require(getattr(self, name) > 0, name, "must be > 0")
        require(self.scan_max_points >= 1, "scan_max_points", "must be >= 1")
        require(self.max_rows >= 1, "max_rows", "must be >= 1")
        require(self.login_ttl_s > 0, "login_ttl_s", "must be > 0")


@dataclass
class _Login:
    digest: bytes
    session: Any
    used: float = field(default_factory=time.monotonic)


def _digest(user: str, password: str) -> bytes:
    return hashlib.sha256(f"{user}\0{password}".encode()).digest()


def scan_points_in_map(
    scan: core.LaserScan, base_in_map: np.ndarray, max_points: int
) -> list[list[float]]:
    """Lidar returns as ``[x, y]`` in ``map`` (m), at most ``max_points`` of them.

    ``base_in_map`` is the 4×4 localised pose of ``base_link``; beams without a return
    (+inf, REP-117) or outside ``[range_min, range_max]`` are dropped.
    """
    ranges = np.asarray(scan.ranges, dtype=float)
    if ranges.size == 0:
        return []
    angles = scan.angle_min + scan.angle_increment * np.arange(ranges.size)
    keep = np.isfinite(ranges) & (ranges >= scan.range_min) & (ranges <= scan.range_max)
    step = max(1, math.ceil(ranges.size / max(1, max_points)))
    keep[np.arange(ranges.size) % step != 0] = False
    r, a = ranges[keep], angles[keep]
    local = np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(r), np.ones_like(r)])
    world = base_in_map @ lidar_transform() @ local
    return [
        [round(float(x), 3), round(float(y), 3)] for x, y in zip(world[0], world[1], strict=True)
    ]


def map_png(grid: core.OccupancyGrid) -> bytes:
    """The occupancy grid as a grey PNG (free white, occupied black, unknown grey), with
    row 0 at the bottom as in ``map`` (the page flips nothing)."""
    from PIL import Image

    info = grid.info
    cells = np.frombuffer(bytes(grid.data), dtype=np.int8).reshape(info.height, info.width)
    shade = np.where(cells < 0, 200, 255 - np.clip(cells.astype(int), 0, 100) * 255 // 100)
    image = Image.fromarray(shade.astype(np.uint8)[::-1], mode="L")
    out = io.BytesIO()
    image.save(out, format="PNG")
    return out.getvalue()


class ConsoleHub:
    """Watches the bus for the page and sends the operator's commands.

    Args:
        session: The console's own Zenoh session (a viewer on the secure stack).
        options: How that session was opened; logins reuse it with their credentials.
        require_login: True on the secure stack: commands need operator credentials.
        config: Tunables.
        open_user_session: Opens a Zenoh session for a login (tests may replace it).
    """

    def __init__(
        self,
        session: Any,
        options: SessionOptions,
        *,
        require_login: bool,
        config: ConsoleConfig | None = None,
        open_user_session: Callable[[SessionOptions], Any] | None = None,
    ) -> None:
        self.session = session
        self.options = options
        self.keys = Keys(options.robot)
        self.require_login = require_login
        self.config = config or ConsoleConfig()
        self._open_user_session = open_user_session or _open_zenoh_session
        self._lock = threading.Lock()
        self._listeners: list[Callable[[Event], None]] = []
        self._logins: dict[str, _Login] = {}
        self.progress: MissionProgress | None = None
        self.pose: dict[str, float] | None = None
        self._pose_matrix: np.ndarray | None = None
        self.scan: list[list[float]] = []
        self._last_scan_wall = -math.inf
        self.rows: dict[str, dict[int, dict[str, Any]]] = {}
        self.map_info: dict[str, Any] | None = None
        self.map_image: bytes | None = None
        self._last_map_try = -math.inf
        self._subscribers = [
            subscribe(session, self.keys.scan_mission_state, MissionProgress, self._on_progress),
            subscribe(
                session, self.keys.scan_mission_measurements, MeasurementRecord, self._on_row
            ),
            subscribe(session, self.keys.localization_pose, core.PoseWithCovariance, self._on_pose),
            subscribe(session, self.keys.sim_scan, core.LaserScan, self._on_scan),
        ]

    # ------------------------------------------------------------------ events
    def add_listener(self, listener: Callable[[Event], None]) -> None:
        """Call ``listener`` with every event from now on (on a Zenoh thread: be quick)."""
        with self._lock:
            self._listeners.append(listener)

    def remove_listener(self, listener: Callable[[Event], None]) -> None:
        """Stop calling ``listener``."""
        with self._lock, contextlib.suppress(ValueError):
            self._listeners.remove(listener)

    def _emit(self, event: Event) -> None:
        with self._lock:
            listeners = list(self._listeners)
        for listener in listeners:
            try:
                listener(event)
            except Exception:  # one broken page must not stop the others
                log.exception("console listener failed")

    def _on_progress(self, progress: MissionProgress) -> None:
        self.progress = progress
        self._emit({"type": "progress", "progress": msgspec.to_builtins(progress)})

    def _on_row(self, row: MeasurementRecord) -> None:
        record = msgspec.to_builtins(row)
        with self._lock:
            rows = self.rows.setdefault(row.mission_id, {})
            if len(rows) < self.config.max_rows or row.point_id in rows:
                rows[row.point_id] = record
        self._emit({"type": "row", "row": record})

    def _on_pose(self, message: core.PoseWithCovariance) -> None:
        pose = message.pose.pose
        self._pose_matrix = pose_to_matrix(pose)
        self.pose = {
            "x": pose.position.x,
            "y": pose.position.y,
            "yaw": quaternion_to_yaw(pose.orientation),
            "stamp": message.stamp,
        }
        self._emit({"type": "pose", "pose": self.pose})

    def _on_scan(self, scan: core.LaserScan) -> None:
        now = time.monotonic()
        if self._pose_matrix is None or now - self._last_scan_wall < self.config.scan_period_s:
            return
        self._last_scan_wall = now
        self.scan = scan_points_in_map(scan, self._pose_matrix, self.config.scan_max_points)
        self._emit({"type": "scan", "points": self.scan})

    def snapshot(self) -> Event:
        """Everything a page that just connected needs to draw the current state."""
        with self._lock:
            mission_id = self.progress.mission_id if self.progress else ""
            rows = list(self.rows.get(mission_id, {}).values())
        return {
            "type": "snapshot",
            "progress": msgspec.to_builtins(self.progress) if self.progress else None,
            "pose": self.pose,
            "scan": self.scan,
            "rows": rows,
            "map": self.map_info,
            "require_login": self.require_login,
        }

    # ------------------------------------------------------------------ queries
    def try_map(self) -> bool:
        """Query the map until it has been received once (retried every few seconds)."""
        if self.map_info is not None:
            return True
        now = time.monotonic()
        if now - self._last_map_try < self.config.map_retry_s:
            return False
        self._last_map_try = now
        try:
            grid = call(
                self.session,
                self.keys.localization_srv_map,
                None,
                core.OccupancyGrid,
                timeout=self.config.query_timeout_s,
            )
        except AmberError as exc:
            log.info("map not available yet: %s", exc)
            return False
        info = grid.info
        origin = info.origin.position
        self.map_image = map_png(grid)
        self.map_info = {
            "width": info.width,
            "height": info.height,
            "resolution": info.resolution,
            "origin": [origin.x, origin.y],
            "frame_id": grid.frame_id or "map",
        }
        self._emit({"type": "map", "map": self.map_info})
        return True

    def missions(self, limit: int = 50) -> list[dict[str, Any]]:
        """Stored missions, newest first (``scan_mission/srv/list``)."""
        listing = self._query(
            self.session, self.keys.scan_mission_srv_list, ListRequest(limit=limit), MissionListing
        )
        return [msgspec.to_builtins(m) for m in listing.missions]

    def rows_of(self, mission_id: str) -> list[dict[str, Any]]:
        """The measurement rows this console has seen for a mission."""
        with self._lock:
            return list(self.rows.get(mission_id, {}).values())

    def mission_alive(self) -> bool:
        """True if the mission service's liveliness token is visible."""
        for reply in self.session.liveliness().get(self.keys.alive("scan_mission"), timeout=2.0):
            if reply.ok is not None:
                return True
        return False

    def _query(self, session: Any, key: str, request: Any, reply_type: type[Any]) -> Any:
        try:
            return call(session, key, request, reply_type, timeout=self.config.query_timeout_s)
        except RemoteError as exc:
            raise ConsoleError(exc.message, code=exc.code) from exc
        except ServiceUnavailable as exc:
            raise Unavailable(str(exc), code="service_unavailable") from exc

    # ------------------------------------------------------------------ commands
    def _command_session(self, user: str | None, password: str | None) -> Any:
        """The Zenoh session a command goes out on: the login's own on the secure stack."""
        if not self.require_login:
            return self.session
        if not user or password is None:
            raise Unauthenticated(
                "log in as an operator to command missions", code="unauthenticated"
            )
        digest = _digest(user, password)
        with self._lock:
            self._expire_logins()
            login = self._logins.get(user)
            if login is not None and hmac.compare_digest(login.digest, digest):
                login.used = time.monotonic()
                return login.session
        try:
            session = self._open_user_session(replace(self.options, user=user, password=password))
        except ConfigError as exc:
            raise Unauthenticated(
                f"the router refused user {user!r} (wrong user or password)", code="unauthenticated"
            ) from exc
        with self._lock:
            old = self._logins.pop(user, None)
            self._logins[user] = _Login(digest, session)
        if old is not None:
            old.session.close()
        return session

    def check_login(self, user: str | None, password: str | None) -> None:
        """Raise :class:`Unauthenticated` unless the router accepts these credentials.

        Authentication only: whether the user may *command* is the router's ACL's
        decision, seen on the first command (a ``viewer`` logs in and is then refused).
        """
        self._command_session(user, password)

    def _expire_logins(self) -> None:
        now = time.monotonic()
        for user, login in list(self._logins.items()):
            if now - login.used > self.config.login_ttl_s:
                del self._logins[user]
                login.session.close()

    def _command(self, key: str, request: Any, user: str | None, password: str | None) -> Event:
        session = self._command_session(user, password)
        try:
            reply = call(
                session, key, request, MissionProgress, timeout=self.config.command_timeout_s
            )
        except RemoteError as exc:
            raise ConsoleError(exc.message, code=exc.code) from exc
        except ServiceUnavailable as exc:
            # A denied query looks exactly like a missing service (no reply): tell them
            # apart by the service's liveliness token, which every user may see.
            if self.require_login and self.mission_alive():
                raise Forbidden(
                    f"user {user!r} may not command missions (the router dropped the request)",
                    code="forbidden",
                ) from exc
            raise Unavailable(str(exc), code="service_unavailable") from exc
        progress = msgspec.to_builtins(reply)
        self._emit({"type": "progress", "progress": progress})
        return progress

    def start(
        self,
        spec: MissionSpec,
        mission_id: str = "",
        *,
        user: str | None = None,
        password: str | None = None,
    ) -> Event:
        """Start a mission (``scan_mission/srv/start``); returns its first progress."""
        return self._command(
            self.keys.scan_mission_srv_start,
            StartRequest(spec=spec, mission_id=mission_id),
            user,
            password,
        )

    def cancel(
        self, mission_id: str, *, user: str | None = None, password: str | None = None
    ) -> Event:
        """Cancel a mission (it stays resumable)."""
        return self._command(
            self.keys.scan_mission_srv_cancel, MissionRef(mission_id=mission_id), user, password
        )

    def resume(
        self, mission_id: str, *, user: str | None = None, password: str | None = None
    ) -> Event:
        """Resume a canceled or failed mission."""
        return self._command(
            self.keys.scan_mission_srv_resume, MissionRef(mission_id=mission_id), user, password
        )

    def close(self) -> None:
        """Undeclare the subscribers and close every login's session."""
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._subscribers.clear()
        with self._lock:
            logins, self._logins = list(self._logins.values()), {}
        for login in logins:
            login.session.close()


def _open_zenoh_session(options: SessionOptions) -> Any:
    """Open (and keep open) a Zenoh session; ConfigError if the router refuses it."""
    import zenoh

    try:
        return zenoh.open(build_config(options))
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(f"cannot open Zenoh session: {exc}") from exc


@contextlib.contextmanager
def _closing(session: Any) -> Iterator[Any]:
    try:
        yield session
    finally:
        session.close()
