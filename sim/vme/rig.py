"""Both emulated boards on virtual lines around a :class:`~sim.backend.SimRig`, and the ``vme`` drivers
on them: what a scenario uses when it asks for the ``vme`` backends in process.

Each line is registered in :data:`sim.vme.link.LINES` under a name unique to this object, and the
drivers open it as ``vlink://NAME`` through pyserial, exactly as they would open a device.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from drivers.base import Closing, bring_up
from drivers.vme import VmeArm, VmeFrameGrabber
from sim.backend import SimRig
from sim.vme import protocol_vlink
from sim.vme.firmware import ArmFirmware, GrabberFirmware
from sim.vme.link import LINES, LinkConfig, VirtualLine

_names = itertools.count()


@dataclass(frozen=True, slots=True)
class VmeSettings:
    """The lines (one config for both, or each its own), the host's options, and the board's
    watchdog (s)."""

    grabber_link: LinkConfig = LinkConfig()
    arm_link: LinkConfig = LinkConfig()
    control_points: int = 20
    chunk_samples: int = 20
    reply_margin: float = 0.002
    cycle_budget: float = 0.1
    command_timeout: float = 0.5
    seed: int = 0


class VmeBoards(Closing):
    """The two boards behind virtual lines on ``sim``'s world and clock, and drivers onto them."""

    def __init__(self, sim: SimRig, settings: VmeSettings = VmeSettings()) -> None:
        protocol_vlink.install()
        world, clock = sim.world, sim.clock
        n = next(_names)
        self.grabber_firmware = GrabberFirmware(world.render, world.intrinsics.width, world.intrinsics.height,
                                                settings.grabber_link.byte_time)
        self.arm_firmware = ArmFirmware(world, settings.arm_link.byte_time, settings.command_timeout)
        self.grabber_line = VirtualLine(clock, settings.grabber_link, self.grabber_firmware, seed=settings.seed)
        self.arm_line = VirtualLine(clock, settings.arm_link, self.arm_firmware, seed=settings.seed + 1)
        self._names = (f"grabber{n}", f"arm{n}")
        LINES[self._names[0]], LINES[self._names[1]] = self.grabber_line, self.arm_line
        line = settings.grabber_link
        self.grabber = VmeFrameGrabber(
            clock=clock, port=f"vlink://{self._names[0]}", baud=line.baud, parity="E" if line.parity else "N",
            stop_bits=line.stop_bits, control_points=settings.control_points, chunk_samples=settings.chunk_samples,
            reply_margin=settings.reply_margin + line.latency, cycle_budget=settings.cycle_budget,
        )
        line = settings.arm_link
        self.arm = VmeArm(clock=clock, port=f"vlink://{self._names[1]}", baud=line.baud,
                          parity="E" if line.parity else "N", stop_bits=line.stop_bits,
                          reply_margin=settings.reply_margin + line.latency)

    async def start(self) -> None:
        await bring_up(self.grabber, self.arm)

    async def aclose(self) -> None:
        try:
            await self.arm.aclose()
            await self.grabber.aclose()
        finally:
            self.close()

    def close(self) -> None:
        try:
            self.arm.close()
            self.grabber.close()
        finally:
            for name in self._names:
                LINES.pop(name, None)
            self.grabber_line.close()
            self.arm_line.close()
