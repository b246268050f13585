"""A plain WebSocket client speaking the Foxglove WebSocket protocol, for tests.

Independent of foxglove-sdk (which only has the server side): the ``websockets`` library
for the transport, the protocol's JSON control messages and binary frames as the
protocol spec describes them, and ``protobuf`` to decode messages with the schema the
server advertises (a ``FileDescriptorSet``), as the Foxglove app does.
"""

from __future__ import annotations

import base64
import json
import struct
import time
from dataclasses import dataclass, field
from typing import Any

from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"
OP_MESSAGE_DATA = 1
OP_TIME = 2
OP_FETCH_ASSET_RESPONSE = 4


@dataclass
class Channel:
    """An advertised channel."""

    id: int
    topic: str
    encoding: str
    schema_name: str
    schema: str
    schema_encoding: str = ""


@dataclass
class FoxgloveClient:
    """Connects, collects advertisements, subscribes and decodes messages."""

    url: str
    ws: ClientConnection | None = None
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, Channel] = field(default_factory=dict)
    subscriptions: dict[int, Channel] = field(default_factory=dict)
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    assets: dict[int, tuple[int, bytes]] = field(default_factory=dict)
    server_time_ns: int | None = None
    _next_id: int = 1
    _decoders: dict[str, Any] = field(default_factory=dict)

    def __enter__(self) -> FoxgloveClient:
        if self.ws is not None:  # already connected (e.g. by a retrying helper)
            return self
        connection = connect(self.url, subprotocols=[SUBPROTOCOL], open_timeout=10, max_size=None)  # type: ignore[list-item]
        self.ws = connection.__enter__()
        deadline = time.monotonic() + 10.0
        while not self.server_info:  # the server speaks first: serverInfo, then advertise
            assert time.monotonic() < deadline, "no serverInfo from the server"
            self.poll(0.2)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.ws is not None:
            self.ws.__exit__(None, None, None)

    def _send(self, message: dict[str, Any]) -> None:
        assert self.ws is not None
        self.ws.send(json.dumps(message))

    def poll(self, timeout: float) -> None:
        """Receive and dispatch frames for up to ``timeout`` wall seconds."""
        assert self.ws is not None
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            try:
                frame = self.ws.recv(timeout=remaining)
            except TimeoutError:
                return
            if isinstance(frame, str):
                self._on_text(json.loads(frame))
            else:
                self._on_binary(frame)

    def _on_text(self, message: dict[str, Any]) -> None:
        op = message.get("op")
        if op == "serverInfo":
            self.server_info = message
        elif op == "advertise":
            for c in message["channels"]:
                self.channels[c["topic"]] = Channel(
                    id=c["id"],
                    topic=c["topic"],
                    encoding=c["encoding"],
                    schema_name=c["schemaName"],
                    schema=c.get("schema", ""),
                    schema_encoding=c.get("schemaEncoding", ""),
                )
        elif op == "unadvertise":
            ids = set(message["channelIds"])
            self.channels = {t: c for t, c in self.channels.items() if c.id not in ids}

    def _on_binary(self, frame: bytes) -> None:
        op = frame[0]
        if op == OP_MESSAGE_DATA:
            subscription, log_time = struct.unpack_from("<IQ", frame, 1)
            channel = self.subscriptions.get(subscription)
            if channel is not None:
                self.messages.setdefault(channel.topic, []).append((log_time, bytes(frame[13:])))
        elif op == OP_TIME:
            (self.server_time_ns,) = struct.unpack_from("<Q", frame, 1)
        elif op == OP_FETCH_ASSET_RESPONSE:
            request_id, status, error_length = struct.unpack_from("<IBI", frame, 1)
            body = (
                bytes(frame[10 + error_length :])
                if status == 0
                else bytes(frame[10 : 10 + error_length])
            )
            self.assets[request_id] = (status, body)

    def wait_for_topics(self, topics: list[str], timeout: float) -> None:
        """Poll until every topic is advertised."""
        deadline = time.monotonic() + timeout
        while not all(t in self.channels for t in topics):
            missing = [t for t in topics if t not in self.channels]
            assert time.monotonic() < deadline, (
                f"not advertised: {missing}; have {sorted(self.channels)}"
            )
            self.poll(0.2)

    def subscribe(self, topics: list[str]) -> None:
        """Subscribe to advertised topics."""
        subs = []
        for topic in topics:
            channel = self.channels[topic]
            sub_id = self._next_id
            self._next_id += 1
            self.subscriptions[sub_id] = channel
            subs.append({"id": sub_id, "channelId": channel.id})
        self._send({"op": "subscribe", "subscriptions": subs})

    def fetch_asset(self, uri: str, timeout: float = 10.0) -> tuple[int, bytes]:
        """Fetch an asset by URI; returns (status, data or error text)."""
        request_id = self._next_id
        self._next_id += 1
        self._send({"op": "fetchAsset", "uri": uri, "requestId": request_id})
        deadline = time.monotonic() + timeout
        while request_id not in self.assets:
            assert time.monotonic() < deadline, f"no fetchAsset response for {uri}"
            self.poll(0.2)
        return self.assets[request_id]

    def wait_for_messages(self, topics: list[str], timeout: float, count: int = 1) -> None:
        """Poll until each topic has at least ``count`` messages."""
        deadline = time.monotonic() + timeout
        while True:
            missing = [t for t in topics if len(self.messages.get(t, [])) < count]
            if not missing:
                return
            assert time.monotonic() < deadline, f"no messages on {missing}"
            self.poll(0.2)

    def decode(self, topic: str, payload: bytes) -> Any:
        """A message as the advertised schema describes it (protobuf → message, json → dict)."""
        channel = self.channels[topic]
        if channel.encoding == "json":
            return json.loads(payload)
        assert channel.encoding == "protobuf", channel.encoding
        decoder = self._decoders.get(topic)
        if decoder is None:
            from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

            files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel.schema))
            pool = descriptor_pool.DescriptorPool()
            for proto in files.file:
                pool.Add(proto)
            decoder = message_factory.GetMessageClass(
                pool.FindMessageTypeByName(channel.schema_name)
            )
            self._decoders[topic] = decoder
        return decoder.FromString(payload)
