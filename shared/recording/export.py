"""Recordings for people and for Foxglove Studio: JSON Lines, and MCAP with `json` encoding.

Each msgpack payload is decoded against its key's schema. Arrays become nested lists when they
have at most `max_array` elements, else a summary {dtype, shape, min, max, mean}; bytes (JPEG
frames) become base64 strings. A payload that fails its schema is exported as
{"invalid": true, "error": ..., "raw_b64": ...}: in JSON Lines on its own topic, in the JSON MCAP
on a sibling channel `<topic>/_invalid`, so each channel's JSON Schema stays exact.
"""
from __future__ import annotations

import base64
import dataclasses
import json
import typing
from typing import IO, Any, Iterable

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from shared.keys import schema_for
from shared.messages import DecodeError, Message
from shared.recording.reader import RecordedMessage

DEFAULT_MAX_ARRAY = 4096  # 468x3 landmarks (1,404) export in full; 10 s of PCM is summarised
INVALID_SCHEMA = {
    "type": "object", "title": "morpheus.invalid_payload",
    "properties": {"invalid": {"type": "boolean"}, "error": {"type": "string"},
                   "raw_b64": {"type": "string", "contentEncoding": "base64"}},
}
_ARRAY_SCHEMA = {"oneOf": [
    {"type": "array", "description": "the array as nested lists"},
    {"type": "object", "description": "summary of a large array",
     "properties": {"dtype": {"type": "string"}, "shape": {"type": "array"},
                    "min": {"type": "number"}, "max": {"type": "number"},
                    "mean": {"type": "number"}}}]}
_SCALARS = {str: {"type": "string"}, int: {"type": "integer"}, float: {"type": "number"},
            bool: {"type": "boolean"}, bytes: {"type": "string", "contentEncoding": "base64"}}


def json_schema(schema: type[Message]) -> dict:
    """A JSON Schema (draft 2020-12) of what `to_json` makes of one message kind."""
    hints = typing.get_type_hints(schema)
    props = {"v": {"type": "integer"}, "kind": {"const": schema.KIND}}
    for f in dataclasses.fields(schema):
        t = hints[f.name]
        props[f.name] = dict(_ARRAY_SCHEMA) if t is np.ndarray else dict(_SCALARS[t])
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": f"morpheus.{schema.KIND}.v{schema.VERSION}", "type": "object",
            "properties": props, "required": list(props)}


def _plain(value: Any, max_array: int) -> Any:
    if isinstance(value, np.ndarray):
        if value.size <= max_array:
            return value.tolist()
        flat = value.astype(np.float64).ravel()
        return {"dtype": value.dtype.str, "shape": list(value.shape), "min": float(flat.min()),
                "max": float(flat.max()), "mean": float(flat.mean())}
    if isinstance(value, (bytes, bytearray)):
        return base64.b64encode(value).decode("ascii")
    if isinstance(value, np.generic):
        return value.item()
    return value


def to_json(topic: str, payload: bytes, max_array: int = DEFAULT_MAX_ARRAY) -> tuple[dict, bool]:
    """(JSON-ready dict, valid) for one recorded payload."""
    schema = schema_for(topic)
    if schema is None:
        return ({"invalid": True, "error": f"no schema for key {topic}",
                 "raw_b64": base64.b64encode(payload).decode("ascii")}, False)
    try:
        msg = schema.decode(payload)
    except DecodeError as e:
        return ({"invalid": True, "error": str(e),
                 "raw_b64": base64.b64encode(payload).decode("ascii")}, False)
    out = {"v": schema.VERSION, "kind": schema.KIND}
    for f in dataclasses.fields(msg):
        out[f.name] = _plain(getattr(msg, f.name), max_array)
    return out, True


def export_jsonl(messages: Iterable[RecordedMessage], out: IO[str],
                 max_array: int = DEFAULT_MAX_ARRAY) -> dict:
    """One JSON object per line: topic, times, sequence, valid, message."""
    n = bad = 0
    for m in messages:
        body, valid = to_json(m.topic, m.data, max_array)
        out.write(json.dumps({"topic": m.topic, "log_time_ns": m.log_time_ns,
                              "publish_time_ns": m.publish_time_ns, "sequence": m.sequence,
                              "valid": valid, "message": body}, allow_nan=False) + "\n")
        n, bad = n + 1, bad + (not valid)
    return {"messages": n, "invalid": bad}


def export_json_mcap(messages: Iterable[RecordedMessage], out: IO[bytes],
                     metadata: dict[str, dict[str, str]] | None = None,
                     max_array: int = DEFAULT_MAX_ARRAY) -> dict:
    """The same channels with `json` message encoding and JSON Schemas (Foxglove Studio opens it)."""
    writer = Writer(out, compression=CompressionType.ZSTD)
    writer.start(profile="", library="morpheus-export")
    for name, data in (metadata or {}).items():
        writer.add_metadata(name, data)
    schemas: dict[str, int] = {}
    channels: dict[str, int] = {}
    n = bad = 0

    def channel(topic: str, schema_title: str, schema_doc: dict) -> int:
        if topic not in channels:
            if schema_title not in schemas:
                schemas[schema_title] = writer.register_schema(
                    schema_title, SchemaEncoding.JSONSchema, json.dumps(schema_doc).encode())
            channels[topic] = writer.register_channel(topic, MessageEncoding.JSON,
                                                      schemas[schema_title])
        return channels[topic]

    seq: dict[int, int] = {}
    for m in messages:
        body, valid = to_json(m.topic, m.data, max_array)
        if valid:
            doc = json_schema(schema_for(m.topic))
            cid = channel(m.topic, doc["title"], doc)
        else:
            cid = channel(m.topic + "/_invalid", INVALID_SCHEMA["title"], INVALID_SCHEMA)
        seq[cid] = seq.get(cid, 0) + 1
        writer.add_message(cid, m.log_time_ns, json.dumps(body, allow_nan=False).encode(),
                           m.publish_time_ns, seq[cid])
        n, bad = n + 1, bad + (not valid)
    writer.finish()
    return {"messages": n, "invalid": bad}
