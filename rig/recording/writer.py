"""One MCAP file of one session: a channel per key, chunks closed on time so a crash loses little.

`mcap.Writer` closes a chunk when it grows past `chunk_size`; a quiet bus would keep a small chunk open
for minutes, so `RecordingWriter.flush_due()` also closes it every `chunk_seconds`, writes it out and
fsyncs. A `kill -9` therefore loses at most the open chunk; what is before it is complete on disk and
readable (`rig.recording.reader` reads a file without its summary section). `close()` writes the summary
and footer, so a cleanly stopped file is also indexed for seeking.
"""

from __future__ import annotations

import logging
import os
import re
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from rig.config import DEFAULTS
from rig.recording.channels import channel_spec, topic_of, wrap_payload

log = logging.getLogger(__name__)

PART_NAME = "recording-{:03d}.mcap"
PART_PATTERN = re.compile(r"^recording-(\d{3,})\.mcap$")
PROFILE = "earl"
COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
MAGIC = b"\x89MCAP0\r\n"  # an MCAP file starts and ends with it
CHUNK_BYTES = 4 * 1024 * 1024  # a size bound too, for bursts; time closes most chunks


def part_paths(session_dir: str | os.PathLike) -> list[Path]:
    """The recording parts of a session directory, in the order they were written."""
    found = []
    for path in Path(session_dir).glob("recording-*.mcap"):
        match = PART_PATTERN.match(path.name)
        if match:
            found.append((int(match.group(1)), path))
    return [path for _, path in sorted(found)]


def ends_complete(path: str | os.PathLike) -> bool:
    """Whether a part ends with MCAP's closing magic (it was finished, not cut by a kill)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < len(MAGIC):
                return False
            f.seek(-len(MAGIC), os.SEEK_END)
            return f.read() == MAGIC
    except OSError:
        return False


def next_part_path(session_dir: str | os.PathLike) -> tuple[int, Path]:
    """A new part after every existing one: a restarted recorder never appends to or replaces a file."""
    parts = part_paths(session_dir)
    number = int(PART_PATTERN.match(parts[-1].name).group(1)) + 1 if parts else 0
    return number, Path(session_dir) / PART_NAME.format(number)


class RecordingWriter:
    """Writes bus messages into one new MCAP file; `close()` finishes it."""

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        metadata: dict[str, str],
        chunk_seconds: float = DEFAULTS.recorder.chunk_seconds,
        compression: str = DEFAULTS.recorder.compression,
    ) -> None:
        self.path = Path(path)
        self.chunk_seconds = chunk_seconds
        self.messages = 0
        self._file = open(self.path, "xb")  # never overwrite a recording
        self._mcap = Writer(self._file, chunk_size=CHUNK_BYTES, compression=COMPRESSION[compression])
        self._mcap.start(profile=PROFILE, library="earl-recorder")
        self._mcap.add_metadata("earl", metadata)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._last_log_ns = 0
        self._unflushed = 0
        self._last_flush = time.monotonic()
        self.closed = False

    @property
    def channel_count(self) -> int:
        return len(self._channels)

    def has_channel(self, key: str) -> bool:
        return key in self._channels

    def _channel(self, key: str) -> int:
        channel = self._channels.get(key)
        if channel is None:
            spec = channel_spec(key)
            schema = 0  # schemaless
            if spec.schema_name:
                schema = self._schemas.get(spec.schema_name)
                if schema is None:
                    schema = self._schemas[spec.schema_name] = self._mcap.register_schema(
                        spec.schema_name, spec.schema_encoding, spec.schema_data
                    )
            channel = self._channels[key] = self._mcap.register_channel(topic_of(key), spec.message_encoding, schema)
        return channel

    def write(self, key: str, payload: bytes, *, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Add one message. Log times are kept non-decreasing (a wall clock stepped back by NTP would
        otherwise break the file's time order): a message never appears to arrive before an earlier one."""
        log_time_ns = max(log_time_ns, self._last_log_ns)
        self._last_log_ns = log_time_ns
        publish_time_ns = log_time_ns if publish_time_ns is None else publish_time_ns
        sequence = self._sequence.get(key, 0)
        self._sequence[key] = sequence + 1
        self._mcap.add_message(
            self._channel(key),
            log_time=log_time_ns,
            publish_time=publish_time_ns,
            data=wrap_payload(key, payload, publish_time_ns),
            sequence=sequence,
        )
        self.messages += 1
        self._unflushed += 1

    def flush_due(self) -> float:
        """Close the open chunk if it is `chunk_seconds` old; returns seconds until the next one is due."""
        left = self._last_flush + self.chunk_seconds - time.monotonic()
        if left > 0:
            return left
        self.flush()
        return self.chunk_seconds

    def flush(self) -> None:
        """Write the open chunk and force it to disk."""
        if self._unflushed:
            self._mcap.flush()
            os.fsync(self._file.fileno())
            self._unflushed = 0
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self._mcap.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()
        log.info("closed %s (%d messages)", self.path, self.messages)
