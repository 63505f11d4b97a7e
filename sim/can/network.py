"""The drives' side of the bus: a canopen ``Network`` whose periodic messages run on the emulator's
clock, with fault injection and frame accounting on every frame that passes.

canopen's own periodic messages (the NMT slave's heartbeat) run on python-can threads in wall time;
in lockstep virtual time they would fire once per wall period, i.e. far too rarely. Here
:meth:`ClockedNetwork.send_periodic` hands back a task that :meth:`ClockedNetwork.tick` sends on
the clock instead, so heartbeats keep their period in virtual and in wall time alike.

Faults act where a broken bus would: a dropped frame never reaches the drives (host to drives) or
the host (drives to host); a node whose heartbeat is silenced stops producing it; bus-off cuts the
drives off entirely, both ways. Frames are counted (and their exact bit lengths summed) before
faults act, i.e. what the host and the drives put on the wire.
"""

from __future__ import annotations

import random
import threading
from collections import Counter
from dataclasses import dataclass, field

import canopen

from drivers.clock import Clock
from protocol import cia402


def frame_kind(can_id: int) -> str:
    """The CANopen service of a COB-ID (predefined connection set)."""
    function = can_id & 0x780
    return {
        0x000: "nmt", 0x080: "sync" if can_id == cia402.SYNC_COB_ID else "emcy",
        0x180: "tpdo", 0x280: "tpdo", 0x200: "rpdo", 0x300: "rpdo",
        0x580: "sdo", 0x600: "sdo", 0x700: "heartbeat",
    }.get(function, "other")


@dataclass
class BusFaults:
    """What is wrong with the bus now; changed from any thread (plain attribute writes)."""

    drop_rate: float = 0.0
    bus_off: bool = False
    silent_heartbeats: set[int] = field(default_factory=set)  # node ids
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.drop_rate < 1.0:
            raise ValueError(f"drop_rate must be within [0, 1), got {self.drop_rate}")
        self._rng = random.Random(self.seed)
        self._lock = threading.Lock()
        self.dropped = 0

    def lose(self) -> bool:
        """Whether the frame passing now is lost (bus-off, or a draw below the drop rate)."""
        if self.bus_off:
            return True
        if self.drop_rate == 0.0:
            return False
        with self._lock:
            lost = self._rng.random() < self.drop_rate
            self.dropped += lost
        return lost


class BusStats:
    """Frames and bits on the wire by service, counted from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.frames: Counter[str] = Counter()
        self.bits: Counter[str] = Counter()

    def count(self, can_id: int, data: bytes) -> None:
        kind = frame_kind(can_id)
        bits = cia402.frame_bits(can_id, bytes(data))
        with self._lock:
            self.frames[kind] += 1
            self.bits[kind] += bits

    def reset(self) -> None:
        with self._lock:
            self.frames.clear()
            self.bits.clear()

    def snapshot(self) -> tuple[Counter[str], Counter[str]]:
        with self._lock:
            return Counter(self.frames), Counter(self.bits)


class ClockedPeriodic:
    """A periodic frame sent by :meth:`ClockedNetwork.tick` (canopen's ``PeriodicMessageTask`` shape)."""

    def __init__(self, can_id: int, data: bytes, period: float, start: float) -> None:
        self.can_id = can_id
        self.data = bytes(data)
        self.period = period
        self.next_time = start
        self.stopped = False

    def update(self, data: bytes) -> None:
        self.data = bytes(data)

    def stop(self) -> None:
        self.stopped = True


class ClockedNetwork(canopen.Network):
    """A canopen network for emulated nodes: clocked periodic frames, faults, accounting."""

    def __init__(self, clock: Clock, faults: BusFaults, stats: BusStats) -> None:
        super().__init__()
        self.NOTIFIER_CYCLE = 0.05  # s the receive thread blocks: bounds how long disconnect() takes
        self.clock = clock
        self.faults = faults
        self.stats = stats
        self._periodic: list[ClockedPeriodic] = []
        self._periodic_lock = threading.Lock()

    def send_periodic(self, can_id: int, data: bytes, period: float, remote: bool = False) -> ClockedPeriodic:
        task = ClockedPeriodic(can_id, bytes(data), period, self.clock.now())
        with self._periodic_lock:
            self._periodic = [t for t in self._periodic if not t.stopped] + [task]
        return task

    def tick(self) -> None:
        """Send the periodic frames that are due on the clock (a heartbeat whose node is silenced
        is skipped, as a drive whose firmware hangs would skip it)."""
        now = self.clock.now()
        with self._periodic_lock:
            due = [t for t in self._periodic if not t.stopped and t.next_time <= now]
        for task in due:
            task.next_time = max(task.next_time + task.period, now)
            if task.can_id - 0x700 in self.faults.silent_heartbeats:
                continue
            self.send_message(task.can_id, task.data)

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        self.stats.count(can_id, bytes(data))
        if self.faults.lose():
            return
        super().send_message(can_id, data, remote)

    def notify(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.stats.count(can_id, bytes(data))
        if self.faults.lose():
            return
        super().notify(can_id, data, timestamp)
