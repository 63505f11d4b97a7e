"""``python -m sim drives``: the emulated drives in their own process, in wall time, behind socketcand.

    python -m sim drives --object book --view d=0.5,slant=15 [--view SPEC ...] --socketcand 127.0.0.1:0
                         [--grabber-pty [--baud B]] --ready-file F

A PyBullet world with the arm at ``--view`` steps its physics in wall time (absolute deadlines on
the monotonic clock, the daemon's clock); the six drives of :class:`~sim.can.rig.DriveRig` run on
it, and :class:`~sim.can.socketcand.SocketcandServer` serves their bus on the given address. Once
serving, the endpoint is printed and written to ``--ready-file`` (JSON, written atomically), so a
test or a daemon waits for that file or line. A host reaches the drives with
``CanArm(interface="socketcand", channel="127.0.0.1:PORT")``. With ``--grabber-pty`` the VME
frame-grabber board serves the same world's camera on a pty pair (:mod:`sim.vme.pty`), so a daemon
with ``frame_grabber = "vme"`` and ``arm = "can"`` sees what its drives move; the ready line then
also says ``frame_grabber`` (the pty path) and ``baud``. ``poses`` in it are the joints of each
``--view`` (``view0``, where the arm starts, ``view1``, ...).

stdout carries one JSON object per line: ``{"event": "ready", ...}``, then the drives' events
(``enabled``, ``quick_stop``, ``stopped`` with ``since_last_target_s``, ``fault``...). stdin takes
fault-injection commands, one per line: ``drop R``, ``silence N``, ``unsilence N``, ``fault N
[CODE]``, ``clear N``, ``bus-off``, ``bus-on``, and ``status`` (joint velocities and drive states
from the world). SIGTERM or SIGINT, or end of stdin with ``--exit-on-eof``, stop it cleanly.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
import threading
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from drivers.clock import MonotonicClock
from sim.can.drive import DriveEvent
from sim.can.rig import DriveRig
from sim.can.socketcand import SocketcandServer
from sim.vme.firmware import GrabberFirmware
from sim.vme.link import LinkConfig
from sim.vme.pty import PtyBoard, pump_boards, view_poses
from sim.world import World, WorldConfig

_print_lock = threading.Lock()


def emit(record: dict[str, Any]) -> None:
    """One JSON line on stdout, from any thread."""
    with _print_lock:
        sys.stdout.write(json.dumps(record) + "\n")
        sys.stdout.flush()


def _endpoint(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if host != "127.0.0.1" or not port.isdigit():
        raise argparse.ArgumentTypeError(f"serve on 127.0.0.1:PORT only, got {text!r}")
    return host, int(port)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--socketcand", type=_endpoint, default=("127.0.0.1", 0), metavar="127.0.0.1:PORT",
                        help="where to serve the bus (port 0: any free port)")
    parser.add_argument("--ready-file", type=Path, help="write the endpoint here (JSON) once serving")
    parser.add_argument("--drop-rate", type=float, default=0.0, metavar="R", help="lose this fraction of frames")
    parser.add_argument("--exit-on-eof", action="store_true", help="stop when stdin closes")
    parser.add_argument("--grabber-pty", action="store_true",
                        help="also serve the VME frame-grabber board on a pty pair, on the same world")
    parser.add_argument("--baud", type=int, default=38400, help="with --grabber-pty: the grabber line's baud")


def _apply(rig: DriveRig, line: str) -> dict[str, Any]:
    """One fault-injection command from stdin; the acknowledgement to print."""
    words = line.split()
    verb, args = words[0], words[1:]
    if verb == "drop" and len(args) == 1:
        rig.set_drop_rate(float(args[0]))
    elif verb in ("silence", "unsilence") and len(args) == 1:
        rig.silence_heartbeat(int(args[0]), silent=verb == "silence")
    elif verb == "fault" and len(args) in (1, 2):
        rig.inject_fault(int(args[0]), *(int(a, 0) for a in args[1:]))
    elif verb == "clear" and len(args) == 1:
        rig.clear_fault(int(args[0]))
    elif verb in ("bus-off", "bus-on") and not args:
        rig.set_bus_off(verb == "bus-off")
    elif verb == "status" and not args:
        return {"event": "status", "t": rig.clock.now(),
                "joint_velocities": rig.world.joint_velocities().tolist(),
                "drive_states": {d.id: d.state.value for d in rig.drives}}
    else:
        raise ValueError(f"unknown command {line!r}")
    return {"event": "ack", "command": line}


def _read_commands(loop: asyncio.AbstractEventLoop, rig: DriveRig, stop: asyncio.Event, exit_on_eof: bool) -> None:
    def run(line: str) -> None:
        try:
            emit(_apply(rig, line))
        except (ValueError, KeyError, IndexError) as err:
            emit({"event": "error", "command": line, "error": str(err)})

    for raw in sys.stdin:
        if raw.strip():
            loop.call_soon_threadsafe(run, raw.strip())
    if exit_on_eof:
        loop.call_soon_threadsafe(stop.set)


async def serve(args: argparse.Namespace, view_oTcs: Sequence[Any], target: str) -> int:
    world = World(WorldConfig(target=target))
    try:
        world.place_object_for(view_oTcs)
        world.reset_joints(world.placement_joints[0])
        clock = MonotonicClock()
        channel = f"contourservo-drives-{os.getpid()}"
        rig = DriveRig(world, clock, channel=channel, drop_rate=args.drop_rate)
        grabber = _grabber(world, args.baud) if args.grabber_pty else None
        try:
            rig.add_listener(lambda event: emit(_event_record(event)))
            server = SocketcandServer(channel, host=args.socketcand[0], port=args.socketcand[1])
            host, port = await server.start()
            try:
                return await _run(args, world, rig, f"{host}:{port}", grabber)
            finally:
                await server.close()
        finally:
            if grabber is not None:
                grabber.close()
            rig.close()
    finally:
        world.close()


def _grabber(world: World, baud: int) -> PtyBoard:
    """The VME frame-grabber board on a pty pair, on the camera of the world the drives move."""
    link = LinkConfig(baud=baud)
    return PtyBoard(link, GrabberFirmware(world.render, world.intrinsics.width, world.intrinsics.height,
                                          link.byte_time))


async def _run(args: argparse.Namespace, world: World, rig: DriveRig, endpoint: str, grabber: PtyBoard | None) -> int:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    ready: dict[str, Any] = {"event": "ready", "interface": "socketcand", "channel": endpoint, "pid": os.getpid(),
                             "poses": view_poses(world)}
    if grabber is not None:
        ready |= {"frame_grabber": grabber.path, "baud": args.baud}
    if args.ready_file is not None:
        tmp = args.ready_file.with_name(args.ready_file.name + ".tmp")
        tmp.write_text(json.dumps(ready))
        tmp.replace(args.ready_file)
    emit(ready)
    threading.Thread(target=_read_commands, args=(loop, rig, stop, args.exit_on_eof), daemon=True).start()
    lines = asyncio.create_task(pump_boards([grabber], stop)) if grabber is not None else None
    dt = 1.0 / world.config.physics_hz
    clock = rig.clock
    deadline = clock.now()
    while not stop.is_set():  # physics on absolute deadlines of wall time
        deadline += dt
        await clock.sleep_until(deadline)
        world.step(dt)
        rig.tick(dt)
    if lines is not None:
        await lines
    emit({"event": "exit"})
    return 0


def _event_record(event: DriveEvent) -> dict[str, Any]:
    record = asdict(event)
    record["event"] = record.pop("what")
    record["since_last_target_s"] = record.pop("since_last_target")
    return record
