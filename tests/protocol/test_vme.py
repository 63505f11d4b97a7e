"""The VME serial protocol: CRC against its published check value, framing that resynchronises,
no corrupted frame accepted, and the byte budget of a cycle against the encoder's own output."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocol import vme


def test_crc_is_ccitt_false_with_its_published_check_value() -> None:
    assert vme.crc16(b"123456789") == 0x29B1


def test_messages_survive_the_wire_within_their_quantisation() -> None:
    rng = np.random.default_rng(1)
    Q = rng.uniform(-50, 300, size=(20, 2))
    packet = vme.decode_frame(vme.encode_frame(vme.Search(Q), 7)[:-1])
    assert packet.type is vme.MsgType.SEARCH and packet.seq == 7
    assert_allclose(vme.Search.parse(packet.body, 20).control_points, Q, atol=0.5 / vme.POINT_SCALE)

    offsets = np.array([0.3, np.nan, -10.4, 10.5, np.nan])
    chunk = vme.EdgeChunk(40, 0.0123, offsets, np.array([0.5, 0.0, 1.0, 0.2, 0.0]))
    back = vme.EdgeChunk.parse(vme.decode_frame(vme.encode_frame(chunk, 1)[:-1]).body)
    assert back.first == 40 and back.age == pytest.approx(0.0123, abs=vme.AGE_UNIT / 2)
    assert_allclose(back.offsets, offsets, atol=0.5 / vme.OFFSET_SCALE)  # NaN where NaN
    assert_allclose(back.confidence, [0.5, 0.0, 1.0, 0.2, 0.0], atol=0.5 / 255)

    q = rng.uniform(-6, 6, 6)
    state = vme.State.parse(vme.decode_frame(vme.encode_frame(vme.State(0.001, q, q / 10), 3)[:-1]).body, 6)
    assert_allclose(state.position, q, atol=1e-6)
    assert_allclose(state.velocity, q / 10, atol=1e-3)


def test_control_points_beyond_the_encodable_range_are_refused() -> None:
    with pytest.raises(vme.MessageError):
        vme.encode_frame(vme.Search(np.full((20, 2), 600.0)), 1)


def test_the_stream_resynchronises_after_garbage_and_a_corrupt_frame_is_refused() -> None:
    good = [vme.encode_frame(vme.Empty(vme.MsgType.STATE_REQUEST), s) for s in (1, 2, 3, 4, 5)]
    bad = bytearray(good[1])
    bad[3] ^= 0x10
    # garbage spoils the frame it runs into; the delimiter after it puts the receiver back in step
    stream = b"\x17\x99garbage" + good[0] + bytes(bad) + good[2] + b"\xff\xfe" + good[3] + good[4]
    deframer = vme.Deframer()
    accepted, refused = [], []
    for i in range(0, len(stream), 5):  # arbitrary read boundaries
        for chunk in deframer.feed(stream[i:i + 5]):
            try:
                accepted.append(vme.decode_frame(chunk).seq)
            except vme.ProtocolError as err:
                refused.append(err)
    assert accepted == [3, 5]
    assert any(isinstance(e, vme.CrcError) for e in refused)


def test_no_single_or_double_bit_error_of_a_search_frame_is_accepted() -> None:
    """Every flip of one or two bits is refused, unless what decodes is the frame as sent (a flipped
    delimiter can leave the content intact: then the next frame pays)."""
    frame = vme.encode_frame(vme.Search(np.random.default_rng(2).uniform(0, 255, (20, 2))), 9)
    sent = vme.decode_frame(frame[:-1])
    rng = np.random.default_rng(3)
    flips = [(b,) for b in range(8 * len(frame))] + [tuple(rng.choice(8 * len(frame), 2, replace=False))
                                                       for _ in range(3000)]
    for bits in flips:
        corrupt = bytearray(frame)
        for b in bits:
            corrupt[b // 8] ^= 1 << (b % 8)
        for chunk in vme.Deframer().feed(bytes(corrupt) + b"\x00"):
            try:
                assert vme.decode_frame(chunk) == sent, bits
            except vme.ProtocolError:
                pass


def test_cycle_bytes_are_the_encoded_frames_sizes() -> None:
    n, k, c, j = 20, 40, 20, 6
    got = vme.cycle_bytes(n, k, c, j)
    edges = [vme.EdgeChunk(f, 0.0, np.ones(c), np.ones(c)) for f in range(0, k, c)]
    assert got == {
        "grabber_to_host": sum(len(vme.encode_frame(e, 1)) for e in edges),
        "host_to_grabber": len(vme.encode_frame(vme.Search(np.ones((n, 2))), 1)),
        "arm_to_host": len(vme.encode_frame(vme.State(0.0, np.ones(j), np.ones(j)), 1)),
        "host_to_arm": len(vme.encode_frame(vme.Empty(vme.MsgType.STATE_REQUEST), 1))
        + len(vme.encode_frame(vme.Velocity(np.ones(j)), 1)),
    }
    assert sum(got.values()) == 304  # the table of the module docstring


def test_malformed_bodies_with_a_good_crc_are_message_errors() -> None:
    with pytest.raises(vme.MessageError):
        vme.decode_frame(vme.cobs.encode(b"\x7e\x01" + vme.crc16(b"\x02\x00\x7e\x01").to_bytes(2, "big")))
    with pytest.raises(vme.MessageError):
        vme.State.parse(b"\x00" * 5, 6)
    with pytest.raises(vme.MessageError):
        vme.Configure.parse(vme.Configure(20, 40, 0, 8.0, 40.0, vme.Polarity.ANY, 20).body())


# random bytes into every decoder: tests/fuzz (the serial target)
