"""canopen's remote node and SDO client, without one race of its retries.

canopen retries an SDO request whose answer is late (``MAX_RETRIES`` attempts). When the first
attempt's answer was only late, not lost, the node answers twice, and the second answer can arrive
after the next request was sent: canopen takes it for that request's answer and fails with "Node
returned a value for 0x1000:00 instead". A loaded host (six drives configured in parallel threads
on two cores) makes that happen on a healthy bus. Every answer to an initiate request names the
object it is about and the kind of request it answers, so :class:`SdoClient` drops the ones that
answer another request, and waits on for the answer to the request in flight within the same
timeout. (A late repeat of the same request's answer is indistinguishable from it, and harmless:
the same read, or the same write acknowledged.)
"""

from __future__ import annotations

import logging
import queue
import struct
import time

import canopen
from canopen.sdo.constants import REQUEST_DOWNLOAD, REQUEST_UPLOAD, RESPONSE_ABORTED, RESPONSE_DOWNLOAD, RESPONSE_UPLOAD

log = logging.getLogger(__name__)

_COMMAND_SPECIFIER = 0xE0  # bits 5 to 7 of an SDO frame's first byte
_OBJECT = slice(1, 4)  # index (little endian) and subindex, in initiate requests and their answers
_ANSWER = {REQUEST_UPLOAD: RESPONSE_UPLOAD, REQUEST_DOWNLOAD: RESPONSE_DOWNLOAD}


class SdoClient(canopen.sdo.SdoClient):
    """An SDO client that ignores answers to another request than the initiate request in flight."""

    def __init__(self, rx_cobid: int, tx_cobid: int, od: canopen.ObjectDictionary) -> None:
        super().__init__(rx_cobid, tx_cobid, od)
        self._expected: tuple[int, bytes] | None = None  # the answer's command specifier and object
        self.stale = 0  # answers dropped

    def request_response(self, sdo_request: bytes | bytearray) -> bytearray:
        answer = _ANSWER.get(sdo_request[0] & _COMMAND_SPECIFIER)
        self._expected = None if answer is None else (answer, bytes(sdo_request[_OBJECT]))
        return super().request_response(sdo_request)

    def _answers_the_request(self, response: bytearray) -> bool:
        if self._expected is None:
            return True  # a segment's answer names no object
        command, obj = self._expected
        return response[0] & _COMMAND_SPECIFIER in (command, RESPONSE_ABORTED) and bytes(response[_OBJECT]) == obj

    def read_response(self) -> bytearray:
        deadline = time.monotonic() + self.RESPONSE_TIMEOUT
        while True:
            try:
                response = self.responses.get(block=True, timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise canopen.SdoCommunicationError("No SDO response received") from None
            if self._answers_the_request(response):
                break
            self.stale += 1
            log.debug("SDO 0x%03X: dropped a late answer to another request: %s", self.tx_cobid, bytes(response).hex())
        if response[0] == RESPONSE_ABORTED:
            (abort_code,) = struct.unpack_from("<L", response, 4)
            raise canopen.SdoAbortedError(abort_code)
        return response


class RemoteNode(canopen.RemoteNode):
    """canopen's remote node, with :class:`SdoClient` on its SDO channels."""

    def add_sdo(self, rx_cobid: int, tx_cobid: int) -> SdoClient:
        client = SdoClient(rx_cobid, tx_cobid, self.object_dictionary)
        self.sdo_channels.append(client)
        if self.has_network():
            self.network.subscribe(client.tx_cobid, client.on_response)
        return client
