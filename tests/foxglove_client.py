"""A viewer's side of the Foxglove WebSocket protocol (``foxglove.sdk.v1``), as Foxglove
speaks it: read the advertised channels, subscribe, and take the binary message frames
(opcode 1, subscription id u32, log time u64 ns, payload), decoded with the channel's schema."""

from __future__ import annotations

import base64
import json
import struct
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

from tests.foxglove_messages import decode

SUBPROTOCOL = "foxglove.sdk.v1"
"""What the SDK's server speaks (0.30): the successor of ws-protocol's ``foxglove.websocket.v1``,
with the same messages."""
MESSAGE_DATA = 0x01


@dataclass(frozen=True)
class Advertised:
    id: int
    topic: str
    encoding: str
    schema_name: str
    schema: bytes


@dataclass(frozen=True)
class Received:
    topic: str
    log_time: int
    message: dict[str, Any]


@contextmanager
def viewer(port: int, timeout: float = 10.0) -> Iterator[Viewer]:
    """A viewer connected to the live view on 127.0.0.1 (the only address tests use)."""
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol(SUBPROTOCOL)], open_timeout=timeout,
                 max_size=None) as ws:
        yield Viewer(ws)


class Viewer:
    """A viewer's side of one connection."""

    def __init__(self, ws: ClientConnection) -> None:
        self.ws = ws
        self.channels: dict[str, Advertised] = {}
        self._by_subscription: dict[int, Advertised] = {}
        self.server_info: dict[str, Any] = {}

    def wait_for_channels(self, topics: set[str], timeout: float = 10.0) -> dict[str, Advertised]:
        """Read the server's text messages until every topic of ``topics`` is advertised."""
        deadline = time.monotonic() + timeout
        while not topics <= self.channels.keys():
            frame = self.ws.recv(timeout=max(0.01, deadline - time.monotonic()))
            if isinstance(frame, str):
                self._text(json.loads(frame))
        return self.channels

    def _text(self, op: dict[str, Any]) -> None:
        if op["op"] == "serverInfo":
            self.server_info = op
        elif op["op"] == "advertise":
            for c in op["channels"]:
                schema = base64.b64decode(c["schema"]) if c.get("schemaEncoding") == "protobuf" \
                    else c["schema"].encode()
                self.channels[c["topic"]] = Advertised(c["id"], c["topic"], c["encoding"], c["schemaName"], schema)

    def subscribe(self, topics: list[str]) -> None:
        subscriptions = []
        for i, topic in enumerate(topics, start=len(self._by_subscription) + 1):
            self._by_subscription[i] = self.channels[topic]
            subscriptions.append({"id": i, "channelId": self.channels[topic].id})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def receive(self, timeout: float) -> Received | None:
        """The next message on a subscription, decoded; None if none came within ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                return None
            if isinstance(frame, str):
                self._text(json.loads(frame))
                continue
            if frame[0] != MESSAGE_DATA:
                continue
            subscription, log_time = struct.unpack_from("<IQ", frame, 1)
            channel = self._by_subscription[subscription]
            return Received(channel.topic, log_time,
                            decode(channel.encoding, channel.schema_name, channel.schema, frame[13:]))
        return None
