"""systemd's notify protocol over ``$NOTIFY_SOCKET``: READY, STATUS, WATCHDOG, RELOADING, STOPPING.

A datagram of ``KEY=value`` lines to the socket systemd names in the environment (a path, or an
abstract socket when it starts with ``@``). Without ``$NOTIFY_SOCKET`` (not run by systemd) every
call is a no-op. ``$WATCHDOG_USEC`` gives the watchdog period; the control loop itself calls
:meth:`Notifier.tick` every cycle and the notifier pings at half that period, so a stuck loop (not
merely a live process) misses its pings and systemd restarts the service.
"""

from __future__ import annotations

import logging
import os
import socket
import time

log = logging.getLogger(__name__)


class Notifier:
    """Sends notifications to systemd, if it is listening."""

    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self._address = "\0" + address[1:] if address.startswith("@") else address
        self._socket: socket.socket | None = None
        if self._address:
            self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._socket.setblocking(False)  # the control loop sends: a full socket must not stall it
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        watched = usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid()))
        self.watchdog_interval = int(usec) / 2e6 if watched else None
        self._last_ping = float("-inf")
        self._last_tick: float | None = None
        self.dropped = 0

    @property
    def enabled(self) -> bool:
        return self._socket is not None

    def send(self, *lines: str) -> None:
        """One datagram of ``lines``; a failure is logged, never raised (systemd may be restarting),
        and a full socket drops the datagram rather than blocking."""
        if self._socket is None:
            return
        try:
            self._socket.sendto("\n".join(lines).encode(), self._address)
        except BlockingIOError:
            self.dropped += 1
        except OSError as err:
            log.warning("notify: cannot reach %s: %s", self._address.replace("\0", "@"), err)

    def ready(self, status: str) -> None:
        self.send("READY=1", f"STATUS={status}", f"MAINPID={os.getpid()}")

    def status(self, status: str) -> None:
        self.send(f"STATUS={status}")

    def reloading(self) -> None:
        self.send("RELOADING=1", f"MONOTONIC_USEC={time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000}")

    def reloaded(self, status: str) -> None:
        self.send("READY=1", f"STATUS={status}")

    def stopping(self) -> None:
        self.send("STOPPING=1")

    def tick(self) -> None:
        """Called by the control loop once a cycle: pings the watchdog at half its period, on the tick
        nearest to it. Waiting for the first tick past it made the gaps a whole cycle longer (0.3 s
        at 10 Hz for a half period of 0.2 s, measured), and a late cycle on top then came near the
        watchdog's own period."""
        if self.watchdog_interval is None:
            return
        now = time.monotonic()
        step = now - self._last_tick if self._last_tick is not None else 0.0
        self._last_tick = now
        if now - self._last_ping >= self.watchdog_interval - step / 2.0:
            self._last_ping = now
            self.send("WATCHDOG=1")

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None
