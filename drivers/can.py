"""The ``can`` arm backend: the arm's joints as CiA 402 drives on CANopen, over any python-can bus.

:class:`CanArm` is the CANopen master of one node per joint (``node_ids``, default 1 to 6) on a
python-can bus given by ``interface`` and ``channel`` (``socketcan`` / ``can0`` on a real arm; the
``socketcand`` interface takes ``channel = "host:port"`` or ``"host:port/can0"``; ``virtual`` in one
process). canopen does the SDO (through :mod:`drivers.sdo`), PDO and NMT protocols; this module
adds the master's behaviour:

- configure: NMT reset communication, wait for every boot-up, then by SDO: check the device type,
  read the joint limits (0x607D, 0x607F), select profile velocity mode (0x6060), set the heartbeat
  producer time (0x1017), map RPDO1 / TPDO1 / TPDO2 (:mod:`protocol.cia402`) with RPDO1's event
  timer as the drives' target timeout; NMT start; the cyclic exchange starts; a drive in FAULT is
  reset (controlword bit 7) and configure fails if the fault stays: this is the fault reset path
  that reconfiguring after ``ERROR`` runs.
- activate: the CiA 402 state machine (canopen's transition table) up to Operation Enabled, driven
  through the cyclic controlword; deactivate: zero velocity, then Shutdown.
- the cyclic exchange at ``sync_rate`` (default 100 Hz): per cycle, RPDO1 to every drive
  (controlword, target velocity), then SYNC; the drives answer with TPDO1 (position, velocity) and
  TPDO2 (statusword, error code), which canopen's notifier thread records. Each cycle checks the
  heartbeat consumer (``heartbeat_timeout``), the drives' NMT and CiA 402 states and the command
  watchdog (``command_timeout``); a lost heartbeat (:class:`~drivers.errors.DriverTimeoutError`)
  or a drive fault (:class:`DriveFaultError`) sends zero velocity and Quick Stop to every drive in
  that same cycle, and is raised by the next call, putting the driver in ``ERROR``.

Pacing: on a clock with ``on_advance`` (the lockstep :class:`~drivers.clock.VirtualClock`) a cycle
runs in the advance callback at every SYNC deadline of virtual time and waits (in wall time, at most
``LOCKSTEP_REPLY_WAIT``) for the drives' TPDOs, which answer within microseconds of bus time; on
any other clock a thread runs the cycles on absolute deadlines, so that neither a busy event loop
nor a stalled caller delays SYNC. SDO transfers, blocking in canopen, run in ``asyncio.to_thread``.

Why not canopen's ``BaseNode402`` state machine: its setters block in wall time waiting for a
statusword that, with synchronous TPDOs in lockstep time, only arrives when the clock advances. The
same transition table (``State402``) is used here, stepped one SYNC cycle at a time on the clock.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import can
import canopen
import numpy as np
from numpy.typing import NDArray

from drivers.base import Arm, ArmCapabilities, JointState
from drivers.clock import Clock
from drivers.errors import DriverConfigError, DriverConnectionError, DriverError, DriverStateError, DriverTimeoutError
from drivers.sdo import RemoteNode
from protocol import cia402
from protocol.cia402 import DriveState, StatuswordError

FloatArray = NDArray[np.float64]

log = logging.getLogger(__name__)

LOCKSTEP_REPLY_WAIT = 0.005  # s of wall time a lockstep cycle waits for the drives' TPDOs
SDO_ATTEMPTS = 6  # canopen's MAX_RETRIES counts attempts
BOOT_ATTEMPTS, BOOT_WAIT = 5, 0.2  # NMT resets sent to a node, s of wall time waiting for its boot-up
NOTIFIER_CYCLE = 0.05  # s: how long canopen's receive thread blocks, hence how long close() may take


class DriveFaultError(DriverError):
    """A CiA 402 drive reports a fault, or left Operation Enabled on its own.

    For example:

    - a drive's statusword says FAULT or FAULT REACTION ACTIVE (``error_code`` from 0x603F, e.g.
      0x8250 when its target timeout tripped);
    - a drive went to Quick Stop Active or Switch On Disabled while the arm was active;
    - a fault reset does not take because the cause is still there.
    """

    def __init__(self, message: str, *, node_id: int, error_code: int = 0) -> None:
        super().__init__(message)
        self.node_id = node_id
        self.error_code = error_code


@dataclass
class _Drive:
    """What the master knows of one drive; written by the notifier thread under the arm's lock."""

    node_id: int
    node: RemoteNode
    position: int = 0  # counts
    velocity: int = 0  # counts/s
    sample_time: float | None = None  # clock time of the SYNC that TPDO1 answered
    tpdo1_seq: int = -1
    statusword: int | None = None
    error_code: int = 0
    tpdo2_seq: int = -1
    heartbeat_time: float | None = None
    nmt_state: int | None = None
    booted: bool = False
    operational_seen: bool = False
    controlword: int = cia402.CW_DISABLE_VOLTAGE
    target: int = 0  # counts/s


def _bus_kwargs(interface: str, channel: str, bus_options: dict[str, Any] | None) -> dict[str, Any]:
    """``can.Bus`` keyword arguments. A socketcand bus is TCP-tuned unless ``bus_options`` say
    otherwise: with Nagle's algorithm the SYNC and six RPDOs of a cycle wait for the gateway's
    delayed ACK, and joint states then came every 50 ms instead of every 10."""
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel}
    if interface == "socketcand":
        kwargs["tcp_tune"] = True
    kwargs.update(bus_options or {})
    if interface == "socketcand" and ":" in channel:
        endpoint, _, can_channel = channel.partition("/")
        host, _, port = endpoint.rpartition(":")
        try:
            kwargs.update(host=host, port=int(port), channel=can_channel or "can0")
        except ValueError:
            raise DriverConfigError(f"socketcand channel must be host:port[/can0], got {channel!r}") from None
    return kwargs


class CanArm(Arm):
    """A joint-velocity arm whose joints are CiA 402 drives on a CAN bus (see the module docstring).

    Options (all plain values, from ``[arm.options]``): ``interface``, ``channel``, ``bus_options``
    (more ``can.Bus`` keyword arguments, e.g. ``bitrate``); ``node_ids``; ``counts_per_rev``
    (encoder counts per joint revolution, one number or one per joint); ``sync_rate`` (Hz);
    ``heartbeat_period`` (s, written to the drives' 0x1017); ``heartbeat_timeout`` (s, the
    consumer's); ``target_timeout`` (s, the drives' RPDO deadline: quick stop when the host falls
    silent); ``command_timeout`` (s without a command before the master itself sends zero, or
    None); ``sdo_timeout`` (s per SDO attempt); ``timeout`` (s per driver call).
    """

    def __init__(
        self,
        *,
        clock: Clock,
        interface: str = "socketcan",
        channel: str = "can0",
        bus_options: dict[str, Any] | None = None,
        node_ids: Sequence[int] = (1, 2, 3, 4, 5, 6),
        counts_per_rev: int | Sequence[int] = cia402.DEFAULT_COUNTS_PER_REV,
        sync_rate: float = 100.0,
        heartbeat_period: float = 0.05,
        heartbeat_timeout: float = 0.25,
        target_timeout: float = 0.2,
        command_timeout: float | None = 0.5,
        sdo_timeout: float = 0.1,
        timeout: float = 3.0,
    ) -> None:
        super().__init__(clock=clock, timeout=timeout)
        ids = [int(n) for n in node_ids]
        if not ids or len(set(ids)) != len(ids) or not all(1 <= n <= 127 for n in ids):
            raise DriverConfigError(f"node_ids must be distinct CANopen node ids 1..127, got {list(node_ids)}")
        cpr = [int(counts_per_rev)] * len(ids) if isinstance(counts_per_rev, int) else [int(c) for c in counts_per_rev]
        if len(cpr) != len(ids) or min(cpr) <= 0:
            raise DriverConfigError(f"counts_per_rev must be positive, one or one per joint, got {counts_per_rev}")
        for name, value in (("sync_rate", sync_rate), ("heartbeat_period", heartbeat_period),
                            ("heartbeat_timeout", heartbeat_timeout), ("target_timeout", target_timeout),
                            ("sdo_timeout", sdo_timeout)):
            if not (math.isfinite(value) and value > 0):
                raise DriverConfigError(f"{name} must be positive, got {value}")
        if heartbeat_timeout <= heartbeat_period:
            raise DriverConfigError(f"heartbeat_timeout {heartbeat_timeout} s must exceed the period {heartbeat_period} s")
        if command_timeout is not None and not (math.isfinite(command_timeout) and command_timeout > 0):
            raise DriverConfigError(f"command_timeout must be positive seconds or None, got {command_timeout}")
        self._bus_kwargs = _bus_kwargs(interface, channel, bus_options)
        self.node_ids = ids
        self.counts_per_rev = cpr
        self.sync_period = 1.0 / sync_rate
        self.heartbeat_period = heartbeat_period
        self.heartbeat_timeout = heartbeat_timeout
        self.target_timeout = target_timeout
        self.command_timeout = command_timeout
        self.sdo_timeout = sdo_timeout
        self.watchdog_trips = 0
        self.bad_frames = 0  # PDOs of the wrong length, counted and ignored
        self._capabilities: ArmCapabilities | None = None
        self._network: canopen.Network | None = None
        self._drives: list[_Drive] = []
        self._lock = threading.Condition()
        self._sync_seq = 0
        self._sync_time = 0.0
        self._failure: DriverError | None = None
        self._waiting_for = ""  # what a wait cut off by the call's timeout was for (_timeout_detail)
        self._expect_enabled = False
        self._monitoring = False  # heartbeat consumer and state checks, on once configured
        self._monitor_start = 0.0
        self._pdos_ready = False
        self._last_command_time = 0.0
        self._unhook: Callable[[], None] | None = None
        self._next_sync = 0.0
        self._thread: threading.Thread | None = None
        self._stop_thread = threading.Event()
        self._lockstep = callable(getattr(clock, "on_advance", None))

    @property
    def capabilities(self) -> ArmCapabilities:
        if self._capabilities is None:
            raise DriverStateError("CanArm: capabilities are read from the drives by configure()")
        return self._capabilities

    def drive_status(self) -> dict[int, tuple[DriveState, int, int]]:
        """Per node id: the CiA 402 state, statusword and error code of the last TPDO2 (for status
        reports; the joint data goes through ``read_state``)."""
        with self._lock:
            return {d.node_id: (self._state_of(d), d.statusword or 0, d.error_code) for d in self._drives}

    # ------------------------------------------------------------------------------ lifecycle
    async def _on_configure(self) -> None:
        self._failure = None
        self._expect_enabled = self._monitoring = self._pdos_ready = False
        network = canopen.Network()
        network.NOTIFIER_CYCLE = NOTIFIER_CYCLE
        self._network = network
        try:
            await asyncio.to_thread(network.connect, **self._bus_kwargs)
        except can.CanError as err:
            raise DriverConnectionError(f"CanArm: cannot open the CAN bus {self._bus_kwargs}: {err}") from err
        self._drives = []
        for node_id in self.node_ids:
            node = RemoteNode(node_id, cia402.object_dictionary(node_id))
            node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout
            node.sdo.MAX_RETRIES = SDO_ATTEMPTS
            network.add_node(node)
            drive = _Drive(node_id, node)
            node.nmt.add_heartbeat_callback(lambda state, d=drive: self._on_heartbeat(d, state))
            self._drives.append(drive)
        await self._boot()
        log.debug("CanArm: all drives booted at t = %.3f", self.clock.now())
        limits = await asyncio.gather(*(asyncio.to_thread(self._configure_drive, d) for d in self._drives))
        lower, upper, vmax = (np.array(v) for v in zip(*limits, strict=True))
        self._capabilities = ArmCapabilities(
            joint_count=len(self._drives), velocity_limits=vmax, position_lower=lower, position_upper=upper,
            feedback_rate=1.0 / self.sync_period, command_timeout=self.command_timeout)
        self._pdos_ready = True
        log.debug("CanArm: drives configured by SDO at t = %.3f", self.clock.now())
        network.nmt.send_command(0x01)  # start: PDOs flow from the next SYNC on
        self._start_cycles()
        await self._wait(lambda: [d.node_id for d in self._drives
                                  if not (d.tpdo2_seq >= 0 and d.tpdo1_seq >= 0 and d.operational_seen)],
                         "the first TPDOs and OPERATIONAL heartbeat", retry=self._restart_stragglers)
        log.debug("CanArm: cyclic exchange running at t = %.3f", self.clock.now())
        await self._reset_faults()
        with self._lock:
            self._monitor_start = self.clock.now()
            self._monitoring = True

    async def _boot(self) -> None:
        """NMT reset communication, and wait for every boot-up message; a node whose boot-up (or
        reset command) was lost on the bus is reset again."""
        assert self._network is not None
        self._network.nmt.send_command(0x82)  # reset communication, all nodes
        for _attempt in range(BOOT_ATTEMPTS):
            # boot-up needs no time on the clock to pass, only the drives' answer: wait in wall time
            if await asyncio.to_thread(self._wait_wall, lambda: all(d.booted for d in self._drives), BOOT_WAIT):
                return
            for drive in self._drives:
                if not drive.booted:
                    drive.node.nmt.send_command(0x82)
        missing = [d.node_id for d in self._drives if not d.booted]
        raise DriverTimeoutError(f"CanArm: no boot-up message from node(s) {missing}")

    def _restart_stragglers(self) -> None:
        """NMT start again to any node whose heartbeat does not say OPERATIONAL yet (a lost start)."""
        for drive in self._drives:
            if not drive.operational_seen and drive.heartbeat_time is not None:
                drive.node.nmt.send_command(0x01)

    def _configure_drive(self, drive: _Drive) -> tuple[float, float, float]:
        """SDO configuration of one drive (blocking: runs in a thread); returns its joint limits."""
        sdo, cpr = drive.node.sdo, self.counts_per_rev[self.node_ids.index(drive.node_id)]
        try:
            device_type = sdo[cia402.DEVICE_TYPE].raw
            if device_type & 0xFFFF != 402:
                raise DriverError(f"CanArm: node {drive.node_id} is not a CiA 402 drive (device type 0x{device_type:08X})")
            low = cia402.counts_to_rad(sdo[cia402.SOFTWARE_POSITION_LIMIT][1].raw, cpr)
            high = cia402.counts_to_rad(sdo[cia402.SOFTWARE_POSITION_LIMIT][2].raw, cpr)
            vmax = cia402.counts_to_rad(sdo[cia402.MAX_PROFILE_VELOCITY].raw, cpr)
            sdo[cia402.MODES_OF_OPERATION].raw = cia402.PROFILE_VELOCITY_MODE
            if sdo[cia402.MODES_DISPLAY].raw != cia402.PROFILE_VELOCITY_MODE:
                raise DriverError(f"CanArm: node {drive.node_id} did not enter profile velocity mode")
            sdo[cia402.HEARTBEAT_PRODUCER].raw = round(self.heartbeat_period * 1000)
            for pdos in (drive.node.rpdo, drive.node.tpdo):
                pdos.read(from_od=True)  # the drive's EDS defaults; what we want is written next
            layout = ((drive.node.rpdo[1], cia402.RPDO1), (drive.node.tpdo[1], cia402.TPDO1),
                      (drive.node.tpdo[2], cia402.TPDO2))
            for pdo, entries in layout:
                pdo.clear()
                for index, _bits in entries:
                    pdo.add_variable(index)
                pdo.trans_type = 1
                pdo.enabled = True
            drive.node.rpdo[1].event_timer = round(self.target_timeout * 1000)
            for pdo, _entries in layout:
                pdo.save()
            drive.node.tpdo[1].add_callback(lambda pdo, d=drive: self._on_tpdo1(d, pdo))
            drive.node.tpdo[2].add_callback(lambda pdo, d=drive: self._on_tpdo2(d, pdo))
        except canopen.SdoAbortedError as err:
            raise DriverError(f"CanArm: node {drive.node_id} refused its configuration: {err}") from err
        except canopen.SdoCommunicationError as err:
            raise DriverTimeoutError(f"CanArm: node {drive.node_id} does not answer SDO: {err}") from err
        return low, high, vmax

    async def _reset_faults(self) -> None:
        """The CiA 402 fault reset of every drive in FAULT (a rising edge of controlword bit 7)."""
        faulted = [d for d in self._drives if self._state_of(d) in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)]
        if not faulted:
            return
        for drive in faulted:
            log.info("CanArm: node %d in FAULT (0x%04X), resetting", drive.node_id, drive.error_code)
        with self._lock:
            for drive in faulted:
                drive.controlword = cia402.CW_DISABLE_VOLTAGE
        await self._wait_cycles(2)
        with self._lock:
            for drive in faulted:
                drive.controlword = cia402.CW_FAULT_RESET
        await self._wait_cycles(2)
        with self._lock:
            for drive in faulted:
                drive.controlword = cia402.CW_DISABLE_VOLTAGE
        await self._wait_cycles(2)
        for drive in faulted:
            if self._state_of(drive) is not DriveState.SWITCH_ON_DISABLED:
                raise DriveFaultError(
                    f"CanArm: node {drive.node_id} stays in {self._state_of(drive).value} after a fault reset "
                    f"(error code 0x{drive.error_code:04X})", node_id=drive.node_id, error_code=drive.error_code)

    async def _on_activate(self) -> None:
        self._raise_failure()
        with self._lock:
            for drive in self._drives:
                drive.target = 0
            self._last_command_time = self.clock.now()
        await self._reach(DriveState.OPERATION_ENABLED)
        self._expect_enabled = True

    async def _on_deactivate(self) -> None:
        self._expect_enabled = False
        await self._reach(DriveState.READY_TO_SWITCH_ON)

    async def _reach(self, goal: DriveState) -> None:
        """Step every drive's state machine towards ``goal``, one transition per SYNC cycle."""
        for _ in range(8):
            self._raise_failure()
            pending = [d for d in self._drives if self._state_of(d) is not goal]
            if not pending:
                return
            with self._lock:
                for drive in pending:
                    drive.controlword = cia402.controlword_towards(self._state_of(drive), goal)
            await self._wait_cycles(2)
        states = {d.node_id: self._state_of(d).value for d in self._drives}
        raise DriverTimeoutError(f"CanArm: the drives did not reach {goal.value}: {states}")

    def _on_close(self) -> None:
        self._stop_cycles()
        network, self._network = self._network, None
        if network is None:
            return
        try:
            if network.bus is not None and self._pdos_ready:
                for drive in self._drives:  # leave every drive braking: zero velocity, Quick Stop
                    drive.target, drive.controlword = 0, cia402.CW_QUICK_STOP
                    self._send_rpdo(drive)
                network.sync.transmit()
        except (can.CanError, OSError, RuntimeError) as err:
            log.warning("CanArm: could not send the final quick stop: %s", err)
        finally:
            network.disconnect()

    # --------------------------------------------------------------------------- the loop's calls
    async def _read_state(self) -> JointState:
        self._raise_failure()
        with self._lock:
            times = [d.sample_time for d in self._drives]
            if any(t is None for t in times):
                raise DriverError("CanArm: no joint state received yet")
            position = [cia402.counts_to_rad(d.position, c) for d, c in zip(self._drives, self.counts_per_rev)]
            velocity = [cia402.counts_to_rad(d.velocity, c) for d, c in zip(self._drives, self.counts_per_rev)]
            return JointState(np.array(position), np.array(velocity), min(t for t in times if t is not None))

    async def _command_velocities(self, qdot: FloatArray) -> None:
        self._raise_failure()
        targets = [cia402.rad_to_counts(float(v), c) for v, c in zip(qdot, self.counts_per_rev, strict=True)]
        with self._lock:
            for drive, target in zip(self._drives, targets, strict=True):
                drive.target = target
            self._last_command_time = self.clock.now()

    async def _stop(self) -> None:
        """Zero velocity to every drive, and wait until a SYNC cycle has carried it."""
        with self._lock:
            for drive in self._drives:
                drive.target = 0
            self._last_command_time = self.clock.now()
        if self._drives and (self._thread is not None or self._unhook is not None):
            await self._wait_cycles(1, raise_failure=False)

    def _raise_failure(self) -> None:
        with self._lock:
            failure = self._failure
        if failure is not None:
            raise failure

    # ------------------------------------------------------------------------ waiting on the clock
    async def _wait(
        self, pending: Callable[[], list[int]], what: str, *, raise_failure: bool = True,
        retry: Callable[[], None] | None = None
    ) -> None:
        """Wait (on the clock, a SYNC period at a time) until ``pending()``, the nodes still owing
        ``what``, is empty; the call's timeout bounds it, and its error then names them. ``retry``
        is called every heartbeat period of waiting, to repeat a request whose frame may have been lost."""
        periods = max(1, round(self.heartbeat_period / self.sync_period))
        nodes: list[int] = []
        self._waiting_for = ""  # not what an earlier, cancelled wait was for
        try:
            for n in itertools.count(1):
                with self._lock:
                    nodes = pending()
                    if not nodes:
                        return
                    if raise_failure and self._failure is not None:
                        raise self._failure
                if retry is not None and n % (2 * periods) == 0:
                    retry()
                await self.clock.sleep_until(self.clock.now() + self.sync_period)
        except asyncio.CancelledError:
            self._waiting_for = f"{what} from node(s) {nodes}"
            log.warning("CanArm: gave up waiting for %s", self._waiting_for)
            raise

    def _timeout_detail(self) -> str:
        detail, self._waiting_for = self._waiting_for, ""
        return detail

    def _wait_wall(self, done: Callable[[], bool], timeout: float) -> bool:
        """Block (in a thread) until ``done()`` or ``timeout`` seconds of wall time."""
        with self._lock:
            return self._lock.wait_for(done, timeout=timeout)

    async def _wait_cycles(self, n: int, *, raise_failure: bool = True) -> None:
        """Wait until ``n`` more SYNC cycles have been answered (or, with frames lost, ``n + 2`` sent)."""
        with self._lock:
            goal = self._sync_seq + n
        await self._wait(lambda: [] if self._sync_seq >= goal + 2 else [d.node_id for d in self._drives
                                                                          if d.tpdo2_seq < goal],
                         f"the answers to {n} SYNC cycles", raise_failure=raise_failure)

    # ------------------------------------------------------------------------- the cyclic exchange
    def _start_cycles(self) -> None:
        self._next_sync = self.clock.now()
        if self._lockstep:
            self._unhook = self.clock.on_advance(self._on_advance)  # type: ignore[attr-defined]
        else:
            self._stop_thread.clear()
            self._thread = threading.Thread(target=self._run_cycles, name="CanArm SYNC", daemon=True)
            self._thread.start()

    def _stop_cycles(self) -> None:
        if self._unhook is not None:
            self._unhook()
            self._unhook = None
        if self._thread is not None:
            self._stop_thread.set()
            self._thread.join()
            self._thread = None

    def _on_advance(self, dt: float) -> None:
        now = self.clock.now()
        if now + 1e-9 < self._next_sync:
            return
        self._next_sync = max(self._next_sync + self.sync_period, now)
        seq = self._cycle(now)
        with self._lock:  # the drives answer within bus microseconds: wait for them in wall time
            self._lock.wait_for(lambda: all(d.tpdo1_seq >= seq and d.tpdo2_seq >= seq for d in self._drives),
                                timeout=LOCKSTEP_REPLY_WAIT)

    def _run_cycles(self) -> None:
        deadline = self.clock.now()
        while True:
            deadline += self.sync_period
            if self._stop_thread.wait(max(0.0, deadline - self.clock.now())):
                return
            self._cycle(self.clock.now())

    def _cycle(self, now: float) -> int:
        """One SYNC cycle: check the drives, send RPDO1 to each, then SYNC; returns its number."""
        with self._lock:
            if self._failure is None and self._monitoring:
                self._failure = self._check(now)
            if self._failure is not None:
                for drive in self._drives:  # the arm stops in the cycle the failure is noticed
                    drive.target = 0
                    if self._expect_enabled:
                        drive.controlword = cia402.CW_QUICK_STOP
            elif (self.command_timeout is not None and any(d.target for d in self._drives)
                  and now - self._last_command_time > self.command_timeout):
                log.warning("CanArm: no command for %.3f s, stopping the arm", self.command_timeout)
                for drive in self._drives:
                    drive.target = 0
                self.watchdog_trips += 1
            self._sync_seq += 1
            self._sync_time = now
            seq = self._sync_seq
        try:
            for drive in self._drives:
                self._send_rpdo(drive)
            assert self._network is not None
            self._network.sync.transmit()
        except (can.CanError, OSError, RuntimeError) as err:
            with self._lock:
                if self._failure is None:
                    self._failure = DriverConnectionError(f"CanArm: sending on the CAN bus failed: {err!r}")
        return seq

    def _send_rpdo(self, drive: _Drive) -> None:
        pdo = drive.node.rpdo[1]
        values = {cia402.CONTROLWORD: drive.controlword, cia402.TARGET_VELOCITY: drive.target}
        for var in pdo:
            var.raw = values[var.index]
        pdo.transmit()

    def _check(self, now: float) -> DriverError | None:
        """The first thing wrong with the drives at ``now`` (caller holds the lock), or None."""
        for drive in self._drives:
            if now - max(drive.heartbeat_time or -math.inf, self._monitor_start) > self.heartbeat_timeout:
                return DriverTimeoutError(
                    f"CanArm: no heartbeat from node {drive.node_id} for {self.heartbeat_timeout} s")
            if drive.nmt_state != 5:
                return DriverConnectionError(f"CanArm: node {drive.node_id} left OPERATIONAL (NMT state {drive.nmt_state})")
            if now - max(drive.sample_time or -math.inf, self._monitor_start) > self.heartbeat_timeout:
                return DriverTimeoutError(f"CanArm: node {drive.node_id} sends no TPDO for {self.heartbeat_timeout} s")
            if drive.statusword is None:
                continue
            state = self._state_of(drive)
            if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
                return DriveFaultError(f"CanArm: node {drive.node_id} in {state.value}, error code 0x{drive.error_code:04X}",
                                       node_id=drive.node_id, error_code=drive.error_code)
            if self._expect_enabled and state is not DriveState.OPERATION_ENABLED:
                return DriveFaultError(f"CanArm: node {drive.node_id} left Operation Enabled for {state.value}",
                                       node_id=drive.node_id, error_code=drive.error_code)
        return None

    @staticmethod
    def _state_of(drive: _Drive) -> DriveState:
        try:
            return cia402.decode_statusword(drive.statusword if drive.statusword is not None else 0)
        except StatuswordError:
            return DriveState.NOT_READY_TO_SWITCH_ON

    # ----------------------------------------------------------------- receive (notifier thread)
    def _on_heartbeat(self, drive: _Drive, state: int) -> None:
        with self._lock:
            if state == 0:  # boot-up: expected during configure, a reboot behind our back otherwise
                drive.booted = True
                drive.nmt_state = 0
                # OPERATIONAL heard before the boot-up is from before the reset: a reset after a fault
                # reconnects to drives still OPERATIONAL, and took that for the start it waits for,
                # then found the node PRE-OPERATIONAL (127) once it checked the drives
                drive.operational_seen = False
                self._lock.notify_all()
            else:
                drive.nmt_state = state
                drive.operational_seen |= state == 5
            drive.heartbeat_time = self.clock.now() if state != 0 else drive.heartbeat_time

    def _decode(self, drive: _Drive, pdo: canopen.pdo.PdoMap, layout: tuple[tuple[int, int], ...]) -> dict[int, int] | None:
        """The values of a received TPDO, or None (counted, logged) if its length is not the mapped one:
        a bad frame must not reach canopen's notifier as an exception, which would stop the bus."""
        if len(pdo.data) * 8 != sum(bits for _index, bits in layout):
            with self._lock:
                self.bad_frames += 1
            log.warning("CanArm: node %d sent a %d-byte PDO 0x%X, ignored", drive.node_id, len(pdo.data), pdo.cob_id)
            return None
        return {var.index: int(var.raw) for var in pdo}

    def _on_tpdo1(self, drive: _Drive, pdo: canopen.pdo.PdoMap) -> None:
        values = self._decode(drive, pdo, cia402.TPDO1)
        if values is None:
            return
        with self._lock:
            drive.position = int(values[cia402.POSITION_ACTUAL])
            drive.velocity = int(values[cia402.VELOCITY_ACTUAL])
            drive.sample_time = self._sync_time
            drive.tpdo1_seq = self._sync_seq
            self._lock.notify_all()

    def _on_tpdo2(self, drive: _Drive, pdo: canopen.pdo.PdoMap) -> None:
        values = self._decode(drive, pdo, cia402.TPDO2)
        if values is None:
            return
        with self._lock:
            drive.statusword = int(values[cia402.STATUSWORD])
            drive.error_code = int(values[cia402.ERROR_CODE])
            drive.tpdo2_seq = self._sync_seq
            self._lock.notify_all()
