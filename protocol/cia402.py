"""The CANopen / CiA 402 contract between the host (``drivers.can``) and the drives (``sim.can``).

Both ends agree here on: the object dictionary of one joint drive (the drive's EDS, written in code),
the PDO layout of the SYNC-driven exchange, the CiA 402 state machine (statusword decoding,
controlword commands, the drive-side transitions), unit scaling between encoder counts and radians,
and the bit length of a CAN frame on the wire (for bus-load figures).

PDO layout (every PDO synchronous, transmission type 1: an RPDO takes effect at the next SYNC, a
TPDO is sampled and sent at every SYNC)::

    RPDO1  0x200+id  controlword 0x6040 (u16), target velocity 0x60FF (i32, counts/s)   6 bytes
    TPDO1  0x180+id  position actual 0x6064 (i32, counts), velocity actual 0x606C (i32)  8 bytes
    TPDO2  0x280+id  statusword 0x6041 (u16), error code 0x603F (u16)                  4 bytes

RPDO1's event timer (0x1400:05, CiA 301 deadline monitoring) is the drive's target timeout: an
enabled drive that receives no RPDO1 for that long quick-stops and faults with error code 0x8250.

Only the third-party ``canopen`` library is imported (its object-dictionary types and its CiA 402
transition table), nothing of ours.
"""

from __future__ import annotations

import math
from enum import Enum

from canopen import objectdictionary as od
from canopen.profiles.p402 import State402

# ---------------------------------------------------------------------------------- object indices
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
COB_ID_SYNC = 0x1005
HEARTBEAT_PRODUCER = 0x1017  # u16, ms
RPDO1_COMM, RPDO1_MAP = 0x1400, 0x1600
TPDO1_COMM, TPDO1_MAP = 0x1800, 0x1A00
TPDO2_COMM, TPDO2_MAP = 0x1801, 0x1A01
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
SOFTWARE_POSITION_LIMIT = 0x607D  # sub 1 min, sub 2 max, counts
MAX_PROFILE_VELOCITY = 0x607F  # counts/s
TARGET_VELOCITY = 0x60FF
SUPPORTED_DRIVE_MODES = 0x6502

PROFILE_VELOCITY_MODE = 3  # 0x6060 value of profile velocity mode
DEVICE_TYPE_SERVO = 0x00020192  # CiA 402, servo drive
RPDO_TIMEOUT_CODE = 0x8250  # EMCY / 0x603F: RPDO timeout (CiA 301)
GENERIC_FAULT_CODE = 0x1000
DEFAULT_TARGET_TIMEOUT_MS = 200  # RPDO1 deadline of a drive out of the box

RPDO1 = ((CONTROLWORD, 16), (TARGET_VELOCITY, 32))
TPDO1 = ((POSITION_ACTUAL, 32), (VELOCITY_ACTUAL, 32))
TPDO2 = ((STATUSWORD, 16), (ERROR_CODE, 16))

SYNC_COB_ID = 0x080
NMT_COB_ID = 0x000


def rpdo1_cob_id(node_id: int) -> int:
    return 0x200 + node_id


def tpdo1_cob_id(node_id: int) -> int:
    return 0x180 + node_id


def tpdo2_cob_id(node_id: int) -> int:
    return 0x280 + node_id


def heartbeat_cob_id(node_id: int) -> int:
    return 0x700 + node_id


# ------------------------------------------------------------------------------ the state machine
class DriveState(str, Enum):
    """The CiA 402 power states, named as canopen's :class:`State402` names them."""

    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


class StatuswordError(ValueError):
    """A statusword that matches no CiA 402 state."""


# statusword value per state (the bits State402.SW_MASK tests), plus bit 4 "voltage enabled"
_STATUSWORD_BITS = {
    DriveState.NOT_READY_TO_SWITCH_ON: 0x00,
    DriveState.SWITCH_ON_DISABLED: 0x40,
    DriveState.READY_TO_SWITCH_ON: 0x21,
    DriveState.SWITCHED_ON: 0x23 | 0x10,
    DriveState.OPERATION_ENABLED: 0x27 | 0x10,
    DriveState.QUICK_STOP_ACTIVE: 0x07 | 0x10,
    DriveState.FAULT_REACTION_ACTIVE: 0x0F | 0x10,
    DriveState.FAULT: 0x08,
}
SW_REMOTE = 0x0200  # bit 9: the drive follows the bus
SW_TARGET_REACHED = 0x0400  # bit 10 (profile velocity: speed reached the target)

CW_FAULT_RESET = 0x0080
CW_DISABLE_VOLTAGE = State402.CW_DISABLE_VOLTAGE
CW_SHUTDOWN = State402.CW_SHUTDOWN
CW_SWITCH_ON = State402.CW_SWITCH_ON
CW_ENABLE_OPERATION = State402.CW_OPERATION_ENABLED
CW_QUICK_STOP = State402.CW_QUICK_STOP


def encode_statusword(state: DriveState, *, target_reached: bool = False) -> int:
    """The statusword a drive reports in ``state`` (remote bit set)."""
    return _STATUSWORD_BITS[state] | SW_REMOTE | (SW_TARGET_REACHED if target_reached else 0)


def decode_statusword(statusword: int) -> DriveState:
    """The CiA 402 state a statusword reports (canopen's masks), or :class:`StatuswordError`."""
    for name, (mask, bits) in State402.SW_MASK.items():
        if statusword & mask == bits:
            return DriveState(name)
    raise StatuswordError(f"statusword 0x{statusword:04X} matches no CiA 402 state")


def controlword_towards(current: DriveState, target: DriveState) -> int:
    """The controlword of the next transition from ``current`` on the way to ``target``.

    The path is canopen's (:class:`State402`): its direct transitions, else its next step towards
    Operation Enabled. From ``FAULT`` that is the fault reset (bit 7, which acts on its rising edge,
    so the host sends a controlword without it in between).
    """
    if current is target:
        raise ValueError(f"already in {current.value}")
    if target in (DriveState.NOT_READY_TO_SWITCH_ON, DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
        raise ValueError(f"{target.value} cannot be commanded")
    if (current.value, target.value) in State402.TRANSITIONTABLE:
        return State402.TRANSITIONTABLE[(current.value, target.value)]
    step = State402.next_state_indirect(current.value)
    if step is None or (current.value, step) not in State402.TRANSITIONTABLE:
        raise ValueError(f"no commanded transition leads from {current.value} towards {target.value}")
    return State402.TRANSITIONTABLE[(current.value, step)]


def drive_transition(state: DriveState, controlword: int, previous_controlword: int) -> DriveState:
    """Where a drive goes from ``state`` on ``controlword`` (CiA 402 device control, fig. 9).

    Only the commanded transitions; the automatic ones (0, 1, 13, 14 and the end of a quick stop)
    are the drive's own business. ``previous_controlword`` detects the rising edge of fault reset.
    """
    if state is DriveState.FAULT:
        rising = controlword & CW_FAULT_RESET and not previous_controlword & CW_FAULT_RESET
        return DriveState.SWITCH_ON_DISABLED if rising else state  # 15
    if state in (DriveState.NOT_READY_TO_SWITCH_ON, DriveState.FAULT_REACTION_ACTIVE):
        return state
    enable_voltage = controlword & 0x02
    quick_stop_off = controlword & 0x04  # bit 2 is "quick stop" active low
    if not enable_voltage:
        return DriveState.SWITCH_ON_DISABLED  # 7, 9, 10, 12
    if not quick_stop_off:
        if state is DriveState.OPERATION_ENABLED:
            return DriveState.QUICK_STOP_ACTIVE  # 11
        if state is DriveState.QUICK_STOP_ACTIVE:
            return state
        return DriveState.SWITCH_ON_DISABLED  # 7, 10
    command = controlword & 0x0F
    if state is DriveState.QUICK_STOP_ACTIVE:
        return DriveState.OPERATION_ENABLED if command == 0x0F else state  # 16
    if command in (0x06, 0x0E):  # shutdown: 2, 6, 8
        return DriveState.READY_TO_SWITCH_ON
    if command == 0x07:  # switch on: 3, 5 (from operation enabled: disable operation)
        return DriveState.SWITCHED_ON if state is not DriveState.SWITCH_ON_DISABLED else state
    if command == 0x0F:  # switch on + enable operation: 4 (3 + 4 from ready to switch on)
        if state in (DriveState.SWITCHED_ON, DriveState.READY_TO_SWITCH_ON, DriveState.OPERATION_ENABLED):
            return DriveState.OPERATION_ENABLED
    return state


# ------------------------------------------------------------------------------------ unit scaling
DEFAULT_COUNTS_PER_REV = 1 << 19  # a 19-bit absolute encoder on the joint's output


def counts_per_rad(counts_per_rev: int) -> float:
    if counts_per_rev <= 0:
        raise ValueError(f"counts_per_rev must be positive, got {counts_per_rev}")
    return counts_per_rev / (2.0 * math.pi)


def rad_to_counts(value_rad: float, counts_per_rev: int) -> int:
    """Radians (or rad/s) to the nearest count (or count/s), as an int32 on the wire."""
    counts = round(value_rad * counts_per_rad(counts_per_rev))
    if not -(2**31) <= counts < 2**31:
        raise OverflowError(f"{value_rad} rad is {counts} counts, beyond int32")
    return counts


def counts_to_rad(counts: int, counts_per_rev: int) -> float:
    return counts / counts_per_rad(counts_per_rev)


# ------------------------------------------------------------------------- the object dictionary
def _var(name: str, index: int, subindex: int, data_type: int, access: str, default: int) -> od.ODVariable:
    var = od.ODVariable(name, index, subindex)
    var.data_type = data_type
    var.access_type = access
    var.default = default
    return var


def _pdo_records(
    dictionary: od.ObjectDictionary, comm: int, mapping: int, cob_id: int, entries: tuple[tuple[int, int], ...],
    event_timer_ms: int = 0,
) -> None:
    """A PDO's communication record (sub 1 COB-ID, 2 transmission type, 3 inhibit, 5 event timer) and
    its mapping record with 8 entries, defaulting to ``entries`` (index, bits) on ``cob_id``."""
    record = od.ODRecord(f"PDO communication 0x{comm:04X}", comm)
    record.add_member(_var("Highest sub-index", comm, 0, od.UNSIGNED8, "const", 5))
    record.add_member(_var("COB-ID", comm, 1, od.UNSIGNED32, "rw", cob_id))
    record.add_member(_var("Transmission type", comm, 2, od.UNSIGNED8, "rw", 1))
    record.add_member(_var("Inhibit time", comm, 3, od.UNSIGNED16, "rw", 0))
    record.add_member(_var("Event timer", comm, 5, od.UNSIGNED16, "rw", event_timer_ms))
    dictionary.add_object(record)
    maps = od.ODRecord(f"PDO mapping 0x{mapping:04X}", mapping)
    maps.add_member(_var("Number of entries", mapping, 0, od.UNSIGNED8, "rw", len(entries)))
    for sub in range(1, 9):
        default = entries[sub - 1][0] << 16 | entries[sub - 1][1] if sub <= len(entries) else 0
        maps.add_member(_var(f"Mapping entry {sub}", mapping, sub, od.UNSIGNED32, "rw", default))
    dictionary.add_object(maps)


def object_dictionary(
    node_id: int, *, position_limits: tuple[int, int] = (-(2**31), 2**31 - 1), max_velocity: int = 2**31 - 1
) -> od.ObjectDictionary:
    """The object dictionary of one joint drive (what its EDS would say), for both ends.

    The drive fills in its own limits (counts, counts/s); the host reads them by SDO.
    """
    d = od.ObjectDictionary()
    d.node_id = node_id
    d.add_object(_var("Device type", DEVICE_TYPE, 0, od.UNSIGNED32, "ro", DEVICE_TYPE_SERVO))
    d.add_object(_var("Error register", ERROR_REGISTER, 0, od.UNSIGNED8, "ro", 0))
    d.add_object(_var("COB-ID SYNC", COB_ID_SYNC, 0, od.UNSIGNED32, "rw", SYNC_COB_ID))
    d.add_object(_var("Producer heartbeat time", HEARTBEAT_PRODUCER, 0, od.UNSIGNED16, "rw", 0))
    _pdo_records(d, RPDO1_COMM, RPDO1_MAP, rpdo1_cob_id(node_id), RPDO1, DEFAULT_TARGET_TIMEOUT_MS)
    _pdo_records(d, TPDO1_COMM, TPDO1_MAP, tpdo1_cob_id(node_id), TPDO1)
    _pdo_records(d, TPDO2_COMM, TPDO2_MAP, tpdo2_cob_id(node_id), TPDO2)
    d.add_object(_var("Error code", ERROR_CODE, 0, od.UNSIGNED16, "ro", 0))
    d.add_object(_var("Controlword", CONTROLWORD, 0, od.UNSIGNED16, "rw", 0))
    d.add_object(_var("Statusword", STATUSWORD, 0, od.UNSIGNED16, "ro", 0))
    d.add_object(_var("Quick stop option code", QUICK_STOP_OPTION, 0, od.INTEGER16, "rw", 2))
    d.add_object(_var("Modes of operation", MODES_OF_OPERATION, 0, od.INTEGER8, "rw", 0))
    d.add_object(_var("Modes of operation display", MODES_DISPLAY, 0, od.INTEGER8, "ro", 0))
    d.add_object(_var("Position actual value", POSITION_ACTUAL, 0, od.INTEGER32, "ro", 0))
    d.add_object(_var("Velocity actual value", VELOCITY_ACTUAL, 0, od.INTEGER32, "ro", 0))
    limits = od.ODArray("Software position limit", SOFTWARE_POSITION_LIMIT)
    limits.add_member(_var("Highest sub-index", SOFTWARE_POSITION_LIMIT, 0, od.UNSIGNED8, "const", 2))
    limits.add_member(_var("Min position limit", SOFTWARE_POSITION_LIMIT, 1, od.INTEGER32, "ro", position_limits[0]))
    limits.add_member(_var("Max position limit", SOFTWARE_POSITION_LIMIT, 2, od.INTEGER32, "ro", position_limits[1]))
    d.add_object(limits)
    d.add_object(_var("Max profile velocity", MAX_PROFILE_VELOCITY, 0, od.UNSIGNED32, "ro", max_velocity))
    d.add_object(_var("Target velocity", TARGET_VELOCITY, 0, od.INTEGER32, "rw", 0))
    d.add_object(_var("Supported drive modes", SUPPORTED_DRIVE_MODES, 0, od.UNSIGNED32, "ro", 1 << 2))
    return d


# ------------------------------------------------------------------------------ frames on the wire
def _crc15(bits: list[int]) -> int:
    crc = 0
    for bit in bits:
        nxt = bit ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return crc


def frame_bits(can_id: int, data: bytes, *, remote: bool = False) -> int:
    """Bits a classic CAN 2.0A data frame occupies on the wire, stuff bits counted exactly.

    Start of frame through CRC is stuffed (a complement bit after five equal bits, the stuff bit
    counting towards the next run), computed on this frame's actual bits and CRC-15; then CRC
    delimiter, ACK slot and delimiter, end of frame (7) and the interframe space (3): 47 + 8 n bits
    before stuffing.
    """
    if not 0 <= can_id <= 0x7FF or len(data) > 8:
        raise ValueError(f"not a classic 11-bit frame: id 0x{can_id:X}, {len(data)} bytes")
    head = [0] + [(can_id >> (10 - i)) & 1 for i in range(11)] + [int(remote), 0, 0]
    head += [(len(data) >> (3 - i)) & 1 for i in range(4)]
    payload = [] if remote else [(byte >> (7 - i)) & 1 for byte in data for i in range(8)]
    stuffed_part = head + payload
    crc = _crc15(stuffed_part)
    stuffed_part += [(crc >> (14 - i)) & 1 for i in range(15)]
    stuff, run, last = 0, 0, None
    for bit in stuffed_part:
        if bit == last:
            run += 1
        else:
            run, last = 1, bit
        if run == 5:
            stuff += 1
            run, last = 1, 1 - bit  # the stuff bit starts the next run
    return len(stuffed_part) + stuff + 13
