"""The serial line model: every byte costs its bits at the baud, plus latency, plus injected faults.

A byte on an asynchronous line is a start bit, 8 data bits, an optional parity bit and 1 or 2 stop
bits (:attr:`LinkConfig.bits_per_byte`); back-to-back bytes of one direction follow each other
without gaps, and a direction sends one byte at a time, so a frame written while the previous one is
still going out waits for it. Each direction of a line is independent (full duplex), and the two
lines of the rig are independent of each other.

Faults (:class:`Faults`) act on each bit with probability ``bit_error_rate``: a flipped data bit
changes the byte (caught by parity if enabled, else left for the frame's CRC); a flipped start,
stop or parity bit is a framing or parity error, and the receiving UART drops the byte. Bytes are
also dropped with probability ``drop_rate`` (an overrun), and a cut line delivers nothing.

:class:`VirtualLine` runs a board behind one line in virtual time: its clock callback hands the board
each frame at the exact time its delimiter arrives, and the board's replies go out from that moment.
The host reaches it through :mod:`sim.vme.protocol_vlink` (``vlink://NAME``), found by name in
:data:`LINES`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from drivers.clock import VirtualClock
from protocol.vme import Deframer
from sim.vme.firmware import Firmware


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """One line: ``baud``, ``parity`` (adds a bit), ``stop_bits`` (1 or 2), ``latency`` (s, added
    to every byte, e.g. a converter's buffering), and the fault rates (see the module docstring)."""

    baud: int = 38400
    parity: bool = False
    stop_bits: int = 1
    latency: float = 0.0
    bit_error_rate: float = 0.0
    drop_rate: float = 0.0

    def __post_init__(self) -> None:
        if self.baud <= 0 or self.stop_bits not in (1, 2):
            raise ValueError(f"bad line: {self.baud} baud, {self.stop_bits} stop bits")
        if not (0 <= self.bit_error_rate < 1 and 0 <= self.drop_rate < 1 and self.latency >= 0):
            raise ValueError("fault rates must be within [0, 1) and latency >= 0")

    @property
    def bits_per_byte(self) -> int:
        return 1 + 8 + int(self.parity) + self.stop_bits

    @property
    def byte_time(self) -> float:
        return self.bits_per_byte / self.baud


class Faults:
    """The bytes that survive the line, and what they became (see the module docstring)."""

    def __init__(self, config: LinkConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.corrupted = 0  # bytes delivered with flipped data bits
        self.dropped = 0

    def apply(self, data: bytes) -> tuple[NDArray[np.intp], bytes]:
        """Indices into ``data`` of the bytes delivered, and their delivered values."""
        cfg = self.config
        values = np.frombuffer(data, dtype=np.uint8).copy()
        keep = np.ones(len(values), dtype=bool)
        if cfg.bit_error_rate > 0:
            flips = self.rng.random((len(values), cfg.bits_per_byte)) < cfg.bit_error_rate
            data_flips = flips[:, 1:9]
            mask = np.packbits(data_flips[:, ::-1], axis=1, bitorder="big")[:, 0]
            framing = flips[:, 0] | flips[:, 9 + int(cfg.parity):].any(axis=1)
            if cfg.parity:
                framing |= (data_flips.sum(axis=1) + flips[:, 9]) % 2 == 1
            keep &= ~framing
            values ^= np.where(keep, mask, 0).astype(np.uint8)
            self.corrupted += int(np.count_nonzero(keep & (mask != 0)))
        if cfg.drop_rate > 0:
            keep &= self.rng.random(len(values)) >= cfg.drop_rate
        self.dropped += int(len(values) - np.count_nonzero(keep))
        index = np.flatnonzero(keep)
        return index, values[index].tobytes()


class Direction:
    """One direction of a line: bytes in flight with their arrival times, and what was sent."""

    def __init__(self, config: LinkConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.faults = Faults(config, rng)
        self.cut = False
        self.busy_until = 0.0  # virtual time starts at 0 or later
        self.bytes_sent = 0
        self.transfers: list[tuple[float, float]] = []  # (start, end) on the wire of each write
        self.sent: set[bytes] = set()  # every write as sent, to audit what a receiver accepted
        self._flight: deque[list] = deque()  # [arrivals, data, position, zero indices]

    def send(self, data: bytes, t: float) -> float:
        """Put ``data`` on the wire from ``t`` (or when the direction is free); returns the end time."""
        bt = self.config.byte_time
        start = max(t, self.busy_until)
        end = start + len(data) * bt
        self.busy_until = end
        self.bytes_sent += len(data)
        self.transfers.append((start, end))
        self.sent.add(bytes(data))
        if self.cut or not data:
            return end
        index, values = self.faults.apply(data)
        if len(index):
            arrivals = start + (index + 1) * bt + self.config.latency
            zeros = np.flatnonzero(np.frombuffer(values, dtype=np.uint8) == 0)
            self._flight.append([arrivals, values, 0, zeros])
        return end

    def take(self, t: float) -> bytes:
        """The bytes that have arrived by ``t``, in order."""
        out = bytearray()
        while self._flight:
            entry = self._flight[0]
            arrivals, values, pos, _ = entry
            k = int(np.searchsorted(arrivals, t, side="right"))
            out += values[pos:k]
            if k < len(arrivals):
                entry[2] = max(pos, k)
                break
            self._flight.popleft()
        return bytes(out)

    def next_delimiter(self) -> float:
        """When the next frame delimiter (a zero byte) still in flight arrives; inf if none."""
        for arrivals, _, pos, zeros in self._flight:
            later = zeros[zeros >= pos]
            if len(later):
                return float(arrivals[later[0]])
        return math.inf


class BoardEnd:
    """A board at the far end of a line: both directions, and the board served with each frame at
    the time its delimiter arrived. The transport (virtual or pty) calls :meth:`serve`."""

    def __init__(self, config: LinkConfig, firmware: Firmware, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.config = config
        self.firmware = firmware
        self.down = Direction(config, rng)  # host to board
        self.up = Direction(config, rng)  # board to host
        self._deframer = Deframer()
        self.corrupt_accepted = 0  # frames the board decoded that differ from every frame sent

    def cut(self, cut: bool = True) -> None:
        """Cut (or mend) both directions: bytes sent while cut never arrive."""
        self.down.cut = self.up.cut = cut

    def set_bit_error_rate(self, rate: float) -> None:
        """Change both directions' bit-error rate from the next byte on (a line going bad mid-run)."""
        for direction in (self.down, self.up):
            direction.config = direction.faults.config = replace(direction.config, bit_error_rate=rate)

    def serve(self, now: float) -> None:
        """Hand the board every frame that has arrived by ``now``, each at its delimiter's time, and
        send its replies from that moment; then its unsolicited frames due at ``now``."""
        while (t := self.down.next_delimiter()) <= now:
            for chunk in self._deframer.feed(self.down.take(t)):
                good = self.firmware.rx_frames
                replies = self.firmware.receive(chunk, t)
                if self.firmware.rx_frames > good and chunk + b"\x00" not in self.down.sent:
                    self.corrupt_accepted += 1
                for frame in replies:
                    self.up.send(frame, t)
        self._deframer.feed(self.down.take(now))
        for frame in self.firmware.tick(now):
            self.up.send(frame, now)


class VirtualLine(BoardEnd):
    """A board behind a line in virtual time (see the module docstring). Close it to unhook it."""

    def __init__(self, clock: VirtualClock, config: LinkConfig, firmware: Firmware, seed: int = 0) -> None:
        super().__init__(config, firmware, seed)
        self.clock = clock
        self._unhook: Callable[[], None] | None = clock.on_advance(lambda _dt: self.service())

    def service(self) -> None:
        self.serve(self.clock.now())

    def close(self) -> None:
        if self._unhook is not None:
            self._unhook()
        self._unhook = None


LINES: dict[str, VirtualLine] = {}
"""Lines by name, for ``vlink://NAME`` ports; a scenario registers its lines and removes them."""
