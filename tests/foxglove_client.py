"""A viewer's side of the Foxglove WebSocket protocol (``foxglove.sdk.v1``), as Foxglove
speaks it: read the advertised channels, subscribe, and take the binary message frames
(opcode 1, subscription id u32, log time u64 ns, payload), decoded with the channel's schema."""

from __future__ import annotations

import base64
import json
import socket
import struct
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from typing import Any

from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

from tests.foxglove_messages import decode

SUBPROTOCOL = "foxglove.sdk.v1"
"""What the SDK's server speaks (0.30): the successor of ws-protocol's ``foxglove.websocket.v1``,
with the same messages."""
MESSAGE_DATA = 0x01
FETCH_ASSET_RESPONSE = 0x04


@dataclass(frozen=True)
class Advertised:
    id: int
    topic: str
    encoding: str
    schema_name: str
    schema: bytes


@dataclass(frozen=True)
class Received:
    channel: Advertised
    log_time: int
    data: bytes

    @property
    def topic(self) -> str:
        return self.channel.topic

    @cached_property
    def message(self) -> dict[str, Any]:
        """The message decoded with its channel's schema."""
        return decode(self.channel.encoding, self.channel.schema_name, self.channel.schema, self.data)


@contextmanager
def viewer(port: int, timeout: float = 10.0, stalls: bool = False) -> Iterator[Viewer]:
    """A viewer connected to the live view on 127.0.0.1 (the only address tests use). One that
    ``stalls`` stops reading the socket as soon as one frame waits for :meth:`Viewer.receive`, and
    its socket buffers little, so the server soon has to hold (or drop) what it sends."""
    sock = socket.socket()
    if stalls:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.settimeout(timeout)
    sock.connect(("127.0.0.1", port))
    with connect(f"ws://127.0.0.1:{port}", sock=sock, subprotocols=[Subprotocol(SUBPROTOCOL)],
                 open_timeout=timeout, max_size=None, max_queue=1 if stalls else 16,
                 ping_interval=None if stalls else 20.0) as ws:  # one that reads nothing cannot see a pong
        yield Viewer(ws)


class Viewer:
    """A viewer's side of one connection."""

    def __init__(self, ws: ClientConnection) -> None:
        self.ws = ws
        self.channels: dict[str, Advertised] = {}
        self._by_subscription: dict[int, Advertised] = {}
        self.capabilities: list[str] = []
        self._assets: dict[int, bytes | None] = {}

    def wait_for_channels(self, topics: set[str], timeout: float = 10.0) -> dict[str, Advertised]:
        """Read the server's text messages until every topic of ``topics`` is advertised."""
        deadline = time.monotonic() + timeout
        while not topics <= self.channels.keys():
            self._next(max(0.01, deadline - time.monotonic()))
        return self.channels

    def _text(self, op: dict[str, Any]) -> None:
        if op["op"] == "serverInfo":
            self.capabilities = op.get("capabilities", [])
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
        """The next message on a subscription; None if none came within ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                got = self._next(left)
            except TimeoutError:
                return None
            if got is not None:
                return got
        return None

    def _next(self, timeout: float) -> Received | None:
        """Read one frame: a message on a subscription is returned, anything else is taken note of."""
        frame = self.ws.recv(timeout=timeout)
        if isinstance(frame, str):
            self._text(json.loads(frame))
        elif frame[0] == FETCH_ASSET_RESPONSE:
            request, status, length = struct.unpack_from("<IBI", frame, 1)
            self._assets[request] = frame[10 + length:] if status == 0 else None
        elif frame[0] == MESSAGE_DATA:
            subscription, log_time = struct.unpack_from("<IQ", frame, 1)
            return Received(self._by_subscription[subscription], log_time, frame[13:])
        return None

    def fetch_asset(self, uri: str, timeout: float = 10.0) -> bytes | None:
        """An asset as Foxglove fetches a URDF's meshes: its bytes, or None if the server refused."""
        request = len(self._assets) + 1
        self.ws.send(json.dumps({"op": "fetchAsset", "uri": uri, "requestId": request}))
        deadline = time.monotonic() + timeout
        while request not in self._assets:
            self._next(max(0.01, deadline - time.monotonic()))  # TimeoutError once the deadline passes
        return self._assets[request]
