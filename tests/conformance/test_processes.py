"""The suite's CLI against the emulators in other processes, as a third party would run it against
hardware: the ``vme`` boards behind real pty pairs (``python -m sim boards``) and the ``can`` drives
behind socketcand on a loopback TCP port (``python -m sim drives``), in wall time on the monotonic
clock. Slow (about 25 s of real time): ``-m slow``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest

pytestmark = pytest.mark.slow


@contextmanager
def emulator(*args: str) -> Iterator[dict[str, Any]]:
    """``python -m sim ARGS`` until the block ends; yields its ready line (the first JSON line on stdout)."""
    proc = subprocess.Popen([sys.executable, "-m", "sim", *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("{"):
                yield json.loads(line)
                break
        else:
            raise AssertionError(f"the emulator exited ({proc.wait()}) before it was ready")
    finally:
        proc.terminate()
        proc.communicate(timeout=10)


def conformance(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "drivers.conformance", *args], capture_output=True, text=True,
                          timeout=240, check=False)


def test_the_vme_boards_over_pty_pairs_pass() -> None:
    with emulator("boards", "--baud", "921600") as ready:
        ports = [f"frame_grabber.port={ready['frame_grabber']}", f"arm.port={ready['arm']}", "baud=921600"]
        run = conformance("--frame-grabber", "vme", "--arm", "vme", *(a for p in ports for a in ("--option", p)))
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.splitlines()[-1] == "16 passed, 0 failed, 3 skipped"


def test_the_can_drives_over_socketcand_pass() -> None:
    with emulator("drives", "--socketcand", "127.0.0.1:0") as ready:
        assert ready["event"] == "ready"
        run = conformance("--arm", "can", "--option", "interface=socketcand", "--option", f"channel={ready['channel']}")
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.splitlines()[-1] == "9 passed, 0 failed, 10 skipped"
