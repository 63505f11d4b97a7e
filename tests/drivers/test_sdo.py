"""The SDO client of :mod:`drivers.sdo` on a python-can ``virtual`` bus, against a server that
answers every request late by one: before each answer it repeats the one to the previous request,
as a node does when canopen retried a request whose first answer was only late."""

from __future__ import annotations

import itertools
import struct
from collections.abc import Iterator

import can
import canopen
import pytest

from drivers.sdo import RemoteNode
from protocol import cia402

NODE_ID = 3
_channels = itertools.count()
OBJECTS = {(0x1000, 0): 0x00020192, (0x607F, 0): 50_000, (0x1017, 0): 50}
NO_SUCH_OBJECT = 0x06020000


class EchoingServer(can.Listener):
    """Expedited SDO answers from ``OBJECTS``, each sent after a repeat of the previous answer."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.previous: bytes | None = None
        self.written: dict[tuple[int, int], int] = {}

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id != 0x600 + NODE_ID:
            return
        index, subindex = struct.unpack_from("<HB", msg.data, 1)
        head = bytes(msg.data[1:4])
        if msg.data[0] & 0xE0 == 0x40:  # initiate upload
            value = OBJECTS.get((index, subindex))
            answer = (struct.pack("<B3sL", 0x43, head, value) if value is not None
                      else struct.pack("<B3sL", 0x80, head, NO_SUCH_OBJECT))
        else:  # expedited download
            self.written[(index, subindex)] = struct.unpack_from("<L", msg.data, 4)[0]
            answer = struct.pack("<B3s4x", 0x60, head)
        for data in (self.previous, answer):
            if data is not None:
                self.bus.send(can.Message(arbitration_id=0x580 + NODE_ID, data=data, is_extended_id=False))
        self.previous = answer


@pytest.fixture
def network_and_server() -> Iterator[tuple[canopen.Network, EchoingServer]]:
    channel = f"test-sdo-{next(_channels)}"
    with can.Bus(interface="virtual", channel=channel) as server_bus:
        server = EchoingServer(server_bus)
        notifier = can.Notifier(server_bus, [server], timeout=0.05)
        network = canopen.Network()
        network.NOTIFIER_CYCLE = 0.05
        network.connect(interface="virtual", channel=channel)
        try:
            yield network, server
        finally:
            network.disconnect()
            notifier.stop()


def node_on(network: canopen.Network, node_class: type[canopen.RemoteNode]) -> canopen.RemoteNode:
    node = node_class(NODE_ID, cia402.object_dictionary(NODE_ID))
    node.sdo.RESPONSE_TIMEOUT = 0.5
    node.sdo.MAX_RETRIES = 1
    network.add_node(node)
    return node


def test_late_repeats_of_earlier_answers_are_dropped(network_and_server: tuple[canopen.Network, EchoingServer]) -> None:
    network, server = network_and_server
    node = node_on(network, RemoteNode)
    for _round in range(3):
        assert {key: node.sdo[key[0]].raw for key in OBJECTS} == OBJECTS
    node.sdo[0x1017].raw = 100  # its first answer is the repeat of the read of the same object
    assert server.written == {(0x1017, 0): 100}
    with pytest.raises(canopen.SdoAbortedError) as info:
        node.sdo.upload(0x2000, 0)
    assert info.value.code == NO_SUCH_OBJECT
    assert node.sdo.stale == 3 * len(OBJECTS) + 1  # every request but the first saw one


def test_canopens_own_client_takes_the_repeat_for_the_answer(
        network_and_server: tuple[canopen.Network, EchoingServer]) -> None:
    """The race the client exists for: without it the second read fails."""
    network, _server = network_and_server
    node = node_on(network, canopen.RemoteNode)
    assert node.sdo[0x1000].raw == OBJECTS[(0x1000, 0)]
    with pytest.raises(canopen.SdoCommunicationError, match="returned a value for 0x1000"):
        node.sdo[0x607F].raw  # noqa: B018 (the read is the test)
