"""What each bus key becomes in a recording: the MCAP topic and schema of its channel and how its payload
is stored. The topic is the key with a leading slash (`/agent/step`).

JSON keys are stored as the payload bytes exactly as they came off the wire (malformed ones too: the
recording keeps what was sent). Images are wrapped as `foxglove.CompressedImage` JSON, with the JPEG in
base64, so that Foxglove's Image panel shows them; `unwrap_payload` gives the JPEG back for replay.
"""

from __future__ import annotations

import base64
import functools
import json
from dataclasses import dataclass

import msgspec

from rig import messages

JSON_SCHEMA = "jsonschema"
IMAGE_SCHEMA_NAME = "foxglove.CompressedImage"
# The fields of Foxglove's CompressedImage that Foxglove reads from JSON (bytes as base64).
IMAGE_SCHEMA = {
    "title": IMAGE_SCHEMA_NAME,
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}


@dataclass(frozen=True)
class ChannelSpec:
    """The MCAP schema (name, encoding, bytes) and message encoding of one key's channel."""

    schema_name: str
    schema_encoding: str  # "jsonschema", or "" for a key the rig has no schema for
    schema_data: bytes
    message_encoding: str  # "json", or "" (raw bytes) for unknown keys


def topic_of(key: str) -> str:
    """The MCAP / Foxglove topic of a bus key: `agent/step` -> `/agent/step`. Foxglove's message paths
    (`/agent/step.x`) start with a slash, as ROS topics do."""
    return "/" + key


def key_of(topic: str) -> str:
    return topic[1:] if topic.startswith("/") else topic


def is_image(key: str) -> bool:
    return key in messages.IMAGE_KEYS


@functools.cache
def channel_spec(key: str) -> ChannelSpec:
    if is_image(key):
        return ChannelSpec(IMAGE_SCHEMA_NAME, JSON_SCHEMA, json.dumps(IMAGE_SCHEMA).encode(), "json")
    try:
        kind = messages.kind_for_key(key)
    except KeyError:  # not one of the rig's keys: kept as bytes, schemaless
        return ChannelSpec("", "", b"", "")
    return ChannelSpec(messages.schema_of(kind), JSON_SCHEMA, json.dumps(object_schema(kind)).encode(), "json")


def object_schema(kind: type[messages.Message]) -> dict:
    """The key's JSON Schema with the message object at the top (msgspec puts a `$ref` there; Foxglove
    wants `type: object`); nested structs stay in `$defs`."""
    schema = msgspec.json.schema(kind)
    defs = schema.get("$defs", {})
    top = dict(defs[schema["$ref"].rsplit("/", 1)[-1]]) if "$ref" in schema else dict(schema)
    if defs:
        top["$defs"] = defs
    return top


def wrap_payload(key: str, payload: bytes, publish_time_ns: int) -> bytes:
    """The bytes stored for `payload` on `key`."""
    if not is_image(key):
        return payload
    sec, nsec = divmod(publish_time_ns, 1_000_000_000)
    return json.dumps(
        {
            "timestamp": {"sec": sec, "nsec": nsec},
            "frame_id": "camera",
            "format": "jpeg",
            "data": base64.b64encode(payload).decode(),
        }
    ).encode()


def unwrap_payload(key: str, stored: bytes) -> bytes:
    """The wire payload again (the JPEG for images)."""
    if not is_image(key):
        return stored
    return base64.b64decode(json.loads(stored)["data"])
