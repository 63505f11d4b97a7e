"""The serial protocol of the two VME boards (frame grabber and manipulator), version 1.

Both boards talk to the host over their own asynchronous serial line (38400 baud, 8N1 in the
paper's system), where every byte counts: at 10 bits a byte that is 3840 bytes a second, 384 in a
10 Hz cycle. So the frame grabber searches edges itself and only the control points go down and
one compact edge offset per sample comes back.

Framing. A frame on the wire is ``COBS(type, seq, body, crc16) 0x00``: Consistent Overhead Byte
Stuffing removes every zero byte, so ``0x00`` only ever delimits frames and a receiver that starts
in the middle of one, or sees garbage, is back in step at the next zero. ``crc16`` is CRC-16/CCITT-
FALSE (poly 0x1021, init 0xFFFF, big-endian on the wire; check value 0x29B1 for ``b"123456789"``)
over the content's length (uint16, not sent), type, seq and body. The length is in because a
CRC without final XOR accepts its own frame with a zero byte appended, which is what a delimiter
turned into 0x01 by a bit error hands the decoder (``tests/protocol/test_vme.py`` found it). ``seq`` (0..255) numbers the host's requests; a reply echoes its request's
``seq`` so a late reply to a request already given up is recognised and dropped; the board's
unsolicited reports carry ``seq`` 0. Integers are little-endian. Overhead: 6 bytes per frame
below 254 bytes of content (type, seq, CRC, one COBS code byte, the delimiter), one more COBS
byte per further 254.

Encodings, chosen for the byte budget:

- control points: int16 pairs in 1/64 px (range +-512 px);
- edge offsets: int16 in 1/256 px (range +-128 px, enough for search ranges up to 127 px), with
  ``-32768`` for "no edge"; confidence: uint8, 0..255 for 0..1;
- joint positions: int32 in microradians; joint velocities: int16 in mrad/s in states, int32 in
  microradians per second in commands (a command must not be quantised coarser than its limits);
- ``age``: how long before the first byte of the reply went out the data was true (exposure, or
  sampling the joints): uint16 in 0.1 ms, uint32 in microseconds for a raw frame. The host derives
  the timestamp from when the reply arrived, so the board needs no clock shared with the host.

Bytes of one 10 Hz cycle with N control points, K samples in edge replies of at most C samples,
and J joints (``cycle_bytes`` computes it; N = 20, K = 40, C = 20, J = 6 below):

====================  ===================================  ==========
frame                  size                                 bytes
====================  ===================================  ==========
STATE_REQUEST          6                                    6
STATE                  6 + 2 + 6 J                          44
SEARCH                 6 + 4 N                              86
EDGES (each chunk)     6 + 3 + 3 k                          2 x 69
VELOCITY               6 + 4 J                              30
====================  ===================================  ==========

304 bytes, 79.2 ms at 38400 baud 8N1. A raw 256 x 256 frame is 256 RAW_ROW frames of at most
265 bytes (6 + 2 + 256 and a second COBS code byte) and a RAW_END of 10: 67 850 bytes, 17.67 s,
against the 65 536 bytes (17.07 s) of its pixels alone. Rows go in frames of their own so that a
bit error costs one row, which the host asks for again, and the CRC guards 2 kbit, not 500.

Decoding never trusts a frame: :func:`decode_frame` raises :class:`FramingError` (bad COBS),
:class:`CrcError` or :class:`MessageError` (unknown type, wrong length, bad field), all
:class:`ProtocolError`; :class:`Deframer` splits a byte stream at the delimiters and keeps
whatever follows for the next call.
"""

from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar

import numpy as np
from cobs import cobs
from numpy.typing import ArrayLike, NDArray

VERSION = 1
DELIMITER = b"\x00"
POINT_SCALE = 64.0  # control point units per pixel
OFFSET_SCALE = 256.0  # edge offset units per pixel
NO_EDGE = -32768
AGE_UNIT = 1e-4  # s per unit of a uint16 age
MAX_FRAME = 4096  # bytes of content: nothing longer is a frame of ours (a lost delimiter)

FloatArray = NDArray[np.float64]


class ProtocolError(ValueError):
    """Bytes that are not a valid frame or message. The frame is dropped, the stream goes on."""


class FramingError(ProtocolError):
    """The bytes between two delimiters are no valid COBS encoding, or too short or too long."""


class CrcError(ProtocolError):
    """The frame's CRC does not match its content: a bit error on the line."""


class MessageError(ProtocolError):
    """A frame with a good CRC whose type is unknown or whose body does not fit its type."""


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (the stdlib's ``crc_hqx`` with init 0xFFFF)."""
    return binascii.crc_hqx(data, 0xFFFF)


class MsgType(IntEnum):
    HELLO = 0x01
    CONFIGURE = 0x02
    SEARCH = 0x03
    RAW_REQUEST = 0x04
    STATE_REQUEST = 0x10
    VELOCITY = 0x11
    ENABLE = 0x12
    STOP = 0x13
    HELLO_REPLY = 0x81
    ACK = 0x82
    EDGES = 0x83
    RAW_ROW = 0x84
    RAW_END = 0x85
    STATE = 0x90
    WATCHDOG = 0xA0
    ERROR = 0xA1


class Board(IntEnum):
    FRAME_GRABBER = 1
    MANIPULATOR = 2


class ErrorCode(IntEnum):
    BAD_STATE = 1  # e.g. SEARCH before CONFIGURE, VELOCITY while disabled
    BAD_REQUEST = 2  # a field out of range, a contour of the wrong size
    LIMIT = 3  # a velocity beyond the board's limits: refused, the arm keeps the last command
    OVERRUN = 4  # the board's receive buffer overflowed


class Polarity(IntEnum):
    ANY = 0
    DARK_INSIDE = 1
    LIGHT_INSIDE = 2


def _need(body: bytes, size: int, what: str) -> None:
    if len(body) != size:
        raise MessageError(f"{what}: body of {len(body)} bytes, expected {size}")


@dataclass(frozen=True, slots=True)
class Hello:
    """Host to board: which protocol version the host speaks."""

    TYPE: ClassVar[MsgType] = MsgType.HELLO
    version: int = VERSION

    def body(self) -> bytes:
        return struct.pack("<B", self.version)

    @classmethod
    def parse(cls, body: bytes) -> Hello:
        _need(body, 1, "HELLO")
        return cls(body[0])


@dataclass(frozen=True, slots=True)
class GrabberInfo:
    """Frame-grabber board to host: its version and camera size (pixels)."""

    TYPE: ClassVar[MsgType] = MsgType.HELLO_REPLY
    width: int
    height: int
    version: int = VERSION

    def body(self) -> bytes:
        return struct.pack("<BBHH", self.version, Board.FRAME_GRABBER, self.width, self.height)


@dataclass(frozen=True, slots=True, eq=False)
class ArmInfo:
    """Manipulator board to host: version, joint count, its limits (rad, rad/s), the rate of its
    joint feedback (Hz) and its command watchdog (s, 0 for none)."""

    TYPE: ClassVar[MsgType] = MsgType.HELLO_REPLY
    velocity_limits: FloatArray
    position_lower: FloatArray
    position_upper: FloatArray
    feedback_rate: float
    command_timeout: float
    version: int = VERSION

    def body(self) -> bytes:
        n = len(self.velocity_limits)
        head = struct.pack("<BBBff", self.version, Board.MANIPULATOR, n, self.feedback_rate, self.command_timeout)
        arrays = np.concatenate([self.velocity_limits, self.position_lower, self.position_upper])
        return head + arrays.astype("<f4").tobytes()


def parse_hello_reply(body: bytes) -> GrabberInfo | ArmInfo:
    """A HELLO_REPLY from either board."""
    if len(body) < 2:
        raise MessageError("HELLO_REPLY: too short")
    version, board = body[0], body[1]
    if board == Board.FRAME_GRABBER:
        _need(body, 6, "HELLO_REPLY (frame grabber)")
        _, _, w, h = struct.unpack("<BBHH", body)
        return GrabberInfo(w, h, version)
    if board == Board.MANIPULATOR:
        if len(body) < 11:
            raise MessageError("HELLO_REPLY (manipulator): too short")
        _, _, n, rate, timeout = struct.unpack_from("<BBBff", body)
        _need(body, 11 + 12 * n, "HELLO_REPLY (manipulator)")
        a = np.frombuffer(body, dtype="<f4", offset=11).astype(np.float64).reshape(3, n)
        return ArmInfo(a[0], a[1], a[2], float(rate), float(timeout), version)
    raise MessageError(f"HELLO_REPLY: unknown board {board}")


@dataclass(frozen=True, slots=True)
class Configure:
    """Host to frame grabber: contours of ``n_control`` points, ``n_samples`` samples searched
    ``search_range`` px each side, edges above ``threshold`` (grey levels / px, full confidence at
    ``saturation``) of ``polarity``, replies in chunks of at most ``chunk`` samples."""

    TYPE: ClassVar[MsgType] = MsgType.CONFIGURE
    n_control: int
    n_samples: int
    search_range: int
    threshold: float
    saturation: float
    polarity: Polarity
    chunk: int

    _FORMAT: ClassVar[str] = "<BBBffBB"

    def body(self) -> bytes:
        return struct.pack(self._FORMAT, self.n_control, self.n_samples, self.search_range, self.threshold,
                           self.saturation, self.polarity, self.chunk)

    @classmethod
    def parse(cls, body: bytes) -> Configure:
        _need(body, struct.calcsize(cls._FORMAT), "CONFIGURE")
        n, k, r, thr, sat, pol, chunk = struct.unpack(cls._FORMAT, body)
        if pol not in Polarity._value2member_map_:
            raise MessageError(f"CONFIGURE: unknown polarity {pol}")
        if n < 4 or k < 1 or not 1 <= r <= 127 or chunk < 1:
            raise MessageError(f"CONFIGURE: bad sizes N={n}, K={k}, R={r}, chunk={chunk}")
        if not (math.isfinite(thr) and math.isfinite(sat) and thr > 0 and sat > 0):
            raise MessageError(f"CONFIGURE: bad threshold {thr} or saturation {sat}")
        return cls(n, k, r, thr, sat, Polarity(pol), chunk)


def _quantise(values: ArrayLike, scale: float, lo: int, hi: int, what: str) -> NDArray[np.int64]:
    v = np.rint(np.asarray(values, dtype=float) * scale)
    if not np.all(np.isfinite(v)) or np.any(v < lo) or np.any(v > hi):
        raise MessageError(f"{what} out of the encodable range [{lo / scale}, {hi / scale}]")
    return v.astype(np.int64)


@dataclass(frozen=True, slots=True, eq=False)
class Search:
    """Host to frame grabber: the current contour's control points ``(N, 2)`` px; search around it."""

    TYPE: ClassVar[MsgType] = MsgType.SEARCH
    control_points: FloatArray

    def body(self) -> bytes:
        q = _quantise(self.control_points, POINT_SCALE, -32768, 32767, "control points")
        return q.astype("<i2").tobytes()

    @classmethod
    def parse(cls, body: bytes, n_control: int) -> Search:
        _need(body, 4 * n_control, "SEARCH")
        q = np.frombuffer(body, dtype="<i2").astype(np.float64).reshape(n_control, 2) / POINT_SCALE
        return cls(q)


def quantised_points(control_points: ArrayLike) -> FloatArray:
    """The control points as the board receives them (rounded to 1/64 px)."""
    return _quantise(control_points, POINT_SCALE, -32768, 32767, "control points") / POINT_SCALE


@dataclass(frozen=True, slots=True, eq=False)
class EdgeChunk:
    """Frame grabber to host: edges of samples ``first .. first + len - 1``: ``offsets`` px (NaN
    for no edge), ``confidence`` in [0, 1]; ``age`` s from exposure to the reply."""

    TYPE: ClassVar[MsgType] = MsgType.EDGES
    first: int
    age: float
    offsets: FloatArray
    confidence: FloatArray

    def body(self) -> bytes:
        off = np.where(np.isnan(self.offsets), NO_EDGE / OFFSET_SCALE, self.offsets)
        o = _quantise(off, OFFSET_SCALE, NO_EDGE, 32767, "edge offsets")
        c = np.clip(np.rint(np.asarray(self.confidence) * 255.0), 0, 255).astype(np.uint8)
        rec = np.zeros(len(o), dtype=[("o", "<i2"), ("c", "u1")])
        rec["o"], rec["c"] = o, c
        return struct.pack("<BH", self.first, _age16(self.age)) + rec.tobytes()

    @classmethod
    def parse(cls, body: bytes) -> EdgeChunk:
        if len(body) < 3 or (len(body) - 3) % 3:
            raise MessageError(f"EDGES: body of {len(body)} bytes is not 3 + 3 k")
        first, age = struct.unpack_from("<BH", body)
        rec = np.frombuffer(body, dtype=[("o", "<i2"), ("c", "u1")], offset=3)
        none = rec["o"] == NO_EDGE
        offsets = np.where(none, np.nan, rec["o"] / OFFSET_SCALE)
        confidence = np.where(none, 0.0, rec["c"] / 255.0)
        return cls(first, age * AGE_UNIT, offsets, confidence)


def _age16(age: float) -> int:
    return int(min(65535, max(0, round(age / AGE_UNIT))))


@dataclass(frozen=True, slots=True)
class RawRequest:
    """Host to frame grabber: send rows ``first .. first + count - 1`` of the frame, exposing a new
    one first if ``expose`` (else resending rows of the last, to fill gaps)."""

    TYPE: ClassVar[MsgType] = MsgType.RAW_REQUEST
    expose: bool
    first: int
    count: int

    def body(self) -> bytes:
        return struct.pack("<BHH", int(self.expose), self.first, self.count)

    @classmethod
    def parse(cls, body: bytes) -> RawRequest:
        _need(body, 5, "RAW_REQUEST")
        expose, first, count = struct.unpack("<BHH", body)
        return cls(bool(expose), first, count)


@dataclass(frozen=True, slots=True, eq=False)
class RawRow:
    """Frame grabber to host: one row of 8-bit pixels."""

    TYPE: ClassVar[MsgType] = MsgType.RAW_ROW
    row: int
    pixels: NDArray[np.uint8]

    def body(self) -> bytes:
        return struct.pack("<H", self.row) + np.asarray(self.pixels, dtype=np.uint8).tobytes()

    @classmethod
    def parse(cls, body: bytes) -> RawRow:
        if len(body) < 3:
            raise MessageError("RAW_ROW: too short")
        return cls(struct.unpack_from("<H", body)[0], np.frombuffer(body, dtype=np.uint8, offset=2))


@dataclass(frozen=True, slots=True)
class RawEnd:
    """Frame grabber to host: the rows asked for are sent; ``age`` s since their exposure."""

    TYPE: ClassVar[MsgType] = MsgType.RAW_END
    age: float

    def body(self) -> bytes:
        return struct.pack("<I", min(2**32 - 1, max(0, round(self.age * 1e6))))

    @classmethod
    def parse(cls, body: bytes) -> RawEnd:
        _need(body, 4, "RAW_END")
        return cls(struct.unpack("<I", body)[0] * 1e-6)


@dataclass(frozen=True, slots=True, eq=False)
class State:
    """Manipulator to host: joint ``position`` (rad) and ``velocity`` (rad/s), sampled ``age`` s ago."""

    TYPE: ClassVar[MsgType] = MsgType.STATE
    age: float
    position: FloatArray
    velocity: FloatArray

    def body(self) -> bytes:
        q = _quantise(self.position, 1e6, -(2**31), 2**31 - 1, "joint positions")
        v = np.clip(np.rint(np.asarray(self.velocity) * 1e3), -32768, 32767)
        return struct.pack("<H", _age16(self.age)) + q.astype("<i4").tobytes() + v.astype("<i2").tobytes()

    @classmethod
    def parse(cls, body: bytes, joints: int) -> State:
        _need(body, 2 + 6 * joints, "STATE")
        age = struct.unpack_from("<H", body)[0] * AGE_UNIT
        q = np.frombuffer(body, dtype="<i4", count=joints, offset=2) * 1e-6
        v = np.frombuffer(body, dtype="<i2", count=joints, offset=2 + 4 * joints) * 1e-3
        return cls(age, q, v)


@dataclass(frozen=True, slots=True, eq=False)
class Velocity:
    """Host to manipulator: joint velocities (rad/s); unacknowledged, the next cycle sends the next."""

    TYPE: ClassVar[MsgType] = MsgType.VELOCITY
    qdot: FloatArray

    def body(self) -> bytes:
        return _quantise(self.qdot, 1e6, -(2**31), 2**31 - 1, "joint velocities").astype("<i4").tobytes()

    @classmethod
    def parse(cls, body: bytes, joints: int) -> Velocity:
        _need(body, 4 * joints, "VELOCITY")
        return cls(np.frombuffer(body, dtype="<i4") * 1e-6)


@dataclass(frozen=True, slots=True)
class Enable:
    """Host to manipulator: allow (or forbid) motion; answered by ACK. Disabling stops the arm."""

    TYPE: ClassVar[MsgType] = MsgType.ENABLE
    on: bool

    def body(self) -> bytes:
        return bytes([int(self.on)])

    @classmethod
    def parse(cls, body: bytes) -> Enable:
        _need(body, 1, "ENABLE")
        return cls(bool(body[0]))


@dataclass(frozen=True, slots=True)
class Empty:
    """A message without a body: STATE_REQUEST, STOP, and the ACK of CONFIGURE, ENABLE and STOP."""

    kind: MsgType

    @property
    def TYPE(self) -> MsgType:  # noqa: N802 - the same attribute as the other messages
        return self.kind

    def body(self) -> bytes:
        return b""


@dataclass(frozen=True, slots=True)
class Watchdog:
    """Manipulator to host, unsolicited: no command for ``timeout`` s, so it stopped the arm."""

    TYPE: ClassVar[MsgType] = MsgType.WATCHDOG
    timeout: float
    trips: int

    def body(self) -> bytes:
        return struct.pack("<HH", min(65535, round(self.timeout * 1e3)), min(65535, self.trips))

    @classmethod
    def parse(cls, body: bytes) -> Watchdog:
        _need(body, 4, "WATCHDOG")
        ms, trips = struct.unpack("<HH", body)
        return cls(ms * 1e-3, trips)


@dataclass(frozen=True, slots=True)
class BoardError:
    """Board to host: a request was refused (echoing its seq) or something went wrong (seq 0)."""

    TYPE: ClassVar[MsgType] = MsgType.ERROR
    code: ErrorCode
    text: str

    def body(self) -> bytes:
        return bytes([self.code]) + self.text.encode("utf-8")[:200]

    @classmethod
    def parse(cls, body: bytes) -> BoardError:
        if not body or body[0] not in ErrorCode._value2member_map_:
            raise MessageError("ERROR: missing or unknown error code")
        return cls(ErrorCode(body[0]), body[1:].decode("utf-8", errors="replace"))


Message = (Hello | GrabberInfo | ArmInfo | Configure | Search | EdgeChunk | RawRequest | RawRow | RawEnd | State
           | Velocity | Enable | Empty | Watchdog | BoardError)


@dataclass(frozen=True, slots=True)
class Packet:
    """One decoded frame: its type, sequence number and raw body (parse it with the message class)."""

    type: MsgType
    seq: int
    body: bytes


def _frame_crc(content: bytes) -> int:
    return crc16(struct.pack("<H", len(content)) + content)


def encode_frame(message: Message, seq: int) -> bytes:
    """The bytes on the wire for ``message`` with sequence number ``seq``, delimiter included."""
    content = struct.pack("<BB", message.TYPE, seq & 0xFF) + message.body()
    return cobs.encode(content + struct.pack(">H", _frame_crc(content))) + DELIMITER


def frame_size(body_len: int) -> int:
    """Wire bytes of a frame whose body has ``body_len`` bytes, if its content holds no run of 254
    non-zero bytes (at most one more COBS byte per 254 otherwise)."""
    n = body_len + 4
    return n + 1 + n // 254 + 1


def decode_frame(chunk: bytes) -> Packet:
    """The packet in ``chunk`` (the bytes between two delimiters). Raises a :class:`ProtocolError`."""
    if len(chunk) < 5 or len(chunk) > MAX_FRAME:
        raise FramingError(f"a frame of {len(chunk)} bytes is not one of ours")
    try:
        content = cobs.decode(chunk)
    except cobs.DecodeError as err:
        raise FramingError(f"bad COBS: {err}") from None
    if len(content) < 4:
        raise FramingError("frame too short")
    if _frame_crc(content[:-2]) != struct.unpack(">H", content[-2:])[0]:
        raise CrcError("CRC mismatch")
    try:
        kind = MsgType(content[0])
    except ValueError:
        raise MessageError(f"unknown message type 0x{content[0]:02x}") from None
    return Packet(kind, content[1], content[2:-2])


class Deframer:
    """Splits a byte stream into frames at the delimiters; keeps a partial frame for the next call.

    A run of more than :data:`MAX_FRAME` bytes without a delimiter (a delimiter lost to a bit error)
    is cut off, so the buffer cannot grow without bound; what is cut off fails to decode.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()

    def feed(self, data: bytes) -> list[bytes]:
        """The complete chunks (delimiters removed, empty ones skipped) ``data`` finished."""
        self._buffer += data
        *chunks, rest = self._buffer.split(DELIMITER)
        self._buffer = bytearray(rest[-MAX_FRAME - 1:]) if len(rest) > MAX_FRAME else bytearray(rest)
        return [bytes(c) for c in chunks if c]

    def clear(self) -> None:
        self._buffer.clear()


def cycle_bytes(n_control: int, n_samples: int, chunk: int, joints: int) -> dict[str, int]:
    """Wire bytes of one cycle in each direction of both lines (see the table in the docstring)."""
    full, rest = divmod(n_samples, chunk)
    edges = full * frame_size(3 + 3 * chunk) + (frame_size(3 + 3 * rest) if rest else 0)
    return {
        "grabber_to_host": edges,
        "host_to_grabber": frame_size(4 * n_control),
        "arm_to_host": frame_size(2 + 6 * joints),
        "host_to_arm": frame_size(0) + frame_size(4 * joints),
    }
