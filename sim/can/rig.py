"""Six emulated CiA 402 drives on one CAN bus, driving the joints of a :class:`~sim.world.World`.

:class:`DriveRig` owns the drives' side of the bus (a python-can bus from ``interface`` and
``channel``, as any python-can user opens one) and bridges every drive to its joint: each physics
tick, :meth:`DriveRig.tick` samples the joints, runs the drives' timers and commands the joint
velocities they decide. In lockstep virtual time :meth:`attach` hooks the tick on the clock
(after the world's own step); in wall time :mod:`sim.can.serve` calls it from its physics loop.

Fault injection, from any thread: :meth:`set_drop_rate`, :meth:`silence_heartbeat`,
:meth:`inject_fault` / :meth:`clear_fault`, :meth:`set_bus_off`. :meth:`bus_load` reports the
frames and bits that crossed the bus.
"""

from __future__ import annotations

import threading
from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import asynccontextmanager
from typing import Any

import numpy as np

from drivers.base import Closing
from drivers.can import CanArm
from drivers.clock import Clock, VirtualClock
from protocol import cia402
from sim.can.drive import DriveEvent, EmulatedDrive
from sim.can.network import BusFaults, BusStats, ClockedNetwork
from sim.world import World

DEFAULT_NODE_IDS = (1, 2, 3, 4, 5, 6)
BUS_BITRATE = 1_000_000


class DriveRig(Closing):
    """The arm's drives on a CAN bus (see the module docstring).

    ``node_ids`` name the joints' drives in order; ``drop_rate`` and ``seed`` start the fault
    injection; ``bus_options`` go to ``can.Bus`` as they are.
    """

    def __init__(
        self,
        world: World,
        clock: Clock,
        *,
        interface: str = "virtual",
        channel: str = "contourservo-can",
        node_ids: Sequence[int] = DEFAULT_NODE_IDS,
        counts_per_rev: int = cia402.DEFAULT_COUNTS_PER_REV,
        drop_rate: float = 0.0,
        seed: int = 0,
        bus_options: dict[str, Any] | None = None,
    ) -> None:
        if len(node_ids) != len(world.joint_indices) or len(set(node_ids)) != len(node_ids):
            raise ValueError(f"need {len(world.joint_indices)} distinct node ids, got {list(node_ids)}")
        self.world = world
        self.clock = clock
        self.interface, self.channel = interface, channel
        self.faults = BusFaults(drop_rate=drop_rate, seed=seed)
        self.stats = BusStats()
        self.events: list[DriveEvent] = []
        self._events_lock = threading.Lock()
        self._listeners: list[Callable[[DriveEvent], None]] = []
        self.network = ClockedNetwork(clock, self.faults, self.stats)
        self.network.connect(interface=interface, channel=channel, **(bus_options or {}))
        self._unhook: Callable[[], None] | None = None
        try:
            lower, upper, vmax = world.joint_limits()
            self.drives = [
                EmulatedDrive(node_id, self.network, position_limits=(float(lo), float(hi)), max_velocity=float(v),
                              counts_per_rev=counts_per_rev, on_event=self._record)
                for node_id, lo, hi, v in zip(node_ids, lower, upper, vmax, strict=True)
            ]
            for drive in self.drives:
                drive.power_on()
        except BaseException:
            self.network.disconnect()
            raise

    def attach(self, clock: VirtualClock) -> None:
        """Tick on every advance of the lockstep clock (register after the world's step)."""
        if self._unhook is None:
            self._unhook = clock.on_advance(self.tick)

    def tick(self, dt: float) -> None:
        """One physics tick of the drives: heartbeats, then sample, decide and command the joints."""
        self.network.tick()
        q, qd = self.world.joint_positions(), self.world.joint_velocities()
        command = np.array([drive.step(float(a), float(b), dt) for drive, a, b in zip(self.drives, q, qd, strict=True)])
        self.world.command_joint_velocities(command)

    # ----------------------------------------------------------------------------- faults
    def drive(self, node_id: int) -> EmulatedDrive:
        for drive in self.drives:
            if drive.id == node_id:
                return drive
        raise KeyError(f"no drive with node id {node_id}")

    def set_drop_rate(self, rate: float) -> None:
        if not 0.0 <= rate < 1.0:
            raise ValueError(f"drop rate must be within [0, 1), got {rate}")
        self.faults.drop_rate = rate

    def silence_heartbeat(self, node_id: int, silent: bool = True) -> None:
        self.drive(node_id)
        (self.faults.silent_heartbeats.add if silent else self.faults.silent_heartbeats.discard)(node_id)

    def inject_fault(self, node_id: int, code: int = cia402.GENERIC_FAULT_CODE) -> None:
        self.drive(node_id).inject_fault(code)

    def clear_fault(self, node_id: int) -> None:
        self.drive(node_id).clear_fault()

    def set_bus_off(self, off: bool = True) -> None:
        self.faults.bus_off = off

    # ------------------------------------------------------------------------- reports
    def add_listener(self, listener: Callable[[DriveEvent], None]) -> None:
        """Call ``listener`` with every later drive event (from the thread that produced it)."""
        self._listeners.append(listener)

    def _record(self, event: DriveEvent) -> None:
        with self._events_lock:
            self.events.append(event)
        for listener in tuple(self._listeners):
            listener(event)

    def reset_bus_load(self) -> None:
        """Start counting afresh (e.g. once configured, to measure the cyclic traffic alone)."""
        self.stats.reset()
        self.faults.dropped = 0

    def bus_load(self, seconds: float) -> dict[str, Any]:
        """Frames and exact bits (stuffing included) counted since the start or the last reset, per
        second over ``seconds``, and the frames lost to fault injection."""
        frames, bits = self.stats.snapshot()
        total_bits = sum(bits.values())
        return {
            "seconds": seconds,
            "frames_per_s": {kind: n / seconds for kind, n in sorted(frames.items())},
            "total_frames_per_s": sum(frames.values()) / seconds,
            "bits_per_s": total_bits / seconds,
            "bits_per_frame": {kind: bits[kind] / n for kind, n in sorted(frames.items())},
            "load_percent_1mbit": 100.0 * total_bits / seconds / BUS_BITRATE,
            "dropped_frames": self.faults.dropped,
        }

    # ------------------------------------------------------------------------------ close
    def close(self) -> None:
        if self._unhook is not None:
            self._unhook()
            self._unhook = None
        if self.network.bus is not None:
            for drive in self.drives:
                drive.node.nmt.stop_heartbeat()
            self.network.disconnect()
            self.network.bus = None

    async def aclose(self) -> None:
        self.close()


@asynccontextmanager
async def lockstep_can_arm(
    world: World, clock: VirtualClock, *, drop_rate: float = 0.0, seed: int = 0
) -> AsyncIterator[tuple[CanArm, DriveRig]]:
    """A configured and active :class:`~drivers.can.CanArm` driving ``world``'s joints through
    emulated drives on a ``virtual`` bus of its own, ticking on the lockstep ``clock`` (whose
    callbacks must already step the world). Closes both on exit."""
    channel = f"contourservo-can-{id(world):x}"
    drives = DriveRig(world, clock, channel=channel, drop_rate=drop_rate, seed=seed)
    try:
        drives.attach(clock)
        arm = CanArm(clock=clock, interface="virtual", channel=channel)
        try:
            await arm.configure()
            await arm.activate()
            yield arm, drives
        finally:
            await arm.aclose()
    finally:
        drives.close()
