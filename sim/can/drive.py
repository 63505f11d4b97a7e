"""One emulated CiA 402 joint drive: a canopen ``LocalNode`` with the drive's behaviour around it.

canopen's ``LocalNode`` gives the SDO server, the PDO maps and the NMT slave; the behaviour of a
drive is added here:

- NMT: reset node / reset communication reboot it (boot-up message, communication objects back to
  their defaults, PDO maps re-read); entering OPERATIONAL re-reads the PDO maps the host wrote.
- RPDO1 (``LocalNode`` does not apply received PDOs to its objects by itself): the controlword and
  target velocity are kept and take effect at the next SYNC, as synchronous RPDOs do.
- SYNC: apply the pending RPDO (the CiA 402 transition of its controlword), then send TPDO1 and
  TPDO2 with what the last world tick sampled.
- The world side runs in :meth:`EmulatedDrive.step`, once per physics tick on the emulator's clock:
  it samples the joint, runs the target timeout (no RPDO1 for the RPDO's event timer while
  enabled: quick stop and fault 0x8250), ramps a quick stop down at ``quick_stop_decel`` and
  returns the joint velocity to command.

The bus side runs on canopen's notifier thread and the world side on the thread that steps the
world; they share the drive's state under one lock, and only the world side touches PyBullet.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass

import canopen
from canopen.pdo import PdoMap

from protocol import cia402
from protocol.cia402 import DriveState
from sim.can.network import ClockedNetwork

log = logging.getLogger(__name__)

STOPPED_RAD_S = 1e-3  # a joint slower than this is at rest
VELOCITY_WINDOW_RAD_S = 0.01  # statusword bit 10 "target reached": actual within this of the target
NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x81, 0x82


@dataclass(frozen=True)
class DriveEvent:
    """Something a drive did, with the emulator's time ``t`` (s): what tests and logs look at."""

    t: float
    node: int
    what: str  # "enabled", "quick_stop", "stopped", "fault", "fault_reset", "reboot"
    detail: str = ""
    since_last_target: float | None = None  # s since the last RPDO1, where it matters


class EmulatedDrive:
    """A joint drive with node id ``node_id`` on ``network`` (see the module docstring).

    ``position_limits`` (rad) and ``max_velocity`` (rad/s) are the joint's, published in 0x607D and
    0x607F; ``counts_per_rev`` scales the joint's output to encoder counts. ``on_event`` is called
    (from either thread) with every :class:`DriveEvent`.
    """

    def __init__(
        self,
        node_id: int,
        network: ClockedNetwork,
        *,
        position_limits: tuple[float, float],
        max_velocity: float,
        counts_per_rev: int = cia402.DEFAULT_COUNTS_PER_REV,
        quick_stop_decel: float = 30.0,
        on_event: Callable[[DriveEvent], None] = lambda event: None,
    ) -> None:
        self.id = node_id
        self.network = network
        self.clock = network.clock
        self.counts_per_rev = counts_per_rev
        self.quick_stop_decel = quick_stop_decel
        self._on_event = on_event
        limits = (cia402.rad_to_counts(position_limits[0], counts_per_rev),
                  cia402.rad_to_counts(position_limits[1], counts_per_rev))
        dictionary = cia402.object_dictionary(
            node_id, position_limits=limits, max_velocity=cia402.rad_to_counts(max_velocity, counts_per_rev))
        self.node = canopen.LocalNode(node_id, dictionary)
        self._lock = threading.Lock()
        self.state = DriveState.SWITCH_ON_DISABLED
        self.error_code = 0
        self._controlword = 0
        self._pending: tuple[int, int] | None = None  # (controlword, target counts/s) of the last RPDO1
        self._target = 0  # counts/s in force
        self._last_target_time: float | None = None
        self._rpdo_timeout = 0.0
        self._sample = (0, 0)  # (position counts, velocity counts/s) at the last world tick
        self._command = 0.0  # rad/s the world was last told
        self._fault_cause: int | None = None  # an injected fault that stays until cleared
        self._stopping_since: float | None = None

        network.add_node(self.node)
        network.subscribe(cia402.NMT_COB_ID, self._on_nmt)
        network.subscribe(cia402.SYNC_COB_ID, self._on_sync)
        self.node.add_write_callback(self._on_sdo_write)
        self.node.add_read_callback(self._on_sdo_read)
        self.node.rpdo.read(from_od=True)
        self.node.rpdo[1].add_callback(self._on_rpdo1)
        self.node.tpdo.read(from_od=True)

    # ------------------------------------------------------------------ power and NMT (bus thread)
    def power_on(self) -> None:
        """Boot: the boot-up message, then PRE-OPERATIONAL (canopen's NMT slave sends both)."""
        self.node.nmt.send_command(NMT_RESET_COMMUNICATION)
        self.node.nmt.send_command(0x80)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 2:
            return
        command, target = data[0], data[1]
        if target not in (0, self.id):
            return
        if command in (NMT_RESET_NODE, NMT_RESET_COMMUNICATION):
            self._reboot(application=command == NMT_RESET_NODE)
        elif command == 0x01:  # start: the host has written the PDO maps it wants
            self.node.rpdo.read()
            self.node.tpdo.read()
            (timer_ms,) = struct.unpack("<H", self.node.get_data(cia402.RPDO1_COMM, 5))
            with self._lock:
                self._rpdo_timeout = timer_ms / 1000.0

    def _reboot(self, *, application: bool) -> None:
        self.node.nmt.stop_heartbeat()
        for index in [i for i in self.node.data_store if i < 0x2000]:
            del self.node.data_store[index]  # communication objects back to their defaults
        self.node.rpdo.read(from_od=True)
        self.node.tpdo.read(from_od=True)
        with self._lock:
            self._pending, self._target, self._last_target_time = None, 0, None
            if application:
                self._controlword = 0
                self.state = DriveState.FAULT if self._fault_cause is not None else DriveState.SWITCH_ON_DISABLED
        self._emit("reboot", "node" if application else "communication")
        self.power_on()

    # ------------------------------------------------------------------------- SDO (bus thread)
    def _on_sdo_write(self, index: int, subindex: int, od: object, data: bytes) -> None:
        if index == cia402.CONTROLWORD:
            with self._lock:
                self._apply_controlword(struct.unpack("<H", data)[0])
        elif index == cia402.MODES_OF_OPERATION and struct.unpack("<b", data)[0] != cia402.PROFILE_VELOCITY_MODE:
            raise canopen.SdoAbortedError(0x06090030)  # value range exceeded: only profile velocity

    def _on_sdo_read(self, index: int, subindex: int, od: object) -> int | None:
        with self._lock:
            if index == cia402.STATUSWORD:
                return cia402.encode_statusword(self.state)
            if index == cia402.ERROR_CODE:
                return self.error_code
            if index == cia402.POSITION_ACTUAL:
                return self._sample[0]
            if index == cia402.VELOCITY_ACTUAL:
                return self._sample[1]
            if index == cia402.MODES_DISPLAY:
                mode = self.node.data_store.get(cia402.MODES_OF_OPERATION, {}).get(0)
                return struct.unpack("<b", mode)[0] if mode else 0
        return None

    # ------------------------------------------------------------------------- PDOs (bus thread)
    def _on_rpdo1(self, pdo: PdoMap) -> None:
        if self.node.nmt.state != "OPERATIONAL":
            return
        values = {var.index: var.raw for var in pdo}
        with self._lock:
            self._pending = (int(values.get(cia402.CONTROLWORD, self._controlword)),
                             int(values.get(cia402.TARGET_VELOCITY, 0)))
            self._last_target_time = self.clock.now()

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.node.nmt.state != "OPERATIONAL":
            return
        with self._lock:
            if self._pending is not None:
                controlword, target = self._pending
                self._pending = None
                self._apply_controlword(controlword)
                self._target = target if self.state is DriveState.OPERATION_ENABLED else 0
            position, velocity = self._sample
            window = cia402.rad_to_counts(VELOCITY_WINDOW_RAD_S, self.counts_per_rev)
            statusword = cia402.encode_statusword(self.state, target_reached=abs(velocity - self._target) <= window)
            error_code = self.error_code
        tpdo1, tpdo2 = self.node.tpdo[1], self.node.tpdo[2]
        for pdo, values in ((tpdo1, {cia402.POSITION_ACTUAL: position, cia402.VELOCITY_ACTUAL: velocity}),
                            (tpdo2, {cia402.STATUSWORD: statusword, cia402.ERROR_CODE: error_code})):
            if not pdo.enabled:
                continue
            for var in pdo:
                var.raw = values.get(var.index, 0)
            pdo.transmit()

    def _apply_controlword(self, controlword: int) -> None:
        """The CiA 402 transition on ``controlword``; caller holds the lock."""
        before = self.state
        after = cia402.drive_transition(before, controlword, self._controlword)
        self._controlword = controlword
        if after is before:
            return
        if before is DriveState.FAULT:
            if self._fault_cause is not None:
                return  # the cause is still there: the reset does not take
            self.error_code = 0
            self._emit("fault_reset")
        self.state = after
        if after is DriveState.OPERATION_ENABLED:
            self._target = 0
            self._last_target_time = self.clock.now()
            self._emit("enabled")
        elif after is DriveState.QUICK_STOP_ACTIVE:
            self._stopping_since = self.clock.now()
            self._emit("quick_stop", "commanded")

    # ------------------------------------------------------------------ faults (any thread)
    def inject_fault(self, code: int = cia402.GENERIC_FAULT_CODE) -> None:
        """A drive fault (over-current, encoder...): fault reaction (quick stop), then FAULT; it
        persists, refusing fault resets, until :meth:`clear_fault`."""
        with self._lock:
            self._fault_cause = code
            self._enter_fault(code)

    def clear_fault(self) -> None:
        """The cause of an injected fault is gone: the next fault reset takes."""
        with self._lock:
            self._fault_cause = None

    def _enter_fault(self, code: int) -> None:
        """Caller holds the lock."""
        if self.state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
            return
        since = None if self._last_target_time is None else self.clock.now() - self._last_target_time
        self.error_code = code
        self.state = DriveState.FAULT_REACTION_ACTIVE
        self._stopping_since = self.clock.now()
        self._emit("quick_stop", f"fault 0x{code:04X}", since)

    # ------------------------------------------------------------- world side (stepping thread)
    def step(self, position: float, velocity: float, dt: float) -> float:
        """Sample the joint (rad, rad/s) and return the velocity to command (rad/s)."""
        now = self.clock.now()
        with self._lock:
            self._sample = (cia402.rad_to_counts(position, self.counts_per_rev),
                            cia402.rad_to_counts(velocity, self.counts_per_rev))
            if (self.state is DriveState.OPERATION_ENABLED and self._rpdo_timeout > 0
                    and self._last_target_time is not None and now - self._last_target_time > self._rpdo_timeout):
                self._enter_fault(cia402.RPDO_TIMEOUT_CODE)
            if self.state is DriveState.OPERATION_ENABLED:
                self._command = cia402.counts_to_rad(self._target, self.counts_per_rev)
                return self._command
            if self.state in (DriveState.QUICK_STOP_ACTIVE, DriveState.FAULT_REACTION_ACTIVE):
                self._command = math.copysign(max(abs(self._command) - self.quick_stop_decel * dt, 0.0), self._command)
                if self._command == 0.0 and abs(velocity) < STOPPED_RAD_S and self._stopping_since is not None:
                    since = None if self._last_target_time is None else now - self._last_target_time
                    self._emit("stopped", f"{now - self._stopping_since:.4f} s after the stop began", since)
                    self._stopping_since = None
                    if self.state is DriveState.FAULT_REACTION_ACTIVE:
                        self.state = DriveState.FAULT  # 14
                        self._emit("fault", f"error code 0x{self.error_code:04X}")
                return self._command
            self._command = 0.0  # not enabled: the brake holds the joint
            return 0.0

    def _emit(self, what: str, detail: str = "", since: float | None = None) -> None:
        event = DriveEvent(self.clock.now(), self.id, what, detail, since)
        log.info("drive %d: %s %s", self.id, what, detail)
        self._on_event(event)
