"""Reading recordings: finished files through the summary, crashed ones by streaming what is there.

A file whose recorder was killed has no summary or footer; the seeking reader refuses it, so
`open_messages` falls back to a stream reader that takes every complete chunk and stops at the torn
tail (the chunk that was still open when the process died).
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

MAGIC = b"\x89MCAP0\r\n"


class RecordingError(ValueError):
    pass


class RecordedMessage(NamedTuple):
    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes
    schema_name: str  # "" for channels without a schema
    message_encoding: str


def is_finished(path: str | Path) -> bool:
    """True when the file ends with the MCAP magic (its writer called finish())."""
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() < 2 * len(MAGIC):
            return False
        f.seek(-len(MAGIC), os.SEEK_END)
        return f.read(len(MAGIC)) == MAGIC


def _check(path: str | Path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no recording at {path}; record one with `morpheus record`")
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise RecordingError(f"{path} is not an MCAP file (no MCAP magic at its start)")
    return path


def _matches(topic: str, filters: tuple | None) -> bool:
    return filters is None or any(f.intersects(topic) for f in filters)


def _key_filters(topics: Iterable[str] | None):
    if not topics:
        return None
    import zenoh

    try:
        return tuple(zenoh.KeyExpr(t) for t in topics)
    except Exception as e:  # zenoh raises ZError for a malformed key expression
        raise RecordingError(f"bad topic filter in {list(topics)}: {e}; use Zenoh key "
                             "expressions such as morpheus/*/face/**") from e


class _Recovered:
    """Everything a stream read found before the torn tail."""

    def __init__(self):
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: list[Metadata] = []
        self.messages: list[Message] = []
        self.chunks = 0
        self.truncated = False
        self.error = ""


def recover(path: str | Path) -> _Recovered:
    """Stream-read a file record by record, keeping all that precedes damage or a torn end."""
    import zstandard

    out = _Recovered()
    with open(_check(path), "rb") as f:
        reader = StreamReader(f, emit_chunks=True)
        records = reader.records
        while True:
            try:
                record = next(records)
                if isinstance(record, Chunk):
                    inner = breakup_chunk(record, validate_crc=True)
                    out.chunks += 1
                else:
                    inner = [record]
            except StopIteration:
                break
            except EndOfFile:
                out.truncated, out.error = True, "file ends without a footer (recorder killed?)"
                break
            except (McapError, struct.error, EOFError, zstandard.ZstdError, ValueError) as e:
                out.truncated, out.error = True, f"{type(e).__name__}: {e}"
                break
            for r in inner:
                if isinstance(r, Schema):
                    out.schemas[r.id] = r
                elif isinstance(r, Channel):
                    out.channels[r.id] = r
                elif isinstance(r, Message):
                    out.messages.append(r)
                elif isinstance(r, Metadata):
                    out.metadata.append(r)
    return out


def _schema_name(schemas: dict, channel: Channel) -> str:
    s = schemas.get(channel.schema_id)
    return s.name if s is not None else ""


def _iter_one(path: Path, filters) -> Iterator[RecordedMessage]:
    if is_finished(path):
        with open(path, "rb") as f:
            reader = SeekingReader(f)
            for schema, channel, m in reader.iter_messages(log_time_order=True):
                if _matches(channel.topic, filters):
                    yield RecordedMessage(channel.topic, m.log_time, m.publish_time, m.sequence,
                                          bytes(m.data), schema.name if schema else "",
                                          channel.message_encoding)
        return
    rec = recover(path)
    for m in sorted(rec.messages, key=lambda m: m.log_time):  # stable: file order on ties
        ch = rec.channels[m.channel_id]
        if _matches(ch.topic, filters):
            yield RecordedMessage(ch.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data),
                                  _schema_name(rec.schemas, ch), ch.message_encoding)


def open_messages(paths: str | Path | Iterable[str | Path],
                  topics: Iterable[str] | None = None) -> Iterator[RecordedMessage]:
    """Messages of one file or of consecutive split parts, in log-time order, optionally only the
    topics matching any of the Zenoh key expressions `topics`."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = [_check(p) for p in paths]
    filters = _key_filters(topics)
    for p in paths:
        yield from _iter_one(p, filters)


def topics(paths: str | Path | Iterable[str | Path],
           filters: Iterable[str] | None = None) -> list[str]:
    """The topics that have messages, from the summary of finished files (no full read)."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    exprs = _key_filters(filters)
    found: set[str] = set()
    for p in map(_check, paths):
        summary = None
        if is_finished(p):
            with open(p, "rb") as f:
                summary = SeekingReader(f).get_summary()
        if summary is not None and summary.statistics is not None:
            counts = summary.statistics.channel_message_counts
            found |= {c.topic for cid, c in summary.channels.items() if counts.get(cid)}
        else:
            rec = recover(p)
            found |= {rec.channels[m.channel_id].topic for m in rec.messages}
    return sorted(t for t in found if _matches(t, exprs))


def metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The metadata records of one file (name -> key/value map)."""
    path = _check(path)
    if is_finished(path):
        with open(path, "rb") as f:
            return {md.name: dict(md.metadata) for md in SeekingReader(f).iter_metadata()}
    return {md.name: dict(md.metadata) for md in recover(path).metadata}


@dataclass
class ChannelInfo:
    topic: str
    schema: str
    message_encoding: str
    count: int
    first_ns: int
    last_ns: int

    @property
    def rate_hz(self) -> float:
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


def info(path: str | Path) -> dict:
    """Channels, counts, rates, duration, metadata and size of one file (finished or not)."""
    path = _check(path)
    finished = is_finished(path)
    channels: dict[str, ChannelInfo] = {}
    metadata: dict[str, dict[str, str]] = {}
    chunks, truncated, error = 0, False, ""

    def add(topic, schema, enc, t):
        c = channels.get(topic)
        if c is None:
            channels[topic] = ChannelInfo(topic, schema, enc, 1, t, t)
        else:
            c.count, c.first_ns, c.last_ns = c.count + 1, min(c.first_ns, t), max(c.last_ns, t)

    if finished:
        with open(path, "rb") as f:
            reader = SeekingReader(f)
            summary = reader.get_summary()
            chunks = len(summary.chunk_indexes) if summary else 0
            for md in reader.iter_metadata():
                metadata[md.name] = dict(md.metadata)
            # Per-channel first/last times need the messages (the summary has only counts).
            for schema, channel, m in reader.iter_messages(log_time_order=False):
                add(channel.topic, schema.name if schema else "", channel.message_encoding,
                    m.log_time)
    else:
        rec = recover(path)
        chunks, truncated, error = rec.chunks, rec.truncated, rec.error
        for md in rec.metadata:
            metadata[md.name] = dict(md.metadata)
        for m in rec.messages:
            ch = rec.channels[m.channel_id]
            add(ch.topic, _schema_name(rec.schemas, ch), ch.message_encoding, m.log_time)
    total = sum(c.count for c in channels.values())
    start = min((c.first_ns for c in channels.values()), default=0)
    end = max((c.last_ns for c in channels.values()), default=0)
    return {
        "path": str(path), "size_bytes": path.stat().st_size, "finished": finished,
        "truncated_tail": truncated, "recovery_stopped_at": error, "chunks": chunks,
        "messages": total, "start_ns": start, "end_ns": end,
        "duration_s": (end - start) / 1e9 if total else 0.0,
        "metadata": metadata,
        "channels": [{"topic": c.topic, "schema": c.schema, "encoding": c.message_encoding,
                      "count": c.count, "rate_hz": round(c.rate_hz, 3),
                      "first_ns": c.first_ns, "last_ns": c.last_ns}
                     for c in sorted(channels.values(), key=lambda c: c.topic)],
    }
