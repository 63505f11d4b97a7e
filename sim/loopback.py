"""What a test, a benchmark or a scenario needs to run ``contourd`` as a process on this machine: a
free loopback port, and a datagram socket standing in for systemd's ``$NOTIFY_SOCKET``, whose
``READY=1`` says the daemon is up."""

from __future__ import annotations

import socket
import time
from pathlib import Path


def free_port() -> int:
    """A TCP port on 127.0.0.1 free at the moment of asking."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class NotifyListener:
    """A datagram socket at ``path``, as systemd's notify socket; every datagram is kept with the
    time (monotonic s) it arrived."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(self.path))
        self.messages: list[tuple[float, str]] = []

    def wait_for(self, line: str, timeout: float) -> float:
        """Receive until a datagram has ``line``; return when it arrived. ``TimeoutError`` if none
        did within ``timeout`` s (one already received counts)."""
        deadline = time.monotonic() + timeout
        for t, message in self.messages:
            if line in message.splitlines():
                return t
        while time.monotonic() < deadline:
            self.sock.settimeout(max(0.01, deadline - time.monotonic()))
            try:
                data = self.sock.recv(4096).decode()
            except TimeoutError:
                break
            t = time.monotonic()
            self.messages.append((t, data))
            if line in data.splitlines():
                return t
        raise TimeoutError(f"no {line!r} from the daemon within {timeout} s; got {[m for _, m in self.messages]}")

    def close(self) -> None:
        self.sock.close()
        self.path.unlink(missing_ok=True)
