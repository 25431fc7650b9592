"""The recorder's core: every payload, byte-exact, into MCAP, with bounded crash loss.

Choices, and why:
- One channel per key (topic = the Zenoh key), message encoding `msgpack` (MCAP's registered
  well-known value) for every channel, valid or not: the file holds exactly the bytes that travelled.
- One schema record per message kind, named `morpheus.<kind>.v<version>`, with the *self-describing*
  schema encoding (the empty string) and no schema data: msgpack maps carry their own field names,
  and the definition of record is `shared/messages.py` (named in the file's metadata). Keys with no
  schema in `shared.keys.STREAMS` get schema id 0 ("no schema"), as the MCAP spec allows.
- log time = wall clock at receipt; publish time = the payload's `stamp_ns` when it decodes, else the
  Zenoh HLC timestamp, else the log time. Sequence numbers count per key from 1.
- Chunks are closed by this class, not by the mcap Writer: when the open chunk holds
  `chunk_bytes` or is `flush_interval_s` old (checked on every message and on `tick()`), it is
  compressed, written and the stream flushed (the header and metadata are flushed at once too). A SIGKILL therefore loses at most the open chunk:
  under `flush_interval_s` of messages (plus whatever was still queued in the process).
- Split: a new numbered file when the current one reaches `split_bytes` or `split_seconds`; each
  file is a complete MCAP with its own metadata record (part number included).
"""
from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from typing import IO, Callable

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from shared.keys import schema_for
from shared.messages import DecodeError, peek_kind_and_stamp

log = logging.getLogger("morpheus.recorder")

# opcode (1) + record length (8) + channel id (2) + sequence (4) + log time (8) + publish time (8)
MESSAGE_RECORD_OVERHEAD = 31
METADATA_NAME = "morpheus"  # the name of the metadata record every file carries


def schema_name(kind: str, version: int) -> str:
    return f"morpheus.{kind}.v{version}"


@dataclass
class WriterStats:
    messages: int = 0
    bytes: int = 0  # payload bytes
    invalid: int = 0  # payloads on a schema'd key that failed to decode (kept in the file anyway)
    unknown_key: int = 0  # payloads on keys with no schema (kept in the file anyway)
    chunks_flushed: int = 0
    files: int = 0
    invalid_by_key: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"messages": self.messages, "bytes": self.bytes, "invalid": self.invalid,
                "unknown_key": self.unknown_key, "chunks_flushed": self.chunks_flushed,
                "files": self.files, "invalid_by_key": dict(self.invalid_by_key)}


class McapRecorder:
    """Writes received payloads into one or more MCAP files.

    `open_part(index)` returns a fresh binary stream for part `index` (0, 1, ...); this class writes
    and finishes it, then hands it to `close_part` (when given: a file wants closing, a BytesIO a
    test reads back does not). Sequence numbers run on across parts, so a gap shows a loss even at
    a file boundary. Not thread-safe: one thread writes (the recorder service holds a lock).
    """

    def __init__(self, open_part: Callable[[int], IO[bytes]], *, metadata: dict[str, str],
                 chunk_bytes: int = 256 * 1024, flush_interval_s: float = 0.5,
                 split_bytes: int = 0, split_seconds: float = 0.0, fsync: bool = False,
                 close_part: Callable[[IO[bytes]], None] | None = None,
                 clock_ns: Callable[[], int] = time.monotonic_ns):
        if chunk_bytes <= 0 or flush_interval_s <= 0:
            raise ValueError("chunk_bytes and flush_interval_s must be positive")
        self._open_part, self._close_part = open_part, close_part
        self.metadata = {str(k): str(v) for k, v in metadata.items()}
        self.chunk_bytes, self.flush_interval_ns = chunk_bytes, int(flush_interval_s * 1e9)
        self.split_bytes, self.split_ns = split_bytes, int(split_seconds * 1e9)
        self.fsync, self._clock = fsync, clock_ns
        self.stats = WriterStats()
        self._part = -1
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._finished = False
        self._seq: dict[str, int] = {}  # per key, across parts
        self._open_next()

    # -- parts -------------------------------------------------------------------------------
    def _open_next(self) -> None:
        self._part += 1
        self._stream = self._open_part(self._part)
        # chunk_size is effectively infinite: this class decides when a chunk closes.
        self._writer = Writer(self._stream, chunk_size=1 << 62, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="morpheus-recorder")
        self._writer.add_metadata(METADATA_NAME, {**self.metadata, "part": str(self._part)})
        self._stream.flush()  # the header and metadata reach the file before any message does
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._chunk_bytes = 0
        self._chunk_opened_ns: int | None = None
        self._part_first_log_ns: int | None = None
        self._roll_pending = False
        self.stats.files += 1

    def _finish_part(self) -> None:
        self._writer.finish()  # closes the open chunk, writes summary and footer, flushes
        self._stream.flush()
        self._sync()
        if self._close_part is not None:
            self._close_part(self._stream)

    def _sync(self) -> None:
        if self.fsync and hasattr(self._stream, "fileno"):
            os.fsync(self._stream.fileno())

    def _channel(self, key: str) -> int:
        cid = self._channels.get(key)
        if cid is not None:
            return cid
        schema = schema_for(key)
        schema_id, meta = 0, {}
        if schema is not None:
            name = schema_name(schema.KIND, schema.VERSION)
            schema_id = self._schemas.get(name, 0)
            if not schema_id:
                schema_id = self._writer.register_schema(name, SchemaEncoding.SelfDescribing, b"")
                self._schemas[name] = schema_id
            meta = {"kind": schema.KIND, "schema_class": f"shared.messages.{schema.__name__}",
                    "version": str(schema.VERSION)}
        cid = self._writer.register_channel(key, MessageEncoding.MessagePack, schema_id, meta)
        self._channels[key] = cid
        return cid

    # -- writing -----------------------------------------------------------------------------
    def write(self, key: str, payload: bytes, log_time_ns: int,
              zenoh_time_ns: int | None = None) -> bool:
        """Record one payload; returns whether it decoded against its key's schema."""
        if self._finished:
            raise RuntimeError("the recorder is finished; make a new one to record again")
        schema = schema_for(key)
        valid, stamp = True, None
        if schema is None:
            self.stats.unknown_key += 1
            valid = False
            _, stamp = peek_kind_and_stamp(payload)
        else:
            try:
                stamp = schema.decode(payload).stamp_ns
            except DecodeError:
                valid = False
                self.stats.invalid += 1
                self.stats.invalid_by_key[key] = self.stats.invalid_by_key.get(key, 0) + 1
                _, stamp = peek_kind_and_stamp(payload)
        publish_ns = stamp if stamp is not None else (
            zenoh_time_ns if zenoh_time_ns is not None else log_time_ns)

        if self._roll_pending or (self._part_first_log_ns is not None and self.split_ns and
                                  log_time_ns - self._part_first_log_ns >= self.split_ns):
            self._roll()
        cid = self._channel(key)
        seq = self._seq[key] = self._seq.get(key, 0) + 1
        self._writer.add_message(cid, log_time_ns, payload, publish_ns, seq)
        if self._part_first_log_ns is None:
            self._part_first_log_ns = log_time_ns
        if self._chunk_opened_ns is None:
            self._chunk_opened_ns = self._clock()
        self._chunk_bytes += len(payload) + MESSAGE_RECORD_OVERHEAD
        self.stats.messages += 1
        self.stats.bytes += len(payload)
        if self._chunk_bytes >= self.chunk_bytes:
            self.flush()
        else:
            self.tick()
        return valid

    def tick(self) -> None:
        """Close the open chunk if it is `flush_interval_s` old. Call it often (every ~0.1 s)."""
        if self._chunk_opened_ns is not None and \
                self._clock() - self._chunk_opened_ns >= self.flush_interval_ns:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and push it to the stream (then split if the file is full)."""
        if self._finished or self._chunk_opened_ns is None:
            return
        self._writer.flush()
        self._sync()
        self._chunk_bytes, self._chunk_opened_ns = 0, None
        self.stats.chunks_flushed += 1
        # Rolled at the next message, so that a full file is never followed by an empty one.
        if self.split_bytes and self._stream.tell() >= self.split_bytes:
            self._roll_pending = True

    def _roll(self) -> None:
        self._finish_part()
        self._open_next()

    @property
    def part(self) -> int:
        return self._part

    def finish(self) -> None:
        """Finish the current file (summary, index, footer). Idempotent."""
        if self._finished:
            return
        self._finished = True
        self._finish_part()
