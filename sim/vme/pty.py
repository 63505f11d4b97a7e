"""Both emulated boards behind pty pairs, on a world stepped in real time: the host in another process.

``python -m sim boards`` opens one pty pair per board, sets both ends raw, and serves the board on
the master end while the host opens the slave path (printed, and written to ``--ready-file``) with
pyserial as it would a real port. The line model is the in-process one (:class:`~sim.vme.link.BoardEnd`)
on the monotonic clock: bytes the host writes arrive at the board at the baud, and the board's
bytes are written to the pty no earlier than the baud lets them arrive, in steps of :data:`PUMP_S`.
The physics is stepped by the wall time that passed, so the world runs in real time; rendering a
frame (a few ms) delays the pump but not the world's clock.

Ready protocol: once both boards listen, one JSON line ``{"frame_grabber": PATH, "arm": PATH,
"pid": PID, "baud": B, "poses": {"view0": [q1..q6], ...}}`` goes to stdout (and to the ready file,
written whole by a rename); ``poses`` are the joints of each ``--view``, for a host to move to.
SIGTERM or SIGINT stops the arm and ends the process. :func:`pump_boards` serves pty boards on any
asyncio loop: ``python -m sim drives --grabber-pty`` runs the frame grabber next to the CAN drives.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
import time
import tty
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from protocol.views import ViewSpec
from sim.vme.firmware import ArmFirmware, Firmware, GrabberFirmware
from sim.vme.link import BoardEnd, LinkConfig
from sim.world import World, WorldConfig

PUMP_S = 0.001  # s between services of the lines and steps of the world


class PtyBoard(BoardEnd):
    """A board on the master end of a fresh pty pair; ``path`` is the slave's, for the host."""

    def __init__(self, config: LinkConfig, firmware: Firmware, seed: int = 0) -> None:
        super().__init__(config, firmware, seed)
        self.master, self._slave = os.openpty()  # the slave stays open here: no hang-up between hosts
        tty.setraw(self.master)
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)

    def on_readable(self) -> None:
        try:
            data = os.read(self.master, 4096)
        except BlockingIOError:
            return
        self.down.send(data, time.monotonic())

    def pump(self, now: float) -> None:
        self.serve(now)
        out = self.up.take(now)
        while out:
            try:
                out = out[os.write(self.master, out):]
            except BlockingIOError:  # the host does not read: a real UART would overrun, so drop
                break

    def close(self) -> None:
        for fd in (self.master, self._slave):
            os.close(fd)


def view_poses(world: World) -> dict[str, list[float]]:
    """The joints of each view the world was placed for, named as the simulated arm names them
    (``view0`` is where the arm starts): the poses a host in another process can move to."""
    return {f"view{i}": [float(v) for v in q] for i, q in enumerate(world.placement_joints)}


def write_ready(ready: dict[str, Any], ready_file: Path | None) -> None:
    """The ready line on stdout, and whole (by a rename) in ``ready_file``: a reader never sees half."""
    line = json.dumps(ready)
    if ready_file is not None:
        tmp = ready_file.with_name(ready_file.name + ".tmp")
        tmp.write_text(line + "\n")
        tmp.replace(ready_file)
    print(line, flush=True)


async def pump_boards(boards: Sequence[PtyBoard], stop: asyncio.Event,
                      step: Callable[[float], None] | None = None) -> None:
    """Serve the boards' lines every :data:`PUMP_S` until ``stop``; ``step(now)`` first each time
    (the world's physics, where nothing else steps it)."""
    loop = asyncio.get_running_loop()
    for board in boards:
        loop.add_reader(board.master, board.on_readable)
    try:
        while not stop.is_set():
            now = time.monotonic()
            if step is not None:
                step(now)
            for board in boards:
                board.pump(now)
            try:
                await asyncio.wait_for(stop.wait(), PUMP_S)
            except TimeoutError:
                pass
    finally:
        for board in boards:
            loop.remove_reader(board.master)


async def _serve(world: World, boards: list[PtyBoard], ready: dict[str, Any], ready_file: Path | None) -> None:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    write_ready(ready, ready_file)
    last = time.monotonic()

    def step(now: float) -> None:
        nonlocal last
        world.step(now - last)
        last = now

    await pump_boards(boards, stop, step)


def serve_boards(*, target: str, views: Sequence[ViewSpec], baud: int, bit_error_rate: float,
                 ready_file: Path | None, seed: int = 0) -> int:
    """Run both boards until SIGTERM or SIGINT (see the module docstring); returns the exit status.
    The world is placed so that the camera reaches every one of ``views``; the arm starts at the first."""
    link = LinkConfig(baud=baud, bit_error_rate=bit_error_rate)
    with World(WorldConfig(seed=seed, target=target)) as world:
        world.place_object_for([view.oTc() for view in views])
        world.reset_joints(world.placement_joints[0])
        grabber = PtyBoard(link, GrabberFirmware(world.render, world.intrinsics.width, world.intrinsics.height,
                                                 link.byte_time), seed)
        arm = PtyBoard(link, ArmFirmware(world, link.byte_time), seed + 1)
        try:
            ready = {"frame_grabber": grabber.path, "arm": arm.path, "pid": os.getpid(), "baud": baud,
                     "poses": view_poses(world)}
            asyncio.run(_serve(world, [grabber, arm], ready, ready_file))
        finally:
            world.command_joint_velocities([0.0] * 6)
            grabber.close()
            arm.close()
    sys.stdout.flush()
    return 0
