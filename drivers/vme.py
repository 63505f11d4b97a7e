"""The ``vme`` backend: the host's side of the frame-grabber and manipulator boards' serial lines.

Each board is on its own serial line, opened with pyserial's ``serial_for_url``, so a real port
(``/dev/ttyUSB0``), the slave end of a pty pair, or any pyserial URL works unchanged; the protocol is
:mod:`protocol.vme`. On a :class:`~drivers.clock.VirtualClock` reads run inline: there the port is a
virtual line whose waiting moves virtual time (nothing may block in wall time); on any other clock
blocking reads run in a worker thread (``asyncio.to_thread``).

Recovery. A frame that fails its CRC or does not decode is counted (``stats.rejected``) and dropped,
never passed on; a reply with another request's ``seq`` (late, to a request given up) is dropped
too. A request is retried when its reply does not come in the time its bits need plus
``reply_margin`` s:

- an edge search is retried within ``cycle_budget`` s; edges come back in chunks, and a chunk lost
  to a bit error leaves its samples without an edge (``found`` False): a partial measurement, which
  the tracker's gate handles like occluded samples. If no chunk arrives within the budget the
  search returns no edges at all, a missed measurement (``stats.missed``), rather than fail the loop;
  ``missed_limit`` missed searches in a row are a board or line that is gone (DriverTimeoutError),
  so a cut line is reported within about ``missed_limit * cycle_budget`` s, not as "no edges" for ever;
- a raw frame comes in rows, and rows lost are asked for again (of the same exposure);
- joint states, STOP and ENABLE are retried until ``timeout``; velocity commands are not
  acknowledged (the next cycle sends the next one, and the board's watchdog stops the arm if they
  stop coming), so writing one costs the host no time: the UART drains it while the loop sleeps.

Timestamps: a reply says how long before its first byte went out its data was true (``age``); the
host subtracts that and the reply's own bit time from the moment its last byte arrived.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import serial
from numpy.typing import NDArray

from drivers import edges as edge_kernel
from drivers.base import Arm, ArmCapabilities, FrameGrabber, FrameGrabberCapabilities, JointState
from drivers.clock import Clock, VirtualClock
from drivers.errors import DriverConfigError, DriverConnectionError, DriverError, DriverLimitError, DriverTimeoutError
from protocol import vme
from protocol.contour import Contour, Samples, basis_matrix, derivative_matrix

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]
T = TypeVar("T")

_PARITY = {"N": serial.PARITY_NONE, "E": serial.PARITY_EVEN, "O": serial.PARITY_ODD}
_POLARITY = {
    edge_kernel.Polarity.ANY: vme.Polarity.ANY,
    edge_kernel.Polarity.DARK_INSIDE: vme.Polarity.DARK_INSIDE,
    edge_kernel.Polarity.LIGHT_INSIDE: vme.Polarity.LIGHT_INSIDE,
}


@dataclass
class LinkStats:
    """Counters of one line, host side: wire bytes each way, frames rejected (CRC, framing, format),
    stale replies dropped, retries, and missed edge measurements."""

    bytes_out: int = 0
    bytes_in: int = 0
    frames_in: int = 0
    rejected: int = 0
    stale: int = 0
    retries: int = 0
    missed: int = 0


class BoardRefusal(DriverError):
    """The board answered a request with an ERROR frame."""


class _Line:
    """One board's serial line: framing, sequence numbers, reads bounded by clock deadlines."""

    def __init__(self, clock: Clock, port: str, baud: int, parity: str, stop_bits: int, reply_margin: float) -> None:
        if parity not in _PARITY or stop_bits not in (1, 2) or baud <= 0:
            raise DriverConfigError(f"bad line settings: {baud} baud, parity {parity!r}, {stop_bits} stop bits")
        if not (math.isfinite(reply_margin) and reply_margin >= 0):
            raise DriverConfigError(f"reply_margin must be >= 0 s, got {reply_margin}")
        self.clock = clock
        self.port, self.baud, self.parity, self.stop_bits = port, baud, parity, stop_bits
        self.reply_margin = reply_margin
        self.byte_time = (1 + 8 + (parity != "N") + stop_bits) / baud
        self.stats = LinkStats()
        self.reports: list[vme.Packet] = []  # unsolicited frames (seq 0) not yet handled
        self.tap: Callable[[bytes], None] | None = None  # sees every frame accepted (audits, tests)
        self._serial: Any = None
        self._deframer = vme.Deframer()
        self._seq = 0
        self.queued = 0.0
        self._inline = isinstance(clock, VirtualClock)

    def open(self) -> None:
        self.close()
        try:
            self._serial = serial.serial_for_url(
                self.port, baudrate=self.baud, parity=_PARITY[self.parity], stopbits=self.stop_bits, timeout=0
            )
        except (serial.SerialException, ValueError, OSError) as err:
            raise DriverConnectionError(f"cannot open serial port {self.port!r}: {err}") from err
        self._deframer.clear()
        self.reports.clear()

    @property
    def is_open(self) -> bool:
        return self._serial is not None

    def close(self) -> None:
        if self._serial is not None:
            try:
                self._serial.close()
            finally:
                self._serial = None

    def wire_time(self, nbytes: int) -> float:
        return nbytes * self.byte_time

    def send(self, message: vme.Message) -> int:
        """Write one frame (returns at once: the port buffers it); returns its ``seq`` (1..255).

        ``queued`` is then the time the bytes still waiting in the port's buffer before it need."""
        self._seq = self._seq % 255 + 1
        frame = vme.encode_frame(message, self._seq)
        port = self._port()
        self.queued = self.wire_time(port.out_waiting)
        port.write(frame)
        self.stats.bytes_out += len(frame)
        return self._seq

    def _port(self) -> Any:
        if self._serial is None:
            raise DriverConnectionError(f"serial port {self.port!r} is not open")
        return self._serial

    async def _blocking(self, fn: Callable[[], T]) -> T:
        return fn() if self._inline else await asyncio.to_thread(fn)

    async def receive(self, deadline: float) -> tuple[vme.Packet, int, float] | None:
        """The next good frame (packet, wire bytes, arrival time) before ``deadline`` on the clock, or
        None. Bad frames are counted and skipped; unsolicited ones (seq 0) go to ``reports``."""
        port = self._port()
        while True:
            remaining = max(0.0, deadline - self.clock.now())

            def read() -> bytes:
                port.timeout = remaining
                return port.read_until(vme.DELIMITER)

            data = await self._blocking(read)
            t = self.clock.now()
            self.stats.bytes_in += len(data)
            for chunk in self._deframer.feed(data):
                try:
                    packet = vme.decode_frame(chunk)
                except vme.ProtocolError as err:
                    self.stats.rejected += 1
                    log.debug("%s: rejected a frame: %s", self.port, err)
                    continue
                self.stats.frames_in += 1
                if self.tap is not None:
                    self.tap(chunk + vme.DELIMITER)
                if packet.seq == 0:
                    self.reports.append(packet)
                    continue
                return packet, len(chunk) + 1, t
            if t >= deadline:
                return None

    async def drain(self) -> None:
        """Read whatever has arrived, without waiting for more: every frame lands in ``reports``."""
        port = self._port()
        while await self._blocking(lambda: port.in_waiting):
            got = await self.receive(self.clock.now())
            if got is None:
                break
            self.reports.append(got[0])

    async def request(self, message: vme.Message, reply_bytes: int, until: float) -> tuple[vme.Packet, int, float]:
        """Send ``message`` and return its reply, retrying until ``until`` (clock time)."""
        request_time = self.wire_time(len(vme.encode_frame(message, 1)))
        while True:
            seq = self.send(message)
            attempt = self.clock.now() + self.queued + request_time + self.wire_time(reply_bytes) + self.reply_margin
            while (got := await self.receive(min(attempt, until))) is not None:
                packet = got[0]
                if packet.seq != seq:
                    self.stats.stale += 1
                    continue
                if packet.type is vme.MsgType.ERROR:
                    error = vme.BoardError.parse(packet.body)
                    raise BoardRefusal(f"board on {self.port} refused {message.TYPE.name}: {error.code.name} {error.text}")
                return got
            if self.clock.now() >= until:
                raise DriverTimeoutError(f"no reply to {message.TYPE.name} on {self.port}")
            self.stats.retries += 1


def _check_positive(**values: float) -> None:
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0):
            raise DriverConfigError(f"{name} must be positive, got {value}")


class VmeFrameGrabber(FrameGrabber):
    """The frame-grabber board: full frames in rows, and edges searched on board.

    Options (``[frame_grabber.options]``): ``port`` (a device or pyserial URL), ``baud``, ``parity``
    (``"N"``, ``"E"``, ``"O"``), ``stop_bits``; ``control_points`` N of the contours the tracker
    samples (the board is sent the control points and samples them itself); ``chunk_samples``,
    samples per edge reply frame; ``reply_margin`` (s) beyond the bit time before a reply counts as
    lost; ``cycle_budget`` (s) for retrying a search; ``missed_limit``, missed searches in a row that
    mean the board is gone; ``timeout`` (s) for any call, by default long
    enough for a raw frame at the baud, with room for one retry of each row.
    """

    def __init__(
        self,
        *,
        clock: Clock,
        port: str = "/dev/ttyUSB0",
        baud: int = 38400,
        parity: str = "N",
        stop_bits: int = 1,
        control_points: int = 20,
        chunk_samples: int = 20,
        reply_margin: float = 0.02,
        cycle_budget: float = 0.1,
        missed_limit: int = 10,
        timeout: float | None = None,
    ) -> None:
        line = _Line(clock, port, baud, parity, stop_bits, reply_margin)
        if timeout is None:
            timeout = 2.5 * line.wire_time(256 * vme.frame_size(2 + 256)) + 1.0
        super().__init__(clock=clock, timeout=timeout)
        if not 4 <= control_points <= 255 or not 1 <= chunk_samples <= 255:
            raise DriverConfigError(f"control_points must be 4..255 and chunk_samples 1..255, got "
                                    f"{control_points}, {chunk_samples}")
        _check_positive(cycle_budget=cycle_budget, missed_limit=missed_limit)
        self.line = line
        self.control_points = control_points
        self.chunk_samples = chunk_samples
        self.cycle_budget = cycle_budget
        self.missed_limit = int(missed_limit)
        self._missed_in_a_row = 0
        self._capabilities: FrameGrabberCapabilities | None = None
        self._configured: vme.Configure | None = None

    @property
    def capabilities(self) -> FrameGrabberCapabilities:
        if self._capabilities is None:
            raise DriverError("VmeFrameGrabber: capabilities are known once configured (HELLO)")
        return self._capabilities

    async def _on_configure(self) -> None:
        self.line.open()
        self._configured = None
        self._missed_in_a_row = 0
        got = await self.line.request(vme.Hello(), vme.frame_size(6), self.clock.now() + min(self.timeout, 2.0))
        info = vme.parse_hello_reply(got[0].body)
        if not isinstance(info, vme.GrabberInfo) or info.version != vme.VERSION:
            raise DriverConnectionError(f"the board on {self.line.port} is not a version {vme.VERSION} frame grabber: {info}")
        self._capabilities = FrameGrabberCapabilities(width=info.width, height=info.height,
                                                      full_frames=True, onboard_edge_search=True)

    def _on_close(self) -> None:
        self.line.close()

    # -- edges ----------------------------------------------------------------------------------

    def _control_points(self, samples: Samples) -> FloatArray:
        """The N control points whose K samples are ``samples`` (the board samples them alike).

        ``U Q = points`` fixes Q unless U is singular (K = N even: an alternating sequence of control
        points moves no sample); then the normals fix the rest, as the tangents ``dU Q`` they imply.
        """
        k, n = len(samples.points), self.control_points
        if k < n or k > 255:
            raise DriverConfigError(f"the board searches 255 >= K >= N = {n} samples; got K = {k}")
        U, dU = basis_matrix(n, k), derivative_matrix(n, k)
        Q, *_ = np.linalg.lstsq(U, samples.points, rcond=None)
        _, sv, vt = np.linalg.svd(U)
        null = vt[np.sum(sv > 1e-9 * sv[0]):].T  # (N, m)
        if null.shape[1]:
            # tangent t_k is the normal turned back: cross(t_k, dU_k (Q + null C)) = 0, linear in C
            t = np.column_stack([-samples.normals[:, 1], samples.normals[:, 0]])
            D0, Dn = dU @ Q, dU @ null
            A = np.hstack([-t[:, 1:2] * Dn, t[:, 0:1] * Dn])
            b = -(t[:, 0] * D0[:, 1] - t[:, 1] * D0[:, 0])
            C, *_ = np.linalg.lstsq(A, b, rcond=None)
            m = null.shape[1]
            Q = Q + null @ np.column_stack([C[:m], C[m:]])
        own = Contour(Q).sample(k)
        if (np.max(np.abs(own.points - samples.points)) > 1e-3
                or np.min(np.sum(own.normals * samples.normals, axis=1)) < 1 - 1e-6):
            raise DriverConfigError(f"the samples are not those of a closed quadratic B-spline with {n} control "
                                    "points (protocol.contour): the board could not search along them")
        return Q

    async def _configure_search(self, k: int, params: edge_kernel.EdgeSearch, until: float) -> None:
        want = vme.Configure(self.control_points, k, params.search_range, params.threshold, params.saturation,
                             _POLARITY[params.polarity], self.chunk_samples)
        if want != self._configured:
            await self.line.request(want, vme.frame_size(0), until)
            self._configured = want

    async def _search_edges(self, samples: Samples, params: edge_kernel.EdgeSearch) -> tuple[edge_kernel.Edges, float]:
        Q = self._control_points(samples)
        k = len(samples.points)
        await self._configure_search(k, params, self.clock.now() + self.timeout)
        Qq = vme.quantised_points(Q)
        board = Contour(Qq).sample(k)
        # The board measures from its own (rounded) samples: carry its offsets over to ours.
        shift = np.sum((board.points - samples.points) * samples.normals, axis=1)
        offsets = np.full(k, np.nan)
        confidence = np.zeros(k)
        exposure = await self._search_once(vme.Search(Qq), k, offsets, confidence)
        offsets = offsets + shift
        found = np.isfinite(offsets)
        edges = edge_kernel.Edges(offsets=offsets, strength=confidence * params.saturation,
                                  confidence=np.where(found, confidence, 0.0), found=found)
        return edges, exposure

    async def _search_once(self, request: vme.Search, k: int, offsets: FloatArray, confidence: FloatArray) -> float:
        """Fill ``offsets`` and ``confidence`` from the board's chunks; returns the exposure time."""
        line, clock = self.line, self.clock
        chunks = [min(self.chunk_samples, k - f) for f in range(0, k, self.chunk_samples)]
        sizes = [vme.frame_size(3 + 3 * c) for c in chunks]
        budget_end = clock.now() + self.cycle_budget
        exchange = line.wire_time(len(vme.encode_frame(request, 1)) + sum(sizes)) + line.reply_margin
        while True:
            seq = line.send(request)
            t_sent = clock.now() + line.queued
            first_due = t_sent + line.wire_time(len(vme.encode_frame(request, 1)) + sizes[0]) + line.reply_margin
            exposure = None
            received = 0
            deadline = first_due
            while received < len(chunks) and (got := await line.receive(deadline)) is not None:
                packet, size, t = got
                if packet.seq == seq and packet.type is vme.MsgType.ERROR:
                    self._configured = None  # a board that lost its configuration (a reset) is set up anew
                    error = vme.BoardError.parse(packet.body)
                    raise BoardRefusal(f"the frame grabber refused SEARCH: {error.code.name} {error.text}")
                if packet.seq != seq or packet.type is not vme.MsgType.EDGES:
                    line.stats.stale += 1
                    continue
                try:
                    chunk = vme.EdgeChunk.parse(packet.body)
                    if chunk.first % self.chunk_samples or chunk.first + len(chunk.offsets) > k:
                        raise vme.MessageError(f"EDGES chunk at {chunk.first} of {len(chunk.offsets)} samples")
                except vme.MessageError as err:
                    line.stats.rejected += 1
                    log.debug("rejected an edge chunk: %s", err)
                    continue
                part = slice(chunk.first, chunk.first + len(chunk.offsets))
                offsets[part], confidence[part] = chunk.offsets, chunk.confidence
                received += 1
                if exposure is None:
                    exposure = t - line.wire_time(size) - chunk.age
                deadline = t_sent + exchange
            if exposure is not None:
                self._missed_in_a_row = 0
                return exposure
            if clock.now() + exchange > budget_end:
                line.stats.missed += 1
                self._missed_in_a_row += 1
                if self._missed_in_a_row >= self.missed_limit:
                    self._missed_in_a_row = 0
                    raise DriverTimeoutError(f"no edge reply to {self.missed_limit} searches in a row on "
                                             f"{line.port}: the board or its line is gone")
                return clock.now()
            line.stats.retries += 1

    # -- raw frames -----------------------------------------------------------------------------

    async def _read_frame(self) -> tuple[NDArray[np.uint8], float]:
        caps = self.capabilities
        h, w = caps.height, caps.width
        image = np.zeros((h, w), dtype=np.uint8)
        missing = set(range(h))
        exposure: float | None = None
        expose = True
        until = self.clock.now() + self.timeout
        row_bytes = vme.frame_size(2 + w)
        while missing or exposure is None:
            first = min(missing) if missing else 0
            count = 0
            while first + count in missing:
                count += 1
            seq = self.line.send(vme.RawRequest(expose, first, count))
            attempt = (self.clock.now() + self.line.queued + self.line.wire_time(count * row_bytes + vme.frame_size(4) + 11)
                       + self.line.reply_margin)
            while (got := await self.line.receive(min(attempt, until))) is not None:
                packet, size, t = got
                # Rows still coming, or an earlier request's reply still going out before this one's:
                # late only once the line has been quiet for the margin. Asked again while the board
                # still sent, each request queued behind the last and was given up before its turn.
                attempt = max(attempt, t + self.line.reply_margin)
                if packet.seq != seq:
                    self.line.stats.stale += 1
                    continue
                try:
                    if packet.type is vme.MsgType.RAW_ROW:
                        row = vme.RawRow.parse(packet.body)
                        if row.row in missing and len(row.pixels) == w:
                            image[row.row] = row.pixels
                            missing.discard(row.row)
                        expose = False  # the board has exposed: gaps are filled from the same exposure
                    elif packet.type is vme.MsgType.RAW_END:
                        end = vme.RawEnd.parse(packet.body)
                        expose = False
                        if exposure is None:
                            exposure = t - self.line.wire_time(size) - end.age
                        break
                except vme.MessageError:
                    self.line.stats.rejected += 1
            if self.clock.now() >= until:
                raise DriverTimeoutError(f"raw frame incomplete after {self.timeout} s: {len(missing)} rows missing")
            if missing or exposure is None:
                self.line.stats.retries += 1
        return image, exposure


class VmeArm(Arm):
    """The manipulator board: joint states, unacknowledged velocity commands, STOP with an ACK.

    Options (``[arm.options]``): ``port``, ``baud``, ``parity``, ``stop_bits``, ``reply_margin`` as
    for :class:`VmeFrameGrabber`, and ``timeout`` (s). Limits, feedback rate and the board's own
    command watchdog come from the board (HELLO). ``watchdog_trips`` counts the board's reports that
    its watchdog stopped the arm.
    """

    def __init__(
        self,
        *,
        clock: Clock,
        port: str = "/dev/ttyUSB1",
        baud: int = 38400,
        parity: str = "N",
        stop_bits: int = 1,
        reply_margin: float = 0.02,
        timeout: float = 1.0,
    ) -> None:
        super().__init__(clock=clock, timeout=timeout)
        self.line = _Line(clock, port, baud, parity, stop_bits, reply_margin)
        self._capabilities: ArmCapabilities | None = None
        self.watchdog_trips = 0

    @property
    def capabilities(self) -> ArmCapabilities:
        if self._capabilities is None:
            raise DriverError("VmeArm: capabilities are known once configured (HELLO)")
        return self._capabilities

    def _until(self) -> float:
        return self.clock.now() + self.timeout

    async def _on_configure(self) -> None:
        self.line.open()
        got = await self.line.request(vme.Hello(), vme.frame_size(11 + 12 * 6), self._until())
        info = vme.parse_hello_reply(got[0].body)
        if not isinstance(info, vme.ArmInfo) or info.version != vme.VERSION:
            raise DriverConnectionError(f"the board on {self.line.port} is not a version {vme.VERSION} manipulator: {info}")
        self._capabilities = ArmCapabilities(
            joint_count=len(info.velocity_limits), velocity_limits=info.velocity_limits,
            position_lower=info.position_lower, position_upper=info.position_upper,
            feedback_rate=info.feedback_rate, command_timeout=info.command_timeout or None,
        )
        await self._ack(vme.Enable(False))

    async def _on_activate(self) -> None:
        await self._ack(vme.Enable(True))

    async def _on_deactivate(self) -> None:
        await self._ack(vme.Enable(False))

    def _on_close(self) -> None:
        """Leave the arm safe: a STOP and a disable go out (unacknowledged) before the port closes."""
        if self.line.is_open:
            try:
                self.line.send(vme.Empty(vme.MsgType.STOP))
                self.line.send(vme.Enable(False))
            finally:
                self.line.close()

    async def _ack(self, message: vme.Message) -> None:
        await self.line.request(message, vme.frame_size(0), self._until())

    async def _handle_reports(self) -> None:
        await self.line.drain()
        reports, self.line.reports[:] = list(self.line.reports), []
        for packet in reports:
            if packet.type is vme.MsgType.WATCHDOG:
                self.watchdog_trips += 1
                log.warning("VmeArm: the board's watchdog stopped the arm (%s)", vme.Watchdog.parse(packet.body))
            elif packet.type is vme.MsgType.ERROR:
                error = vme.BoardError.parse(packet.body)
                raise DriverError(f"VmeArm: the board refused a command: {error.code.name} {error.text}")

    async def _read_state(self) -> JointState:
        n = self.capabilities.joint_count
        packet, size, t = await self.line.request(vme.Empty(vme.MsgType.STATE_REQUEST), vme.frame_size(2 + 6 * n),
                                                  self._until())
        if packet.type is not vme.MsgType.STATE:
            raise DriverError(f"VmeArm: a {packet.type.name} answered STATE_REQUEST")
        state = vme.State.parse(packet.body, n)
        return JointState(state.position, state.velocity, t - self.line.wire_time(size) - state.age)

    async def _command_velocities(self, qdot: FloatArray) -> None:
        await self._handle_reports()
        try:
            self.line.send(vme.Velocity(qdot))
        except vme.MessageError as err:
            raise DriverLimitError(f"VmeArm: {err}") from err

    async def _stop(self) -> None:
        await self._ack(vme.Empty(vme.MsgType.STOP))
