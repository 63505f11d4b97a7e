"""A socketcand server on 127.0.0.1: the emulated bus reachable from another process over TCP,
the way a CAN-to-Ethernet gateway makes a real bus reachable.

This machine's kernel has no CAN (no vcan, no AF_CAN), so the host side uses python-can's stock
``socketcand`` interface, and this is the server end of its protocol (socketcand's ASCII "rawmode",
as python-can's client speaks it)::

    server: < hi >            client: < open can0 >
    server: < ok >            client: < rawmode >
    server: < ok >
    client: < send 201 6 f 0 0 0 0 0 >      (id in hex, length, bytes in hex without padding)
    server: < frame 181 1734220800.000123 0011223344556677 >

Each client gets its own python-can ``virtual`` bus on the emulator's channel, so frames between
the client and the drives (and between clients) travel as on one bus. A malformed command raises
:class:`SocketcandError` inside the server; it is counted and logged, and the connection and every
other frame go on. The server runs on the caller's asyncio loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re

import can

log = logging.getLogger(__name__)

_SEND = re.compile(r"<\s*send\s+([0-9A-Fa-f]{1,8})\s+([0-9A-Fa-f])((?:\s+[0-9A-Fa-f]{1,2})*)\s*>")
MAX_COMMAND = 256  # bytes: the longest valid command is well under 64


class SocketcandError(ValueError):
    """A command from a socketcand client that is not valid (rawmode ``send``, or the handshake)."""


def parse_send(command: str) -> can.Message:
    """The frame of a rawmode ``< send ID LEN B0 B1 ... >`` command."""
    match = _SEND.fullmatch(command.strip())
    if match is None:
        raise SocketcandError(f"not a send command: {command!r}")
    can_id, length = int(match.group(1), 16), int(match.group(2), 16)
    data = bytes(int(b, 16) for b in match.group(3).split())
    if length != len(data) or length > 8:
        raise SocketcandError(f"length {length} does not match {len(data)} data bytes: {command!r}")
    extended = len(match.group(1)) > 3
    if can_id > (0x1FFFFFFF if extended else 0x7FF):
        raise SocketcandError(f"identifier 0x{can_id:X} out of range: {command!r}")
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=extended)


def format_frame(msg: can.Message) -> str:
    """A received frame as socketcand sends it in rawmode."""
    can_id = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    return f"< frame {can_id} {msg.timestamp:.6f} {bytes(msg.data).hex().upper()} >"


class SocketcandServer:
    """Serves the ``virtual`` bus ``channel`` as socketcand bus ``bus_name`` on ``host:port``
    (port 0: any free port; :attr:`port` tells which once :meth:`start` returned)."""

    def __init__(self, channel: str, *, bus_name: str = "can0", host: str = "127.0.0.1", port: int = 0) -> None:
        self.channel = channel
        self.bus_name = bus_name
        self.host = host
        self.port = port
        self.bad_commands = 0
        self._server: asyncio.Server | None = None
        self._clients: set[asyncio.Task[None]] = set()

    async def start(self) -> tuple[str, int]:
        self._server = await asyncio.start_server(self._serve_client, self.host, self.port, limit=MAX_COMMAND)
        self.host, self.port = self._server.sockets[0].getsockname()[:2]
        return self.host, self.port

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            for task in tuple(self._clients):
                task.cancel()
            await asyncio.gather(*self._clients, return_exceptions=True)
            await self._server.wait_closed()
            self._server = None

    async def _serve_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._clients.add(task)
        peer = writer.get_extra_info("peername")
        try:
            await self._handshake(reader, writer)
            await self._rawmode(reader, writer)
        except (SocketcandError, ConnectionError, asyncio.IncompleteReadError) as err:
            log.info("socketcand client %s left: %r", peer, err)
        finally:
            self._clients.discard(task)
            writer.close()
            with contextlib.suppress(ConnectionError):
                await writer.wait_closed()

    async def _command(self, reader: asyncio.StreamReader) -> str:
        try:
            return (await reader.readuntil(b">")).decode("ascii", errors="replace")
        except asyncio.LimitOverrunError as err:
            await reader.readexactly(err.consumed)  # drop the garbage, keep the stream in step
            raise SocketcandError(f"a command longer than {MAX_COMMAND} bytes") from err

    async def _handshake(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writer.write(b"< hi >")
        await writer.drain()
        opened = (await self._command(reader)).strip()
        if opened != f"< open {self.bus_name} >":
            raise SocketcandError(f"expected '< open {self.bus_name} >', got {opened!r}")
        writer.write(b"< ok >")
        await writer.drain()
        mode = (await self._command(reader)).strip()
        if mode != "< rawmode >":
            raise SocketcandError(f"only rawmode is served, got {mode!r}")
        writer.write(b"< ok >")
        await writer.drain()

    async def _rawmode(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        bus = can.Bus(interface="virtual", channel=self.channel)
        frames = can.AsyncBufferedReader()
        notifier = can.Notifier(bus, [frames], timeout=0.05, loop=asyncio.get_running_loop())
        forward = asyncio.create_task(self._forward(frames, writer))
        try:
            while True:
                try:
                    command = await self._command(reader)
                    bus.send(parse_send(command))
                except SocketcandError as err:
                    self.bad_commands += 1
                    log.warning("socketcand: %s", err)
        finally:
            forward.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await forward
            await asyncio.to_thread(notifier.stop)  # joins its reader thread: not on the loop
            bus.shutdown()

    async def _forward(self, frames: can.AsyncBufferedReader, writer: asyncio.StreamWriter) -> None:
        async for msg in frames:
            writer.write(format_frame(msg).encode("ascii"))
            await writer.drain()
