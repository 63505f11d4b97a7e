"""The pyserial port ``vlink://NAME``: the host's end of the :class:`~sim.vme.link.VirtualLine` ``NAME``.

pyserial finds it through ``serial.protocol_handler_packages`` (:func:`install` appends ``sim.vme``),
so the host driver opens it with ``serial.serial_for_url`` like any port and runs unchanged. Times
are on the line's virtual clock: a read that has to wait advances the clock (running the physics and
the boards) straight to the next arrival of a delimiter, from either end, or to the read's timeout,
so waiting costs exactly the bit time and nothing is polled. A write returns at once, like a
UART's transmit buffer; its bytes go out at the baud. Baud rate and framing come from the line's
:class:`~sim.vme.link.LinkConfig`, not from the port's settings.
"""

from __future__ import annotations

import math
import urllib.parse

import serial
from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from sim.vme import link


def install() -> None:
    """Let ``serial.serial_for_url`` open ``vlink://`` ports."""
    if "sim.vme" not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append("sim.vme")


class Serial(SerialBase):
    """pyserial's ``SerialBase`` over a :class:`~sim.vme.link.VirtualLine` (see the module docstring)."""

    def open(self) -> None:
        if self.is_open:
            raise SerialException("port is already open")
        parts = urllib.parse.urlsplit(self.portstr or "")
        line = link.LINES.get(parts.netloc)
        if parts.scheme != "vlink" or line is None:
            raise SerialException(f"no virtual line {self.portstr!r}; known: {sorted(link.LINES)}")
        self._line = line
        self._rx = bytearray()
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def _reconfigure_port(self, *args: object) -> None:
        """The line's own configuration holds: nothing to set."""

    def _check(self) -> link.VirtualLine:
        if not self.is_open:
            raise PortNotOpenError()
        return self._line

    def _collect(self) -> None:
        line = self._check()
        line.service()
        self._rx += line.up.take(line.clock.now())

    def _wait(self, deadline: float) -> bool:
        """Advance to the next delimiter's arrival at either end, or ``deadline``; False if at it."""
        line = self._check()
        now = line.clock.now()
        t = min(line.up.next_delimiter(), line.down.next_delimiter(), deadline)
        if t == math.inf:
            raise SerialException("read without timeout on a silent virtual line would wait forever")
        if t <= now:
            return now < deadline
        line.clock.advance_to(t)
        return True

    def _deadline(self) -> float:
        now = self._check().clock.now()
        return math.inf if self._timeout is None else now + self._timeout

    @property
    def in_waiting(self) -> int:
        self._collect()
        return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        deadline = self._deadline()
        while True:
            self._collect()
            if len(self._rx) >= size or not self._wait(deadline):
                out = bytes(self._rx[:size])
                del self._rx[:size]
                return out

    def read_until(self, expected: bytes = b"\n", size: int | None = None) -> bytes:
        deadline = self._deadline()
        while True:
            self._collect()
            i = self._rx.find(expected)
            end = i + len(expected) if i >= 0 else (size if size is not None and len(self._rx) >= size else -1)
            if end >= 0 or not self._wait(deadline):
                end = end if end >= 0 else len(self._rx)
                out = bytes(self._rx[:end])
                del self._rx[:end]
                return out

    def write(self, data: bytes) -> int:
        line = self._check()
        line.down.send(bytes(data), line.clock.now())
        return len(data)

    @property
    def out_waiting(self) -> int:
        line = self._check()
        return max(0, math.ceil((line.down.busy_until - line.clock.now()) / line.config.byte_time))

    def flush(self) -> None:
        line = self._check()
        if line.down.busy_until > line.clock.now():
            line.clock.advance_to(line.down.busy_until)

    def reset_input_buffer(self) -> None:
        self._collect()
        self._rx.clear()

    def reset_output_buffer(self) -> None:
        self._check()
