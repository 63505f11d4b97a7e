"""systemd's notify protocol, received on a datagram socket the test binds (as systemd would)."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

from daemon.notify import Notifier


def _receive(sock: socket.socket) -> list[str]:
    out = []
    sock.settimeout(0.2)
    try:
        while True:
            out.append(sock.recv(4096).decode())
    except TimeoutError:
        return out


def test_ready_status_stopping_and_the_watchdog_at_half_its_period(tmp_path: Path) -> None:
    path = tmp_path / "notify.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(path))
        notifier = Notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "200000"})
        assert notifier.watchdog_interval == 0.1
        notifier.ready("idle")
        start = time.monotonic()
        while time.monotonic() - start < 0.35:
            notifier.tick()
            time.sleep(0.01)
        notifier.reloading()
        notifier.stopping()
        notifier.close()
        got = _receive(sock)
    assert got[0].splitlines()[:2] == ["READY=1", "STATUS=idle"] and f"MAINPID={os.getpid()}" in got[0]
    pings = [g for g in got if g == "WATCHDOG=1"]
    assert 3 <= len(pings) <= 5  # every 0.1 s over 0.35 s
    assert got[-2].startswith("RELOADING=1\nMONOTONIC_USEC=") and got[-1] == "STOPPING=1"


def test_abstract_socket_names_and_no_socket_at_all() -> None:
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        name = f"contourservo-test-{os.getpid()}"
        sock.bind("\0" + name)
        notifier = Notifier({"NOTIFY_SOCKET": "@" + name})
        notifier.status("hello")
        notifier.close()
        assert _receive(sock) == ["STATUS=hello"]
    silent = Notifier({})
    assert not silent.enabled and silent.watchdog_interval is None
    silent.ready("nobody listens")  # a no-op, not an error


def test_the_watchdog_is_not_ours_when_the_pid_differs() -> None:
    assert Notifier({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"}).watchdog_interval is None


def test_a_socket_nobody_reads_drops_messages_instead_of_blocking(tmp_path: Path) -> None:
    path = tmp_path / "full.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(path))
        notifier = Notifier({"NOTIFY_SOCKET": str(path)})
        start = time.monotonic()
        for _ in range(5000):
            notifier.status("x" * 100)
        assert time.monotonic() - start < 2.0 and notifier.dropped > 0
        notifier.close()
