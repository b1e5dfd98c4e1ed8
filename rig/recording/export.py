"""A recording as Parquet: one table per key, one row per message, flat columns for pandas or polars.

Columns: `log_time_ns` (when the recorder got it), `publish_time_ns` (the publisher's Zenoh stamp), then
the message's fields; nested objects are flattened with dots (`intensities.happy`, `face.confidence`,
`measured.neck_pan`), lists stay list columns (`preferences`, `points`). `camera/preview` rows hold the
JPEG bytes in `jpeg`; a payload that is not JSON is kept as bytes in `raw`. Files are named after the key
with `/` as `.`: `agent.step.parquet`, `log.agent.parquet`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from rig.recording.channels import is_image
from rig.recording.reader import Recorded


def flatten(value: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, item in value.items():
        column = f"{prefix}{name}"
        if isinstance(item, dict):
            out.update(flatten(item, column + "."))
        else:
            out[column] = item
    return out


def row_of(message: Recorded) -> dict[str, Any]:
    row: dict[str, Any] = {"log_time_ns": message.log_time_ns, "publish_time_ns": message.publish_time_ns}
    if is_image(message.key):
        row["jpeg"] = message.payload
        return row
    try:
        decoded = json.loads(message.payload)
    except (ValueError, UnicodeDecodeError):
        decoded = None
    if isinstance(decoded, dict):
        row.update(flatten(decoded))
    else:
        row["raw"] = message.payload
    return row


def table_of(rows: list[dict[str, Any]]) -> pa.Table:
    columns: dict[str, None] = {}
    for row in rows:
        columns.update(dict.fromkeys(row))
    # an object that is null in some rows (agent/reaction's `face`) has dotted columns: drop its null column
    names = [c for c in columns if not any(other.startswith(c + ".") for other in columns)]
    arrays = {}
    for name in names:
        values = [row.get(name) for row in rows]
        try:
            arrays[name] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed types (a malformed payload): keep them as JSON
            arrays[name] = pa.array([None if v is None else json.dumps(v) for v in values], pa.string())
    return pa.table(arrays)


def file_name(key: str) -> str:
    return key.replace("/", ".") + ".parquet"


def export(recorded: Iterable[Recorded], out_dir: str | os.PathLike) -> dict[str, int]:
    """Write one Parquet file per key into `out_dir`; returns rows per key."""
    rows: dict[str, list[dict[str, Any]]] = {}
    for message in recorded:
        rows.setdefault(message.key, []).append(row_of(message))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for key, key_rows in rows.items():
        pq.write_table(table_of(key_rows), out / file_name(key))
    return {key: len(key_rows) for key, key_rows in rows.items()}
