"""What a test, a benchmark or a scenario needs to run ``contourd`` as a process on this machine: a
free loopback port, and a datagram socket standing in for systemd's ``$NOTIFY_SOCKET``, whose
``READY=1`` says the daemon is up."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path


def free_port() -> int:
    """A TCP port on 127.0.0.1 free at the moment of asking."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class NotifyListener:
    """A datagram socket at ``path``, as systemd's notify socket; every datagram is kept with the
    time (monotonic s) it arrived.

    A thread receives them as they come: read only when asked, queued datagrams got the time they
    were read, so the watchdog's pings looked bunched up and their gaps measured the reader."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(self.path))
        self.sock.settimeout(0.05)  # how soon the thread sees close()
        self.messages: list[tuple[float, str]] = []
        self._arrived = threading.Condition()
        self._open = True
        self._thread = threading.Thread(target=self._receive, name="notify-listener", daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        while self._open:
            try:
                data = self.sock.recv(4096).decode()
            except TimeoutError:
                continue
            except OSError:  # closed under us
                return
            with self._arrived:
                self.messages.append((time.monotonic(), data))
                self._arrived.notify_all()

    def wait_for(self, line: str, timeout: float) -> float:
        """When the first datagram with ``line`` arrived. ``TimeoutError`` if none did within
        ``timeout`` s (one already received counts)."""
        deadline = time.monotonic() + timeout
        seen = 0
        with self._arrived:
            while True:
                for t, message in self.messages[seen:]:
                    if line in message.splitlines():
                        return t
                seen = len(self.messages)
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._arrived.wait(left)
            got = [m for _, m in self.messages]
        raise TimeoutError(f"no {line!r} from the daemon within {timeout} s; got {got}")

    def close(self) -> None:
        self._open = False
        self._thread.join(1.0)
        self.sock.close()
        self.path.unlink(missing_ok=True)
