"""Reading what the daemon sends to Foxglove, as a viewer does: JSON channels as JSON, Foxglove's
own schemas as protobuf decoded from the schema the channel carries (its FileDescriptorSet)."""

from __future__ import annotations

import json
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from google.protobuf.json_format import MessageToDict
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

_DECODERS: dict[str, Callable[[bytes], Any]] = {}


def decode(encoding: str, schema_name: str, schema_data: bytes, data: bytes) -> dict[str, Any]:
    """A message as a dict: JSON as it is, protobuf with its field names (bytes in base64)."""
    if encoding == "json":
        return json.loads(data)
    if schema_name not in _DECODERS:  # mcap_protobuf caches by schema id: one factory per schema
        schema = Schema(id=1, name=schema_name, encoding="protobuf", data=schema_data)
        decoder = DecoderFactory().decoder_for(encoding, schema)
        if decoder is None:
            raise ValueError(f"cannot decode {encoding} messages of {schema_name}")
        _DECODERS[schema_name] = decoder
    return MessageToDict(_DECODERS[schema_name](data), preserving_proto_field_name=True)


def read(path: Path) -> dict[str, list[tuple[str, dict[str, Any]]]]:
    """Topic -> (schema name, message) of every message in an MCAP file, in log-time order."""
    topics: dict[str, list[tuple[str, dict[str, Any]]]] = {}
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages(log_time_order=True):
            assert schema is not None
            topics.setdefault(channel.topic, []).append(
                (schema.name, decode(channel.message_encoding, schema.name, schema.data, message.data)))
    return topics


def stamp_ns(stamp: str) -> int:
    """A protobuf Timestamp as JSON (``2026-12-17T07:18:58.371936490Z``) in Unix ns."""
    whole, _, fraction = stamp.rstrip("Z").partition(".")
    seconds = datetime.fromisoformat(whole).replace(tzinfo=UTC).timestamp()
    return int(seconds) * 1_000_000_000 + int((fraction or "0").ljust(9, "0"))
