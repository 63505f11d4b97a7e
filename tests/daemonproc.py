"""``contourd`` as a subprocess for tests: free loopback ports, readiness through systemd's notify
protocol (the test is the service manager), and ``contourctl`` as the only way in."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sim.loopback import NotifyListener, free_port

BIN = Path(sys.executable).parent


class Daemon:
    def __init__(self, proc: subprocess.Popen[str], port: int, robot: str, notify: NotifyListener) -> None:
        self.proc, self.port, self.robot, self.notify = proc, port, robot, notify
        self.endpoint = f"tcp/127.0.0.1:{port}"

    def ctl(self, *args: str, timeout: float = 120.0, connect: str | None = None) -> subprocess.CompletedProcess[str]:
        return contourctl("--connect", connect or self.endpoint, "--robot", self.robot, *args, timeout=timeout)

    def ctl_json(self, *args: str, connect: str | None = None) -> dict:
        result = self.ctl("--json", *args, connect=connect)
        assert result.returncode == 0, result.stderr
        return json.loads(result.stdout)

    def terminate(self, timeout: float = 5.0) -> float:
        """SIGTERM; the seconds until the process exited."""
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout)
        return time.monotonic() - t0


def contourctl(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(BIN / "contourctl"), *args], capture_output=True, text=True, timeout=timeout)


@contextmanager
def contourd(tmp_path: Path, *args: str, robot: str = "r1", speed: float = 1.0, port: int | None = None,
             env: dict[str, str] | None = None, watchdog_usec: int | None = None, sim: bool = True) -> Iterator[Daemon]:
    """A ``contourd --sim`` on a free loopback port, ready (READY=1) when yielded; stopped after.
    With ``sim=False`` it runs the drivers its ``--config`` names (``speed`` is then unused)."""
    port = port or free_port()
    notify = NotifyListener(tmp_path / f"notify-{robot}.sock")
    environ = dict(os.environ, NOTIFY_SOCKET=str(notify.path), **(env or {}))
    if sim:
        environ["CONTOUR_SIM__SPEED"] = str(speed)
    if watchdog_usec is not None:
        environ["WATCHDOG_USEC"] = str(watchdog_usec)
    log = open(tmp_path / f"contourd-{robot}.log", "w")
    listen = ["--listen", f"tcp/127.0.0.1:{port}"]
    if "--connect" in args:  # a fleet's daemon reaches the others through the router only
        listen, environ["CONTOUR_ZENOH__LISTEN"] = [], "[]"
    command = [str(BIN / "contourd"), *(["--sim"] if sim else []), "--robot-id", robot,
               "--data-dir", str(tmp_path / robot), *listen, *args]
    proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, text=True, env=environ)
    daemon = Daemon(proc, port, robot, notify)
    try:
        try:
            notify.wait_for("READY=1", timeout=90.0)
        except TimeoutError:
            proc.kill()
            proc.wait()
            log.close()
            raise AssertionError("contourd did not become ready:\n" + (tmp_path / f"contourd-{robot}.log").read_text())
        yield daemon
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log.close()
        notify.close()
