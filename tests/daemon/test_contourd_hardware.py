"""``contourd`` on the emulated hardware in other processes, as it would run on the real thing: the
VME boards behind pty pairs (``python -m sim boards``), and the CAN drives behind socketcand with
the VME frame grabber on a pty next to them on one world (``python -m sim drives --grabber-pty``).
The daemon is started from a TOML configuration (no ``--sim``) and driven only through
``contourctl`` and its state stream; what the drives did is what the emulator reports."""

from __future__ import annotations

import json
import queue
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import pybullet_data
import pytest

from protocol.frames import inv_transform
from protocol.views import ViewSpec
from sim.spec import pose_errors
from sim.world import URDF, World, WorldConfig
from tests.daemon.test_contourd import StateLog, client
from tests.daemonproc import contourd

BAUD = 1_000_000
REPLY_MARGIN = 0.05
LOADED_HEARTBEAT_TIMEOUT = 2.0
"""The daemon's CAN heartbeat consumer for the drive tests (0.25 s by default): beside a sweep, the
emulated drives (another Python process) missed it and the daemon went to fault before the first
move. These tests measure the drives' own stop when the daemon dies, not the consumer."""

LOADED_IO_BUDGET = 2.0
LOADED_GRABBER_TIMEOUT = 26.5
LOADED_ARM_TIMEOUT = 5.0
"""The positioning test's timings, for a loaded machine (defaults: a cycle's I/O budget of 0.25 s,
the frame grabber's 2.65 s for a raw frame at 1 Mbaud, the arm's 1 s). The emulator is another
Python process that renders and sends every row and edge reply; with both cores busy (the suite
run beside a sweep, 2026-12-17) it was starved long enough that each default ran out in turn: a
raw frame while teaching, a cycle's edge searches mid-positioning, a joint state. The daemon then
went to ``fault``, as it should on such a machine. This test checks positioning over the boards,
not the host's speed; ``test_service.py`` checks the budget and the timeouts themselves."""
"""s a VME reply may come after its bits: the boards are a Python process on cores shared with the
daemon and the other tests, and answer up to ~90 ms late now and then (the default, 20 ms, is for
a board with its own CPU); a search missed three cycles in a row loses the contour."""
VIEWS = ("d=0.5,slant=15,tilt=0,roll=0", "d=0.58,slant=30,tilt=40,roll=12")
VIEW_ARGS = [arg for view in VIEWS for arg in ("--view", view)]


@dataclass
class Emulator:
    """An emulator process: its ready line, and every later JSON line of its stdout, as they come."""

    proc: subprocess.Popen[str]
    ready: dict[str, Any]
    lines: queue.Queue[dict[str, Any]] = field(default_factory=queue.Queue)

    def tell(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def next(self, kind: str, timeout: float = 10.0) -> dict[str, Any]:
        """The next line of ``kind`` (others before it are skipped)."""
        deadline = time.monotonic() + timeout
        while True:
            line = self.lines.get(timeout=max(0.0, deadline - time.monotonic()))
            if line.get("event") == kind:
                return line


def _read(stream: IO[str], into: queue.Queue[dict[str, Any]]) -> None:
    for line in stream:
        if line.strip():
            into.put(json.loads(line))


@contextmanager
def emulator(tmp_path: Path, command: str, *args: str) -> Iterator[Emulator]:
    """``python -m sim COMMAND ...`` until its first JSON line (ready); SIGTERM after, exit 0 asserted."""
    err_path = tmp_path / f"{command}.err"
    with (open(err_path, "w") as err,
          subprocess.Popen([sys.executable, "-m", "sim", command, *args], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, stderr=err, text=True) as proc):
        assert proc.stdout is not None and proc.stdin is not None
        lines: queue.Queue[dict[str, Any]] = queue.Queue()
        threading.Thread(target=_read, args=(proc.stdout, lines), daemon=True).start()
        try:
            try:
                ready = lines.get(timeout=60.0)
            except queue.Empty:
                raise AssertionError(f"python -m sim {command} not ready:\n{err_path.read_text()}") from None
            yield Emulator(proc, ready, lines)
        finally:
            proc.terminate()
            proc.stdin.close()
        assert proc.wait(timeout=20) == 0, err_path.read_text()


def _toml(value: Any) -> str:
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string for what we write (paths, endpoints)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def config(tmp_path: Path, tables: dict[str, dict[str, Any]]) -> Path:
    """A contourd.toml of ``tables`` plus the model the controller believes: the emulated arm's URDF
    and the world's nominal hand-eye transform (neither hardware backend declares them)."""
    model = {"urdf": str(Path(pybullet_data.getDataPath()) / URDF),
             "hand_eye": [list(row) for row in WorldConfig().fTc]}
    text = [f"[{name}]\n" + "".join(f"{k} = {_toml(v)}\n" for k, v in table.items())
            for name, table in {**tables, "model": model}.items()]
    path = tmp_path / "contourd.toml"
    path.write_text("\n".join(text))
    return path


def camera_errors(q: list[float], poses: dict[str, list[float]]) -> dict[str, float]:
    """How far the camera at joints ``q`` is from the taught view ``view0``, from PyBullet's ground
    truth: a world of our own, placed for the same views as the emulator's (the same placement, which
    the emulator's ``poses`` confirm), with the arm set to each configuration."""
    with World(WorldConfig()) as world:
        world.place_object_for([ViewSpec.parse(v).oTc() for v in VIEWS])
        np.testing.assert_allclose(np.array(world.placement_joints), np.array(list(poses.values())), atol=1e-9)
        wTo_inv = inv_transform(world.object_pose())
        world.reset_joints(q)
        achieved = wTo_inv @ world.camera_pose()
        world.reset_joints(poses["view0"])
        return pose_errors(achieved, wTo_inv @ world.camera_pose())


def _line(port: str) -> dict[str, Any]:
    """The options of a VME line to an emulated board."""
    return {"port": port, "baud": BAUD, "reply_margin": REPLY_MARGIN}


def _loaded_line(port: str, timeout: float) -> dict[str, Any]:
    """A line for a test that must pass on a loaded machine (see :data:`LOADED_IO_BUDGET`)."""
    return {**_line(port), "timeout": timeout}


def _joints(q: list[float]) -> str:
    return ",".join(f"{v:.6f}" for v in q)


def test_contourd_positions_the_arm_over_the_vme_boards_in_another_process(tmp_path: Path) -> None:
    with emulator(tmp_path, "boards", *VIEW_ARGS, "--baud", str(BAUD)) as boards:
        ports = boards.ready
        path = config(tmp_path, {
            "frame_grabber": {"backend": "vme"},
            "frame_grabber.options": _loaded_line(ports["frame_grabber"], LOADED_GRABBER_TIMEOUT),
            "arm": {"backend": "vme"}, "arm.options": _loaded_line(ports["arm"], LOADED_ARM_TIMEOUT),
            "vision": {"samples": 40}, "task": {"duration": 8.0}, "limits": {"io_budget": LOADED_IO_BUDGET}})
        with contourd(tmp_path, "--config", str(path), sim=False) as daemon:
            taught = daemon.ctl("teach", "goal", "--wait")
            assert taught.returncode == 0, taught.stderr
            moved = daemon.ctl("move", f"--joints={_joints(ports['poses']['view1'])}", "--wait")
            assert moved.returncode == 0, moved.stderr
            away = np.array(daemon.ctl_json("status")["data"]["state"]["joint_positions"])
            np.testing.assert_allclose(away, ports["poses"]["view1"], atol=0.01)
            result = daemon.ctl("position", "goal", "--wait")
            assert result.returncode == 0, result.stderr
            assert "[holding]" in result.stderr
            status = daemon.ctl_json("status")["data"]
            assert status["state"]["phase"] == "holding"
            assert status["backends"] == {"frame_grabber": "vme", "arm": "vme"}
            # converged as the daemon judges it (the error's window mean, said in the holding event);
            # one later sample of the state is that plus the tracker's noise
            reached = re.search(r"\[holding\] .* reached: shape error ([0-9.]+) px", result.stderr)
            assert reached is not None and float(reached.group(1)) < 0.1, result.stderr
            errors = camera_errors(status["state"]["joint_positions"], ports["poses"])
            print("positioned back to the taught view:", {k: round(v, 3) for k, v in errors.items()})
            assert errors["orientation_deg"] < 2.0 and errors["distance_mm"] < 2.0, errors
            took = daemon.terminate()
            print(f"SIGTERM to exit: {took:.3f} s")
            assert took < 2.0 and daemon.proc.returncode == 0


@contextmanager
def on_drives(tmp_path: Path) -> Iterator[tuple[Emulator, Any]]:
    """The CAN drives behind socketcand with the VME frame grabber on a pty, one world, and a contourd
    on them (``arm = "can"``); yields the emulator and the daemon."""
    with emulator(tmp_path, "drives", *VIEW_ARGS, "--socketcand", "127.0.0.1:0", "--grabber-pty",
                  "--baud", str(BAUD)) as drives:
        path = config(tmp_path, {
            "frame_grabber": {"backend": "vme"},
            "frame_grabber.options": _line(drives.ready["frame_grabber"]),
            "arm": {"backend": "can"},
            "arm.options": {"interface": "socketcand", "channel": drives.ready["channel"],
                            "heartbeat_timeout": LOADED_HEARTBEAT_TIMEOUT},
            "vision": {"samples": 40}, "task": {"duration": 8.0}})
        with contourd(tmp_path, "--config", str(path), sim=False) as daemon:
            yield drives, daemon


def _moving(log: StateLog) -> bool:
    return bool(log.states) and log.states[-1]["phase"] == "moving" \
        and max(map(abs, log.states[-1]["commanded_velocities"])) > 0.05


def test_every_drive_stops_within_250_ms_when_the_daemon_is_killed_mid_motion(tmp_path: Path) -> None:
    with on_drives(tmp_path) as (drives, daemon):
        session = client(daemon.endpoint)
        log = StateLog(session, daemon.robot)
        try:
            assert daemon.ctl("move", f"--joints={_joints(drives.ready['poses']['view1'])}").returncode == 0
            log.wait(_moving, 10.0)
            killed = time.monotonic()  # CLOCK_MONOTONIC: the emulator's clock too
            daemon.proc.kill()
            assert daemon.proc.wait(5) == -9
        finally:
            log.close()
            session.close()
        stopped: dict[int, float] = {}
        while len(stopped) < 6:
            event = drives.next("stopped")
            assert event["t"] > killed, event  # a stop of the kill's, not of before
            stopped[event["node"]] = event["since_last_target_s"]
        print("drives stopped after their last target (s):", stopped)
        assert sorted(stopped) == [1, 2, 3, 4, 5, 6]
        assert all(since <= 0.25 for since in stopped.values()), stopped
        drives.tell("status")
        status = drives.next("status")
        assert max(map(abs, status["joint_velocities"])) < 1e-3


def _fault_cycle(log: StateLog) -> tuple[dict[str, Any], dict[str, Any]]:
    """The last state before the fault and the first in it."""
    for before, state in zip(log.states, log.states[1:]):
        if state["phase"] == "fault" and before["phase"] != "fault":
            return before, state
    raise AssertionError("no transition to fault in the state stream")


@pytest.mark.parametrize("cause, cure", [("silence 3", "unsilence 3"), ("fault 2 0x2310", "clear 2")],
                         ids=["lost heartbeat", "drive fault"])
def test_a_drive_fault_stops_the_arm_in_the_cycle_and_reset_recovers_once_it_is_gone(
        tmp_path: Path, cause: str, cure: str) -> None:
    with on_drives(tmp_path) as (drives, daemon):
        session = client(daemon.endpoint)
        log = StateLog(session, daemon.robot)
        try:
            assert daemon.ctl("move", f"--joints={_joints(drives.ready['poses']['view1'])}").returncode == 0
            log.wait(_moving, 10.0)
            told = time.monotonic()
            drives.tell(cause)
            log.wait(lambda s: s.states[-1]["phase"] == "fault", 5.0)
            before, first = _fault_cycle(log)
            # the cycle before commanded motion: a lost heartbeat is seen LOADED_HEARTBEAT_TIMEOUT (2 s)
            # after the cause, in the move's exponential tail (gain 1.5/s, 0.048 to 0.06 rad/s there;
            # CI twice met 0.048 against the 0.05 that _moving asks for at the move's start)
            assert before["phase"] == "moving" and max(map(abs, before["commanded_velocities"])) > 0.01
            assert first["commanded_velocities"] == [0.0] * 6  # the fault's cycle commands zero
            fault = next(e for e in log.events if e["kind"] == "fault")
            print("fault:", fault["message"])
            quick_stops = {}
            while len(quick_stops) < 6:
                event = drives.next("quick_stop")
                quick_stops[event["node"]] = event["t"]
            # every drive brakes after the cause and before the fault's cycle is over (both clocks are
            # CLOCK_MONOTONIC): none is left to its own timeout of 200 ms without a target
            end = first["timing"]["t"] + 0.1
            print("quick stops before the end of the fault cycle (s):",
                  {n: round(end - t, 3) for n, t in sorted(quick_stops.items())})
            assert all(told < t < end for t in quick_stops.values()), (told, end, quick_stops)
            refused = daemon.ctl("reset")
            assert refused.returncode == 1 and refused.stderr.count("\n") == 1, refused.stderr
            print("reset while the cause is there:", refused.stderr.strip())
            assert daemon.ctl_json("status")["data"]["state"]["phase"] == "fault"
            drives.tell(cure)
            assert drives.next("ack")["command"] == cure
            reset = daemon.ctl("reset")
            assert reset.returncode == 0, reset.stderr
            assert daemon.ctl_json("status")["data"]["state"]["phase"] == "idle"
            moved = daemon.ctl("move", f"--joints={_joints(drives.ready['poses']['view0'])}", "--wait")
            assert moved.returncode == 0, moved.stderr  # the arm moves again
        finally:
            log.close()
            session.close()
