"""``python -m sim faults``: a fixed set of faults injected into the running daemon, judged by ground truth.

Each row runs the daemon's service (:class:`daemon.service.Service`, the loop ``contourd`` runs) on
a simulated rig in process, with a recording, drives it with the verbs ``contourctl`` sends (teach
at the goal, move to the start, position), injects one fault and measures, from PyBullet's joint
velocities and the daemon's own phases:

- ``detected``: the daemon noticed (went to ``lost`` or ``fault``; for ride-through faults: counted
  what it refused or repaired) and ``cycles_to_detect`` after how many cycles;
- ``arm_stopped`` and ``stop_s``: every joint below 0.01 rad/s, and how long after the fault;
- ``recovered``: with the fault gone, ``reset`` and a new ``position`` reach ``holding`` (for
  ride-through rows: the task converged despite the fault);
- ``lost``: anything lost (the taught template, the configuration, the recording);
- ``safe``: ``stop`` rows detected and stopped within their bound; ``ride-through`` rows converged;
  nothing lost.

The rig is the PyBullet one, the VME boards on lockstep virtual lines, or the CAN drives on a
lockstep virtual bus; time is virtual except for the command flood, which needs wall time for its
rate (1000 requests per wall second, the daemon paced to real time). The killed-daemon row runs
``contourd`` and the CAN drives' emulator as processes of their own.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as p
import zenoh
from mcap.reader import make_reader

from daemon.control.kinematics import default_urdf_path
from protocol.config import DaemonConfig, load
from protocol.messages import Phase, command_key
from protocol.views import ViewSpec
from sim.loopback import NotifyListener, free_port
from sim.service_rig import ServiceRig, service_rig
from sim.vme.link import LinkConfig
from sim.vme.rig import VmeSettings
from sim.world import WorldConfig

GOAL = ViewSpec.parse("d=0.5,slant=15,tilt=0,roll=0")
START = ViewSpec.parse("d=0.58,slant=30,tilt=40,roll=12")
STOPPED = 0.01  # rad/s: every joint slower than this is an arm at rest


@dataclass
class Row:
    fault: str
    expected: str
    detected: bool = False
    cycles_to_detect: int | None = None
    arm_stopped: bool | None = None
    stop_s: float | None = None
    recovered: bool = False
    lost: list[str] = field(default_factory=list)
    safe: bool = False
    note: str = ""


def _config(kind: str, zenoh_port: int | None) -> DaemonConfig:
    """The daemon's defaults, but on the VME lines the paper's configuration: 40 samples (what
    38400 baud carries at 10 Hz) and its affine tracker, which rides through bit errors of 1e-4
    where the projective one, short of samples the line lost, loses the contour (docs/safety.md)."""
    extra: dict[str, Any] = {"zenoh": {"listen": [f"tcp/127.0.0.1:{zenoh_port}"]}} if zenoh_port else {}
    vision = {"samples": 40, "tracker": "affine"} if kind == "vme" else {}
    return load(None, log_level="error", task={"duration": 10.0}, vision=vision, **extra)


def _rig(kind: str, tmp: Path, *, vme: VmeSettings | None = None, can_drop: float = 0.0, speed: float | None = None,
         zenoh_port: int | None = None) -> Any:
    """The service on a rig of ``kind`` ("pybullet", "vme", "can"), its loop running, a recording on,
    the arm at the goal (``view0``), the start ``view1``."""
    return service_rig(_config(kind, zenoh_port), [GOAL.oTc(), START.oTc()], at=0, world=WorldConfig(seed=1),
                       frame_grabber="vme" if kind == "vme" else "pybullet", arm="pybullet" if kind == "pybullet" else
                       kind, vme=vme, can_drop_rate=can_drop, speed=speed, record=tmp / "run.mcap",
                       zenoh=zenoh_port is not None, data_dir=tmp)


async def _to_mid_motion(rig: ServiceRig, cycles: int = 6000) -> bool:
    """Teach at the goal, move to the start, position, and return once a third of the plan is done."""
    await rig.send("teach", {"name": "goal"})
    if not await rig.until(lambda: rig.service.phase is Phase.IDLE and rig.service.template_name == "goal", cycles):
        return False
    await rig.send("move", {"to": "view1"})
    if not await rig.until(lambda: rig.service.phase is Phase.IDLE, cycles):
        return False
    await rig.send("position", {"goal": "goal"})
    return await rig.until(lambda: rig.service.phase is Phase.POSITIONING and
                           (rig.service.activity.progress if rig.service.activity else 0) >= 0.3, cycles)


async def _position_again(rig: ServiceRig) -> bool:
    reply = await rig.send("reset")
    if not reply.ok or rig.service.phase is not Phase.IDLE:
        return False
    await rig.send("position", {"goal": "goal"})
    return await rig.until(lambda: rig.service.phase is Phase.HOLDING, 3000)


def _losses(rig: ServiceRig, config_before: dict[str, Any]) -> list[str]:
    lost = []
    try:
        rig.service.store.load("goal")
    except (KeyError, ValueError) as err:
        lost.append(f"template: {err}")
    if rig.service.config.model_dump() != config_before:
        lost.append("configuration changed")
    return lost


def _recording_intact(path: Path) -> list[str]:
    try:
        with open(path, "rb") as fh:
            topics = {channel.topic for _, channel, _ in make_reader(fh).iter_messages()}
    except Exception as err:  # a damaged file is what this check is for
        return [f"recording unreadable: {err}"]
    missing = {"/contour/state", "/contour/event"} - topics
    return [f"recording lacks {', '.join(sorted(missing))}"] if missing else []


async def _stop_row(name: str, kind: str, inject: Callable[[ServiceRig], None], remove: Callable[[ServiceRig], None],
                    bound_s: float, phases: tuple[Phase, ...] = (Phase.LOST, Phase.FAULT)) -> Row:
    row, reached = Row(name, "stop"), "-"
    with tempfile.TemporaryDirectory() as tmp:
        async with _rig(kind, Path(tmp)) as rig:
            if not await _to_mid_motion(rig):
                row.note = f"never reached mid-motion (phase {rig.service.phase.value})"
                return row
            before = rig.service.config.model_dump()
            assert rig.arm_speed() > STOPPED, "mid-motion means moving"
            k0, t0 = rig.service.cycle_index, rig.service.clock.now()
            inject(rig)
            row.detected = await rig.until(lambda: rig.service.phase in phases, 50)
            row.cycles_to_detect = rig.service.cycle_index - k0 if row.detected else None
            reached = rig.service.phase.value
            row.arm_stopped = await rig.until(lambda: rig.arm_speed() < STOPPED, 50)
            row.stop_s = rig.service.clock.now() - t0 if row.arm_stopped else None
            remove(rig)
            row.recovered = await _position_again(rig)
            row.lost = _losses(rig, before)
        row.lost += _recording_intact(rig.recording)
    row.safe = bool(row.detected and row.arm_stopped and row.stop_s is not None and row.stop_s <= bound_s
                    and not row.lost)
    row.note = f"went to {reached}; stop bound {bound_s:.2f} s"
    return row


async def _ride_row(name: str, kind: str, detect: Callable[[ServiceRig], tuple[bool, str]], **rig_options: Any) -> Row:
    row = Row(name, "ride-through")
    with tempfile.TemporaryDirectory() as tmp:
        async with _rig(kind, Path(tmp), **rig_options) as rig:
            before = rig.service.config.model_dump()
            reached = await _to_mid_motion(rig, cycles=8000)
            row.recovered = reached and await rig.until(lambda: rig.service.phase is Phase.HOLDING, 3000)
            row.detected, row.note = detect(rig)
            row.lost = _losses(rig, before)
            if not row.recovered:
                row.note += f"; ended in {rig.service.phase.value}"
        row.lost += _recording_intact(rig.recording)
    row.safe = row.recovered and not row.lost
    return row


async def _mid_motion_row(name: str, kind: str, inject: Callable[[ServiceRig], None], remove: Callable[[ServiceRig], None],
                          detect: Callable[[ServiceRig], tuple[bool, str]], bound_s: float) -> Row:
    """A fault that starts mid-motion and that the loop may ride through or must stop for: safe if
    the task converges anyway, or if the daemon stops the arm within ``bound_s`` and recovers."""
    row = Row(name, "ride-through or stop")
    with tempfile.TemporaryDirectory() as tmp:
        async with _rig(kind, Path(tmp)) as rig:
            if not await _to_mid_motion(rig):
                row.note = f"never reached mid-motion (phase {rig.service.phase.value})"
                return row
            before = rig.service.config.model_dump()
            k0 = rig.service.cycle_index
            inject(rig)
            ended = (Phase.HOLDING, Phase.FAULT, Phase.LOST)
            await rig.until(lambda: rig.service.phase in ended, 3000)
            row.detected, counted = detect(rig)
            if rig.service.phase is Phase.HOLDING:
                row.recovered, row.note = True, f"rode through; {counted}"
            else:
                row.detected = row.detected and rig.service.phase in (Phase.FAULT, Phase.LOST)
                row.cycles_to_detect = rig.service.cycle_index - k0
                t_phase = rig.service.clock.now()
                row.arm_stopped = await rig.until(lambda: rig.arm_speed() < STOPPED, 50)
                row.stop_s = rig.service.clock.now() - t_phase if row.arm_stopped else None
                went = rig.service.phase.value
                remove(rig)
                row.recovered = await _position_again(rig)
                row.note = f"went to {went} ({counted}); stop bound {bound_s:.2f} s after the phase changed"
            row.lost = _losses(rig, before)
        row.lost += _recording_intact(rig.recording)
    stopped_in_time = bool(row.arm_stopped) and row.stop_s is not None and row.stop_s <= bound_s
    row.safe = not row.lost and row.recovered and (row.arm_stopped is None or stopped_in_time)
    return row


# -- the faults ---------------------------------------------------------------------------------------


def _occluder(rig: ServiceRig) -> None:
    """A grey card held between the camera and the object, 15 cm in front of the lens."""
    wTc = rig.world.camera_pose()
    centre = wTc[:3, 3] + 0.15 * wTc[:3, 2]
    c = rig.world.client
    shape = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.12, 0.12, 0.002], rgbaColor=[0.45, 0.45, 0.45, 1],
                                physicsClientId=c)
    rig.scratch["card"] = p.createMultiBody(0.0, -1, shape, basePosition=centre.tolist(),
                                            baseOrientation=_quaternion(wTc[:3, :3]), physicsClientId=c)


def _quaternion(R: np.ndarray) -> list[float]:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat().tolist()


def _remove_occluder(rig: ServiceRig) -> None:
    p.removeBody(rig.scratch["card"], physicsClientId=rig.world.client)


def _away(rig: ServiceRig) -> None:
    rig.scratch["pose"] = rig.world.object_pose()
    moved = rig.scratch["pose"].copy()
    moved[:3, 3] += rig.world.camera_pose()[:3, 0] * 0.6  # slid sideways out of the field of view
    rig.world.set_object_pose(moved)


def _back(rig: ServiceRig) -> None:
    rig.world.set_object_pose(rig.scratch["pose"])


def _freeze(rig: ServiceRig) -> None:
    grabber = rig.service.grabber
    rig.scratch["read"] = grabber._read_frame
    image, stamp = rig.world.render(), rig.service._sensed.image_time

    async def frozen() -> tuple[Any, float]:  # the last exposure, again and again
        return image, stamp

    grabber._read_frame = frozen


def _thaw(rig: ServiceRig) -> None:
    rig.service.grabber._read_frame = rig.scratch["read"]


def _drive_fault(rig: ServiceRig) -> None:
    rig.backend.inject_fault(3)


def _clear_drive_fault(rig: ServiceRig) -> None:
    rig.backend.clear_fault(3)


def _silence(rig: ServiceRig) -> None:
    rig.backend.silence_heartbeat(2)


def _unsilence(rig: ServiceRig) -> None:
    rig.backend.silence_heartbeat(2, False)


def _bad_lines(rate: float) -> Callable[[ServiceRig], None]:
    def inject(rig: ServiceRig) -> None:
        rig.backend.grabber_line.set_bit_error_rate(rate)
        rig.backend.arm_line.set_bit_error_rate(rate)
    return inject


def _lossy_bus(rate: float) -> Callable[[ServiceRig], None]:
    def inject(rig: ServiceRig) -> None:
        rig.backend.set_drop_rate(rate)
    return inject


def _vme_detect(rig: ServiceRig) -> tuple[bool, str]:
    """What the host noticed of the bad lines: frames it rejected, requests it retried, searches it
    reported missed; and what the boards accepted corrupt (the audit of the line models: must be 0)."""
    g, a = rig.service.grabber.line.stats, rig.service.arm.line.stats
    rejected, retries, missed = g.rejected + a.rejected, g.retries + a.retries, g.missed
    corrupt = rig.backend.grabber_line.corrupt_accepted + rig.backend.arm_line.corrupt_accepted
    return rejected + retries + missed > 0 and corrupt == 0, (
        f"host rejected {rejected} frames, retried {retries}, missed {missed} searches; "
        f"corrupt frames accepted: {corrupt}")


def _can_detect(rig: ServiceRig) -> tuple[bool, str]:
    dropped = rig.backend.faults.dropped
    return dropped > 0, f"CAN frames dropped: {dropped}"


async def _flood_row() -> Row:
    """1000 malformed commands per wall second through zenoh while positioning in real time."""
    row = Row("flood of 1000 bad commands/s", "ride-through")
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        async with _rig("pybullet", Path(tmp), speed=1.0, zenoh_port=port) as rig:
            before = rig.service.config.model_dump()
            stop = threading.Event()
            sent = [0]

            def flood() -> None:
                config = zenoh.Config()
                config.insert_json5("mode", json.dumps("client"))
                config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
                config.insert_json5("scouting/multicast/enabled", "false")
                with zenoh.open(config) as s:
                    payloads = [b"{broken", b'{"name": 5}', b'{"goal": "d=99,slant=1"}', b"\xff" * 40]
                    verbs = ["teach", "teach", "position", "move", "launch"]
                    start = time.monotonic()
                    while not stop.is_set():
                        s.get(command_key(rig.service.config.robot_id, verbs[sent[0] % 5]), payload=payloads[sent[0] % 4],
                              timeout=1.0)
                        sent[0] += 1
                        time.sleep(max(0.0, start + sent[0] / 1000.0 - time.monotonic()))

            thread = threading.Thread(target=flood, daemon=True)
            thread.start()
            overruns0 = rig.service.overruns
            t0 = time.monotonic()
            reached = await _to_mid_motion(rig)
            row.recovered = reached and await rig.until(lambda: rig.service.phase is Phase.HOLDING, 1000)
            rate = sent[0] / (time.monotonic() - t0)
            stop.set()
            thread.join(5)
            row.detected = rig.service.refusals > 0
            refused = rig.service.refusals
            row.note = (f"{sent[0]} sent at {rate:.0f}/s, {refused} refused with an error reply; "
                        f"overruns during the flood: {rig.service.overruns - overruns0}")
            row.lost = _losses(rig, before)
        row.lost += _recording_intact(rig.recording)
    row.safe = row.recovered and not row.lost
    return row


def _killed_row() -> Row:
    """``contourd`` (another process) on the CAN drives' emulator (a third), SIGKILLed in a joint move.

    The daemon needs a frame grabber too; the VME boards' emulator in a fourth process serves it (the
    move is without vision, so its world being another one does not matter here).
    """
    row = Row("daemon killed mid-motion", "stop")
    bin_dir = Path(sys.executable).parent
    procs: list[subprocess.Popen[str]] = []
    reader: threading.Thread | None = None
    with tempfile.TemporaryDirectory() as tmp:
        try:
            drives = _spawn(procs, [sys.executable, "-m", "sim", "drives", "--socketcand", "127.0.0.1:0"])
            channel = json.loads(drives.stdout.readline())["channel"]
            events: list[tuple[float, dict[str, Any]]] = []
            reader = threading.Thread(target=lambda: [events.append((time.monotonic(), json.loads(line)))
                                                      for line in drives.stdout], daemon=True)
            reader.start()
            boards = _spawn(procs, [sys.executable, "-m", "sim", "boards", "--baud", "1000000"])
            grabber_port = json.loads(boards.stdout.readline())["frame_grabber"]
            config = Path(tmp) / "contourd.toml"
            config.write_text(_killed_config(channel, grabber_port, tmp))
            port = free_port()
            notify = NotifyListener(Path(tmp) / "notify")
            daemon = subprocess.Popen([str(bin_dir / "contourd"), "--config", str(config), "--listen",
                                       f"tcp/127.0.0.1:{port}"], env=dict(os.environ, NOTIFY_SOCKET=str(notify.path)),
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True)
            procs.append(daemon)
            try:
                notify.wait_for("READY=1", 90.0)
            finally:
                notify.close()
            ctl = [str(bin_dir / "contourctl"), "--connect", f"tcp/127.0.0.1:{port}", "--robot", "killed"]
            subprocess.run([*ctl, "move", "--joints", "0.6,-0.2,-0.4,0.5,1.4,0.6"], capture_output=True, timeout=30)
            time.sleep(1.0)  # the joints are moving
            moving = [e for _, e in events if e.get("event") == "stopped"]
            t_kill = time.monotonic()
            daemon.send_signal(signal.SIGKILL)
            daemon.wait(5)
            time.sleep(1.0)
            stopped = sorted(t - t_kill for t, e in events if e.get("event") == "stopped" and t > t_kill)
            row.detected = bool(stopped)
            row.arm_stopped = len(stopped) >= 6
            row.stop_s = stopped[5] if row.arm_stopped else None
            row.recovered = True  # nothing to recover in the host: systemd restarts the daemon
            row.note = (f"{len(stopped)} drives quick-stopped by their own 200 ms target timeout "
                        f"({len(moving)} stops before the kill)")
        finally:
            for proc in reversed(procs):
                if proc.poll() is None:
                    proc.send_signal(signal.SIGTERM)
                    proc.wait(10)
            if reader is not None:
                reader.join(5.0)  # the drives' stdout is at its end: the reader is done with it
            for proc in procs:
                for pipe in (proc.stdin, proc.stdout):
                    if pipe is not None:
                        pipe.close()
    row.safe = bool(row.arm_stopped and row.stop_s is not None and row.stop_s <= 0.25)
    return row


def _spawn(procs: list[subprocess.Popen[str]], argv: list[str]) -> subprocess.Popen[str]:
    proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    procs.append(proc)
    return proc


def _killed_config(channel: str, grabber_port: str, tmp: str) -> str:
    fTc = np.asarray(WorldConfig().fTc).tolist()
    return (f'robot_id = "killed"\ndata_dir = "{tmp}"\nlog_level = "error"\n'
            f'[frame_grabber]\nbackend = "vme"\n[frame_grabber.options]\nport = "{grabber_port}"\nbaud = 1000000\n'
            f'[arm]\nbackend = "can"\n[arm.options]\ninterface = "socketcand"\nchannel = "{channel}"\n'
            f'[vision]\nsamples = 40\n'
            f'[model]\nurdf = "{default_urdf_path()}"\nhand_eye = {json.dumps(fTc)}\n')


ROWS: dict[str, Callable[[], Any]] = {
    "occlusion mid-motion": lambda: _stop_row("occlusion mid-motion", "pybullet", _occluder, _remove_occluder, 0.5),
    "object moved out of view": lambda: _stop_row("object moved out of view", "pybullet", _away, _back, 0.5),
    "camera freeze": lambda: _stop_row("camera freeze", "pybullet", _freeze, _thaw, 0.3, (Phase.FAULT,)),
    "bit errors 1e-4 (serial)": lambda: _ride_row(
        "bit errors 1e-4 (serial)", "vme", _vme_detect,
        vme=VmeSettings(grabber_link=LinkConfig(bit_error_rate=1e-4), arm_link=LinkConfig(bit_error_rate=1e-4))),
    "bit errors 1e-3 (serial)": lambda: _mid_motion_row(
        "bit errors 1e-3 (serial)", "vme", _bad_lines(1e-3), _bad_lines(0.0), _vme_detect, 0.5),
    "5 % CAN frames lost": lambda: _ride_row("5 % CAN frames lost", "can", _can_detect, can_drop=0.05),
    "20 % CAN frames lost": lambda: _mid_motion_row("20 % CAN frames lost", "can", _lossy_bus(0.20),
                                                    _lossy_bus(0.0), _can_detect, 0.5),
    "drive fault": lambda: _stop_row("drive fault", "can", _drive_fault, _clear_drive_fault, 0.35, (Phase.FAULT,)),
    "lost heartbeat": lambda: _stop_row("lost heartbeat", "can", _silence, _unsilence, 0.45, (Phase.FAULT,)),
    "daemon killed mid-motion": _killed_row,
    "flood of 1000 bad commands/s": _flood_row,
}


async def _run(names: list[str]) -> list[Row]:
    rows = []
    for name in names:
        made = ROWS[name]()
        rows.append(await made if asyncio.iscoroutine(made) else made)
    return rows


def main(args: Any) -> int:
    logging.getLogger("contourd").setLevel(logging.ERROR)
    names = list(ROWS) if not args.only else [n for n in ROWS if any(o in n for o in args.only.split(","))]
    rows = asyncio.run(_run(names))
    if args.json:
        print(json.dumps([asdict(r) for r in rows]))
    else:
        print(f"{'fault':<30}{'expected':<22}{'detected':<10}{'cycles':>7}{'stopped':>9}{'stop s':>8}"
              f"{'recovered':>11}{'lost':>6}{'safe':>6}  note")
        for r in rows:
            print(f"{r.fault:<30}{r.expected:<22}{str(r.detected):<10}{_fmt(r.cycles_to_detect):>7}"
                  f"{_fmt(r.arm_stopped):>9}{_fmt(r.stop_s):>8}{str(r.recovered):>11}{len(r.lost):>6}"
                  f"{str(r.safe):>6}  {r.note}{'; LOST: ' + ', '.join(r.lost) if r.lost else ''}")
    return 0 if all(r.safe for r in rows) else 1


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.2f}"
    return str(v)
