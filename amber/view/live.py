"""``amber view``: a live Foxglove view of the robot, on foxglove-sdk's own WebSocket server.

It streams exactly the channels ``amber record`` writes (one channel table,
:class:`amber.record.Bridge`, feeds both: the MCAP writer there, the WebSocket server
here) and adds what a live 3D view needs:

=====================================  ===========================  =========================
topic                                  schema                       what
=====================================  ===========================  =========================
``/tf`` (more transforms)              ``foxglove.FrameTransforms``  every URDF joint: the UR5
                                                                    links from the joint
                                                                    states (Pinocchio FK),
                                                                    the fixed mounts at 1 Hz
``/robot_description``                 ``std_msgs/String`` JSON     the combined URDF
``/<robot>/scan_mission/heatmap``      ``foxglove.CompressedImage``  the current wall's
                                                                    heatmap, re-drawn as
                                                                    measurements arrive
=====================================  ===========================  =========================

The 3D panel loads the robot from ``package://amber/urdf/amber.urdf`` through the
server's asset capability (the URDF and the example-robot-data meshes it names, nothing
else), and places each link with ``/tf``. The shipped layout
(``deploy/foxglove/amber.json``, :mod:`amber.view.layout`) opens on the 3D view, the
map, the wall heatmap and the mission state.

The server advertises no client-publish, service or parameter capability: a Foxglove
client can watch but never command. On the secure stack run it as ``viewer``.

Log times are simulation time (ns), as in recordings, and the server broadcasts the sim
clock (``time`` capability) so a client's "now" is sim time too. Latched data (the map,
the URDF, the fixed transforms) is re-sent when a client subscribes.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
import time
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import msgspec
from foxglove.websocket import ServerListener

from amber.common.keys import Keys
from amber.common.params import add_params_args, params_from_args, require
from amber.common.session import SessionOptions, add_session_args, open_session
from amber.record import Bridge, derived_channel, fg_timestamp, fg_transform, sim_ns
from amber.view.heatmap import wall_heatmap_png
from amber.view.robot_model import RobotModel

log = logging.getLogger("amber.view")

ROBOT_DESCRIPTION_TOPIC = "/robot_description"


class ViewConfig(msgspec.Struct, kw_only=True, frozen=True, forbid_unknown_fields=True):
    """``amber view`` tunables (``config/view.toml``; ``--port``/``--host`` override).

    Attributes:
        host: Address the WebSocket server binds to (``0.0.0.0`` for other hosts).
        port: WebSocket port (Foxglove's default is 8765; 0 picks a free one).
        latch_period_s: Wall seconds between re-sends of the fixed transforms (the map and
            the URDF are re-sent when a client subscribes), s.
        heatmap_period_s: Least wall seconds between two heatmap renders, s.
        message_backlog: Messages buffered per client before the oldest are dropped.
    """

    host: str = "127.0.0.1"
    port: int = 8765
    latch_period_s: float = 1.0
    heatmap_period_s: float = 2.0
    message_backlog: int = 4096

    def __post_init__(self) -> None:
        require(0 <= self.port <= 65535, "port", "must be 0-65535")
        require(self.latch_period_s > 0, "latch_period_s", "must be > 0")
        require(self.heatmap_period_s > 0, "heatmap_period_s", "must be > 0")
        require(self.message_backlog >= 1, "message_backlog", "must be >= 1")


def _string_schema() -> dict[str, Any]:
    return {
        "title": "std_msgs/String",
        "type": "object",
        "properties": {"data": {"type": "string"}},
    }


class _Listener(ServerListener):
    """Marks latched channels for a re-send when a client subscribes to them."""

    def __init__(self, view: LiveView) -> None:
        self.view = view

    def on_subscribe(self, _client: Any, channel: Any) -> None:
        self.view.resend(str(channel.topic))


class LiveView(Bridge):
    """The record channels plus the robot model and the heatmap, served over WebSocket."""

    def __init__(self, session: Any, keys: Keys, config: ViewConfig | None = None) -> None:
        import foxglove
        import foxglove.channels as ch

        self.config = config or ViewConfig()
        context = foxglove.Context()
        super().__init__(session, keys, context)
        self.robot = RobotModel()
        self.channels["robot_description"] = foxglove.Channel(
            ROBOT_DESCRIPTION_TOPIC, schema=_string_schema(), context=context
        )
        self.channels["heatmap"] = ch.CompressedImageChannel(
            derived_channel(keys, "heatmap"), context=context
        )
        self._resend: set[str] = set()
        self._resend_lock = threading.Lock()
        self._last_latch = -1e9
        self._map_message: Any = None
        self._map_stamp = 0.0
        self._rows: dict[tuple[str, int], dict[str, Any]] = {}
        self._heatmap_wall: int | None = None
        self._heatmap_dirty = False
        self._last_heatmap = -1e9
        self._renderer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="heatmap")
        self._render: Future[bytes] | None = None
        self.server = foxglove.start_server(
            name=f"amber ({keys.robot})",
            host=self.config.host,
            port=self.config.port,
            capabilities=[foxglove.Capability.Time],
            server_listener=_Listener(self),
            asset_handler=self.robot.asset,
            context=context,
            message_backlog_size=self.config.message_backlog,
        )

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self.server.port)

    def start_map_worker(self, stop: threading.Event) -> threading.Thread:
        """Query the map off the main loop until it arrives (a query waits seconds for a
        missing localisation; the live stream must not stall meanwhile)."""

        def run() -> None:
            while not stop.is_set() and not self.map_recorded:
                if not self.try_map():
                    stop.wait(0.5)

        thread = threading.Thread(target=run, name="map-query", daemon=True)
        thread.start()
        return thread

    def resend(self, topic: str) -> None:
        """Re-send a latched channel's data soon (called from the server's thread)."""
        with self._resend_lock:
            self._resend.add(topic)

    # ------------------------------------------------------------------ additions
    def handle(self, name: str, message: Any) -> None:
        """Convert and stream one message; add link transforms and heatmaps."""
        super().handle(name, message)
        if name == "clock":
            self.server.broadcast_time(sim_ns(message.stamp))
        elif name == "joint_states":
            positions = dict(zip(message.name, message.position, strict=False))
            self._log_links(positions, message.stamp)
        elif name == "measurements":
            self._note_row(message)

    def _log_links(self, positions: Mapping[str, float], stamp: float) -> None:
        transforms = [
            fg_transform(t.parent, t.child, t.matrix, stamp)
            for t in self.robot.link_transforms(positions)
        ]
        self._log("tf", self._fg().FrameTransforms(transforms=transforms), stamp)

    @staticmethod
    def _fg() -> Any:
        import foxglove.messages

        return foxglove.messages

    def _log_latched(self) -> None:
        stamp = self.sim_time
        transforms = [
            fg_transform(t.parent, t.child, t.matrix, stamp) for t in self.robot.fixed_transforms()
        ]
        self._log("tf", self._fg().FrameTransforms(transforms=transforms), stamp)

    def _log_description(self) -> None:
        """The URDF (12 kB): sent when a client subscribes, not periodically."""
        stamp = self.sim_time
        self._log("robot_description", msgspec.json.encode({"data": self.robot.urdf}), stamp)

    def _on_map(self, message: Any, stamp: float) -> None:
        self._map_message, self._map_stamp = message, stamp

    def _note_row(self, raw: bytes) -> None:
        try:
            record = msgspec.msgpack.decode(raw)
        except msgspec.DecodeError:
            return
        if not isinstance(record, dict) or "wall_id" not in record:
            return
        key = (str(record.get("mission_id", "")), int(record.get("point_id", -1)))
        if self._rows and next(iter(self._rows))[0] != key[0]:
            self._rows.clear()  # a new mission: start the heatmap afresh
        self._rows[key] = record
        self._heatmap_wall = int(record["wall_id"])
        self._heatmap_dirty = True

    def _pump_heatmap(self) -> None:
        if self._render is not None and self._render.done():
            try:
                png = self._render.result()
            except Exception:
                log.exception("heatmap render failed")
            else:
                image = self._fg().CompressedImage(
                    timestamp=fg_timestamp(self.sim_time), frame_id="", data=png, format="png"
                )
                self._log("heatmap", image, self.sim_time)
            self._render = None
        now = time.monotonic()
        if (
            self._heatmap_dirty
            and self._render is None
            and self._heatmap_wall is not None
            and now - self._last_heatmap >= self.config.heatmap_period_s
        ):
            self._heatmap_dirty = False
            self._last_heatmap = now
            rows = list(self._rows.values())
            self._render = self._renderer.submit(wall_heatmap_png, rows, self._heatmap_wall)

    def tick(self) -> None:
        """Periodic work on the main thread: latched re-sends and the heatmap."""
        with self._resend_lock:
            topics, self._resend = self._resend, set()
        now = time.monotonic()
        if self.clock_seen.is_set() and (
            now - self._last_latch >= self.config.latch_period_s or "/tf" in topics
        ):
            self._last_latch = now
            self._log_latched()
        if ROBOT_DESCRIPTION_TOPIC in topics:
            self._log_description()
        map_topic = self.channels["map"].topic()
        if self._map_message is not None and map_topic in topics:
            self._log("map", self._map_message, self._map_stamp)
        self._pump_heatmap()

    def close(self) -> None:
        """Stop the server, the renderer and the subscriptions."""
        super().close()
        self._renderer.shutdown(wait=True, cancel_futures=True)
        self.server.stop()


def main(argv: list[str] | None = None) -> int:
    """``amber view [--port 8765] [--host 127.0.0.1]``."""
    from amber.common.node import setup_logging

    parser = argparse.ArgumentParser(
        prog="amber view",
        description="Serve the robot's bus live to Foxglove (WebSocket, foxglove-sdk).",
    )
    defaults = ViewConfig()
    parser.add_argument("--port", type=int, help=f"WebSocket port (default {defaults.port})")
    parser.add_argument("--host", help=f"address to bind (default {defaults.host})")
    parser.add_argument("--no-map", action="store_true", help="do not query localization/srv/map")
    parser.add_argument(
        "--write-layout",
        metavar="FILE",
        help="write the Foxglove layout for --robot to FILE (e.g. deploy/foxglove/amber.json) "
        "and exit",
    )
    add_params_args(parser, "view")
    add_session_args(parser)
    args = parser.parse_args(argv)
    if args.write_layout:
        from pathlib import Path

        from amber.view.layout import build_layout

        Path(args.write_layout).write_text(build_layout(Keys(args.robot or "amber")))
        return 0
    setup_logging("view")
    options = SessionOptions.from_args(args)
    config = params_from_args(args, "view", ViewConfig, {"port": args.port, "host": args.host})
    stop = threading.Event()

    def on_signal(_signum: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    with open_session(options) as session, LiveView(session, Keys(options.robot), config) as view:
        print(
            f"amber view: ws://{config.host}:{view.port}  (Foxglove: open connection)", flush=True
        )
        log.info("Foxglove WebSocket server on %s:%d", config.host, view.port)
        if not args.no_map:
            view.start_map_worker(stop)
        while not stop.is_set():
            view.pump(0.05)
            view.tick()
    return 0
