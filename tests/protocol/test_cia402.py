"""The CiA 402 contract: statusword and controlword against the standard's tables, the drive's
transitions, count scaling, and CAN frame bit lengths against hand-worked frames."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol import cia402
from protocol.cia402 import DriveState


@pytest.mark.parametrize(
    ("statusword", "state"),
    [  # CiA 402 table 30 (x: bits the state does not fix), with our remote bit 9 set
        (0x0240, DriveState.SWITCH_ON_DISABLED),
        (0x0221, DriveState.READY_TO_SWITCH_ON),
        (0x0233, DriveState.SWITCHED_ON),
        (0x0237, DriveState.OPERATION_ENABLED),
        (0x0217, DriveState.QUICK_STOP_ACTIVE),
        (0x021F, DriveState.FAULT_REACTION_ACTIVE),
        (0x0208, DriveState.FAULT),
        (0x0200, DriveState.NOT_READY_TO_SWITCH_ON),
    ],
)
def test_statuswords_decode_as_the_standard_tabulates(statusword: int, state: DriveState) -> None:
    assert cia402.decode_statusword(statusword) is state
    assert cia402.encode_statusword(state) == statusword
    assert cia402.decode_statusword(cia402.encode_statusword(state, target_reached=True)) is state


def test_a_statusword_of_no_state_is_a_typed_error() -> None:
    with pytest.raises(cia402.StatuswordError, match="0x0001"):
        cia402.decode_statusword(0x0001)


def test_the_path_to_operation_enabled_takes_the_standard_commands() -> None:
    state, previous, sent = DriveState.SWITCH_ON_DISABLED, 0, []
    while state is not DriveState.OPERATION_ENABLED:
        controlword = cia402.controlword_towards(state, DriveState.OPERATION_ENABLED)
        sent.append(controlword)
        state, previous = cia402.drive_transition(state, controlword, previous), controlword
    assert sent == [0x06, 0x07, 0x0F]  # shutdown, switch on, enable operation
    assert cia402.drive_transition(state, 0x02, previous) is DriveState.QUICK_STOP_ACTIVE
    assert cia402.drive_transition(DriveState.QUICK_STOP_ACTIVE, 0x0F, 0x02) is DriveState.OPERATION_ENABLED
    assert cia402.drive_transition(state, 0x06, 0x0F) is DriveState.READY_TO_SWITCH_ON
    assert cia402.drive_transition(state, 0x00, 0x0F) is DriveState.SWITCH_ON_DISABLED


def test_fault_reset_acts_on_the_rising_edge_of_bit_7_only() -> None:
    assert cia402.controlword_towards(DriveState.FAULT, DriveState.OPERATION_ENABLED) == 0x80
    assert cia402.drive_transition(DriveState.FAULT, 0x80, 0x00) is DriveState.SWITCH_ON_DISABLED
    assert cia402.drive_transition(DriveState.FAULT, 0x80, 0x80) is DriveState.FAULT
    assert cia402.drive_transition(DriveState.FAULT, 0x0F, 0x00) is DriveState.FAULT
    with pytest.raises(ValueError, match="cannot be commanded"):
        cia402.controlword_towards(DriveState.OPERATION_ENABLED, DriveState.FAULT)


@given(st.floats(min_value=-20.0, max_value=20.0, allow_nan=False))
def test_counts_round_trip_within_one_count(value: float) -> None:
    cpr = cia402.DEFAULT_COUNTS_PER_REV
    counts = cia402.rad_to_counts(value, cpr)
    assert abs(cia402.counts_to_rad(counts, cpr) - value) <= 0.5 * 2 * 3.141592653589793 / cpr + 1e-12


def test_counts_beyond_int32_are_refused() -> None:
    with pytest.raises(OverflowError):
        cia402.rad_to_counts(1e6, cia402.DEFAULT_COUNTS_PER_REV)


def test_frame_bits_of_hand_worked_frames() -> None:
    # id 0, no data: 19 zero bits (SOF .. DLC) and a zero CRC, 34 equal bits get a stuff bit after
    # every 5 (the stuff bit starting the next run): 6 stuff bits, + 13 unstuffed tail bits
    assert cia402.frame_bits(0x000, b"") == 34 + 6 + 13
    # id 0x555 with alternating data never has 5 equal bits in the header and data: at least 47 + 64
    assert cia402.frame_bits(0x555, bytes([0x55] * 8)) >= 47 + 64


@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_frame_bits_lie_between_the_unstuffed_and_worst_case_lengths(can_id: int, data: bytes) -> None:
    n = len(data)
    bits = cia402.frame_bits(can_id, data)
    assert 47 + 8 * n <= bits <= 47 + 8 * n + (34 + 8 * n - 1) // 4


def test_the_object_dictionary_maps_the_pdo_layout_both_ends_use() -> None:
    od = cia402.object_dictionary(5)
    for comm, mapping, cob_id, layout in ((cia402.RPDO1_COMM, cia402.RPDO1_MAP, 0x205, cia402.RPDO1),
                                          (cia402.TPDO1_COMM, cia402.TPDO1_MAP, 0x185, cia402.TPDO1),
                                          (cia402.TPDO2_COMM, cia402.TPDO2_MAP, 0x285, cia402.TPDO2)):
        assert od[comm][1].default == cob_id
        assert od[comm][5].default == (200 if comm == cia402.RPDO1_COMM else 0)  # the drive's target timeout
        entries = [od[mapping][sub].default for sub in range(1, od[mapping][0].default + 1)]
        assert entries == [index << 16 | bits for index, bits in layout]
        assert sum(bits for _i, bits in layout) <= 64
        assert all(len(od[index]) == bits for index, bits in layout)
