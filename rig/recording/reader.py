"""Reading recordings back: one session's parts in order, each read front to back.

Reading is sequential (`mcap.stream_reader.StreamReader`), not by the summary index, so that a part whose
recorder was killed (no summary, maybe half a chunk at the end) reads up to its last complete chunk; the
cut is logged, not raised. Each message comes back with its wire payload (`camera/preview` as JPEG bytes).
"""

from __future__ import annotations

import collections
import logging
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import zstandard
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from rig.recording.channels import key_of, unwrap_payload
from rig.recording.writer import part_paths

log = logging.getLogger(__name__)
# what the mcap reader raises on a file cut short (inside a record, a chunk or its compressed data)
TRUNCATED = (McapError, EOFError, ValueError, struct.error, zstandard.ZstdError)
_TOLD: set[Path] = set()  # torn parts already logged
# Messages per key of the earlier parts that a refill is compared with: more than any cache holds (the
# agent's step cache is 20,000 by default); about 100 bytes each.
REMEMBERED = 100_000


class RecordingError(ValueError):
    """A path that is not a recording, or a session without one."""


@dataclass(frozen=True)
class Recorded:
    key: str  # bus key suffix, e.g. agent/step
    payload: bytes  # as it was on the bus
    log_time_ns: int  # when the recorder received it (Unix ns)
    publish_time_ns: int  # the publisher's Zenoh timestamp (Unix ns)
    part: Path


def recording_parts(path: str | os.PathLike, session_root: str | os.PathLike | None = None) -> list[Path]:
    """A `.mcap` file, a session directory, or a session name under `session_root` -> its parts in order."""
    p = Path(path).expanduser()
    if not p.exists() and session_root is not None and (Path(session_root).expanduser() / p).exists():
        p = Path(session_root).expanduser() / p
    if p.is_file():
        return [p]
    if p.is_dir():
        parts = part_paths(p)
        if not parts:
            raise RecordingError(f"{p}: no recording-NNN.mcap in this directory (was earl-recorder running?)")
        return parts
    where = f" or in {session_root}" if session_root is not None else ""
    raise RecordingError(f"{path}: no such file, session directory{where}")


def read_part(path: str | os.PathLike, ending: dict[str, str] | None = None) -> Iterator[Recorded]:
    """Every message of one part, in the order written. `ending`, if given, gets "torn" (the reason) for a
    part that stops before its footer (a killed recorder), "complete" otherwise."""
    path = Path(path)
    if ending is not None:
        ending["torn"] = "no footer"
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    key = key_of(channels[record.channel_id].topic)
                    yield Recorded(key, unwrap_payload(key, record.data), record.log_time, record.publish_time, path)
                elif isinstance(record, Footer):
                    if ending is not None:
                        del ending["torn"]
                    return
        except TRUNCATED as e:  # a recorder killed mid-chunk ends here
            why = str(e) or type(e).__name__
            if ending is not None:
                ending["torn"] = why
            if path not in _TOLD:  # once per part and process: a check reads a part several times
                _TOLD.add(path)
                log.warning("%s ends early (%s): read up to its last complete chunk", path, why)


def read_recording(
    path: str | os.PathLike,
    session_root: str | os.PathLike | None = None,
    *,
    repeats: bool = False,
    left_out: dict[Path, int] | None = None,
) -> Iterator[Recorded]:
    """Every message of a file or session, part after part, each part in time order.

    A restarted recorder begins its part with what it refilled from the publishers' caches (published
    before it subscribed: metadata `subscribed`); a refilled message already read (the same key, publish
    time and payload, among that key's last REMEMBERED messages) is a repeat and left out, unless
    `repeats` (`left_out` counts them per part)."""
    earlier: dict[str, collections.OrderedDict] = {}  # key -> the (publish ns, payload hash) read so far
    for part in recording_parts(path, session_root):
        subscribed = subscribed_ns(read_metadata(part))
        for message in read_part(part):
            t = message.publish_time_ns
            seen = (t, hash(message.payload))
            remembered = earlier.setdefault(message.key, collections.OrderedDict())
            if not repeats and subscribed is not None and t < subscribed and seen in remembered:
                if left_out is not None:
                    left_out[part] = left_out.get(part, 0) + 1
                continue
            remembered[seen] = None
            if len(remembered) > REMEMBERED:
                remembered.popitem(last=False)
            yield message


def subscribed_ns(metadata: dict[str, str]) -> int | None:
    """When a part's recorder subscribed (Unix ns), from its metadata; None for parts written before it was
    recorded."""
    try:
        return int(float(metadata["subscribed"]) * 1e9)
    except (KeyError, ValueError):
        return None


def read_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The `earl` metadata record of a part (rig_id, session, part, started)."""
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Metadata) and record.name == "earl":
                    return dict(record.metadata)
                if isinstance(record, Message):
                    break
        except TRUNCATED:
            pass
    return {}
