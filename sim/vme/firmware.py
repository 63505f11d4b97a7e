"""Firmware of the two emulated boards: each takes the frames that arrived and returns the frames to send.

The firmware knows nothing of time sources or transports: it is handed each received frame with the
time its delimiter arrived, and :meth:`Firmware.tick` with the current time; it returns encoded
frames, which the line model (virtual or pty) puts on the wire in order. A frame that fails to decode
is counted and dropped, as a board would; a well-formed request it cannot serve gets an ERROR reply.

- :class:`GrabberFirmware` exposes the world's camera when a SEARCH or RAW_REQUEST arrives, samples
  the uploaded contour with :mod:`protocol.contour` (the sampling the host's tracker uses), searches
  edges with the shared kernel :func:`drivers.edges.search_edges`, and sends the offsets in chunks.
- :class:`ArmFirmware` applies velocity commands to the world's arm when enabled, refuses commands
  beyond its limits, reports joint states, and stops the arm when no command arrives within its
  watchdog timeout (reporting it with an unsolicited WATCHDOG frame).
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from drivers.edges import EdgeSearch, search_edges
from drivers.edges import Polarity as EdgePolarity
from protocol import vme
from protocol.contour import Contour
from sim.world import World

log = logging.getLogger(__name__)

_POLARITY = {
    vme.Polarity.ANY: EdgePolarity.ANY,
    vme.Polarity.DARK_INSIDE: EdgePolarity.DARK_INSIDE,
    vme.Polarity.LIGHT_INSIDE: EdgePolarity.LIGHT_INSIDE,
}


class Firmware(abc.ABC):
    """Decoding, counting and error replies shared by both boards. ``byte_time``: seconds per byte
    on the board's line, for the ``age`` of replies that follow others."""

    def __init__(self, byte_time: float) -> None:
        self.byte_time = byte_time
        self.rx_frames = 0
        self.rx_rejected = 0

    def receive(self, chunk: bytes, t: float) -> list[bytes]:
        """The replies to the bytes between two delimiters that arrived at ``t``."""
        try:
            packet = vme.decode_frame(chunk)
        except vme.ProtocolError as err:
            self.rx_rejected += 1
            log.debug("%s: dropped a frame: %s", type(self).__name__, err)
            return []
        self.rx_frames += 1
        try:
            return self.handle(packet, t)
        except vme.MessageError as err:
            return [vme.encode_frame(vme.BoardError(vme.ErrorCode.BAD_REQUEST, str(err)), packet.seq)]

    @abc.abstractmethod
    def handle(self, packet: vme.Packet, t: float) -> list[bytes]:
        """Serve one good frame received at ``t``."""

    def tick(self, t: float) -> list[bytes]:
        """Unsolicited frames due at ``t``; default: none."""
        return []


class GrabberFirmware(Firmware):
    """The frame-grabber board over a camera ``render() -> uint8 (height, width)``."""

    def __init__(self, render: Callable[[], NDArray[np.uint8]], width: int, height: int, byte_time: float) -> None:
        super().__init__(byte_time)
        self.render = render
        self.width, self.height = width, height
        self.config: vme.Configure | None = None
        self.exposed_frame: NDArray[np.uint8] | None = None
        self._exposed = 0.0
        self.searches = 0

    def handle(self, packet: vme.Packet, t: float) -> list[bytes]:
        kind, seq = packet.type, packet.seq
        if kind is vme.MsgType.HELLO:
            vme.Hello.parse(packet.body)
            return [vme.encode_frame(vme.GrabberInfo(self.width, self.height), seq)]
        if kind is vme.MsgType.CONFIGURE:
            self.config = vme.Configure.parse(packet.body)
            return [vme.encode_frame(vme.Empty(vme.MsgType.ACK), seq)]
        if kind is vme.MsgType.SEARCH:
            return self._search(packet, t)
        if kind is vme.MsgType.RAW_REQUEST:
            return self._raw(vme.RawRequest.parse(packet.body), seq, t)
        raise vme.MessageError(f"the frame grabber does not serve {kind.name}")

    def _search(self, packet: vme.Packet, t: float) -> list[bytes]:
        cfg = self.config
        if cfg is None:
            return [vme.encode_frame(vme.BoardError(vme.ErrorCode.BAD_STATE, "SEARCH before CONFIGURE"), packet.seq)]
        points = vme.Search.parse(packet.body, cfg.n_control).control_points
        try:
            samples = Contour(points).sample(cfg.n_samples)
        except ValueError as err:
            raise vme.MessageError(f"SEARCH: {err}") from None
        image = self.render()
        params = EdgeSearch(cfg.search_range, cfg.threshold, cfg.saturation, _POLARITY[cfg.polarity])
        edges = search_edges(image, samples.points, samples.normals, params)
        self.searches += 1
        frames, sent = [], 0
        for first in range(0, cfg.n_samples, cfg.chunk):
            part = slice(first, min(first + cfg.chunk, cfg.n_samples))
            chunk = vme.EdgeChunk(first, sent * self.byte_time, edges.offsets[part], edges.confidence[part])
            frames.append(vme.encode_frame(chunk, packet.seq))
            sent += len(frames[-1])
        return frames

    def _raw(self, request: vme.RawRequest, seq: int, t: float) -> list[bytes]:
        if request.expose or self.exposed_frame is None:
            self.exposed_frame, self._exposed = self.render(), t
        if request.first + request.count > self.height:
            raise vme.MessageError(f"RAW_REQUEST: rows {request.first}+{request.count} beyond {self.height}")
        frames = [vme.encode_frame(vme.RawRow(r, self.exposed_frame[r]), seq)
                  for r in range(request.first, request.first + request.count)]
        sent = sum(len(f) for f in frames)
        frames.append(vme.encode_frame(vme.RawEnd(t - self._exposed + sent * self.byte_time), seq))
        return frames


class ArmFirmware(Firmware):
    """The manipulator board over the world's arm, with a command watchdog of ``command_timeout`` s."""

    def __init__(self, world: World, byte_time: float, command_timeout: float = 0.5) -> None:
        super().__init__(byte_time)
        self.world = world
        self.lower, self.upper, self.vmax = world.joint_limits()
        self.joints = len(self.vmax)
        self.command_timeout = command_timeout
        self.enabled = False
        self.watchdog_trips = 0
        self.refused = 0
        self._moving = False
        self._last_command = 0.0

    def handle(self, packet: vme.Packet, t: float) -> list[bytes]:
        kind, seq = packet.type, packet.seq
        if kind is vme.MsgType.HELLO:
            vme.Hello.parse(packet.body)
            info = vme.ArmInfo(self.vmax, self.lower, self.upper, self.world.config.physics_hz, self.command_timeout)
            return [vme.encode_frame(info, seq)]
        if kind is vme.MsgType.STATE_REQUEST:
            state = vme.State(0.0, self.world.joint_positions(), self.world.joint_velocities())
            return [vme.encode_frame(state, seq)]
        if kind is vme.MsgType.VELOCITY:
            return self._velocity(vme.Velocity.parse(packet.body, self.joints).qdot, seq, t)
        if kind is vme.MsgType.ENABLE:
            self.enabled = vme.Enable.parse(packet.body).on
            if not self.enabled:
                self._halt()
            return [vme.encode_frame(vme.Empty(vme.MsgType.ACK), seq)]
        if kind is vme.MsgType.STOP:
            self._halt()
            return [vme.encode_frame(vme.Empty(vme.MsgType.ACK), seq)]
        raise vme.MessageError(f"the manipulator does not serve {kind.name}")

    def _velocity(self, qdot: NDArray[np.float64], seq: int, t: float) -> list[bytes]:
        if not self.enabled:
            self.refused += 1
            return [vme.encode_frame(vme.BoardError(vme.ErrorCode.BAD_STATE, "VELOCITY while disabled"), seq)]
        if np.any(np.abs(qdot) > self.vmax * (1 + 1e-6) + 1e-6):
            self.refused += 1
            return [vme.encode_frame(vme.BoardError(vme.ErrorCode.LIMIT, f"beyond limits: {qdot.tolist()}"), seq)]
        self.world.command_joint_velocities(qdot)
        self._last_command = t
        self._moving = bool(np.any(qdot != 0.0))
        return []

    def _halt(self) -> None:
        self.world.command_joint_velocities(np.zeros(self.joints))
        self._moving = False

    def tick(self, t: float) -> list[bytes]:
        if self._moving and self.command_timeout > 0 and t - self._last_command >= self.command_timeout:
            self._halt()
            self.watchdog_trips += 1
            log.warning("manipulator: no command for %.3f s, arm stopped", self.command_timeout)
            return [vme.encode_frame(vme.Watchdog(self.command_timeout, self.watchdog_trips), 0)]
        return []
