"""Checkpoint files, one format for every writer (the live agent's sessions, batch runs, `earl reproduce`).

A checkpoint can hold no code. The file is

    earl-checkpoint/2 <sha256 of the rest, hex>\\n
    <safetensors bytes>

Tensors (torch or numpy) live in the safetensors part, which is raw numbers plus a JSON index; everything
else of the state (nested dicts, lists, tuples, numbers, strings, None) is JSON in its metadata, with
tensors replaced by references. Loading runs no unpickler. The hash refuses a torn or altered file.

`save` writes the new file beside the old one first and only then keeps the old one as `<name>.prev<suffix>`;
`load_latest` falls back to it when the newest one is unreadable or (given a `check`) does not fit. Every
problem is a `CheckpointError` naming the file: a run never silently restarts from scratch.

The two formats that came before, both tagged `earl-checkpoint/1` (a header line with a SHA-256 over a
torch pickle; a bare torch zip of {"format", "kind", "state"}), are still read, with
`torch.load(weights_only=True)`, which allows tensors and plain containers and refuses anything that
would import or call code.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import struct
import sys
from pathlib import Path
from typing import Any
from collections.abc import Callable

import numpy as np
import safetensors
import safetensors.numpy

from rig.files import fsync_dir

MAGIC = b"earl-checkpoint/2"
LEGACY_MAGIC = b"earl-checkpoint/1"  # the session header format and the torch-zip format both used it
# The live agent's checkpoints had no kind in the container, only this inner tag.
LEGACY_INNER_KINDS = {"earl.agent.checkpoint/1": "agent session"}
_TENSOR, _ARRAY, _TUPLE = "__tensor__", "__ndarray__", "__tuple__"


def _is_torch_tensor(value: Any) -> bool:
    # No torch import for states of numpy arrays (the CPU engine's): a torch tensor implies torch is loaded.
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(value, torch.Tensor)


class CheckpointError(RuntimeError):
    """A checkpoint file that is missing, truncated, altered, of another kind, or would run code."""


# --- the state tree <-> (tensors, JSON skeleton) --------------------------------------------------------


def _split(value: Any, path: str, tensors: dict[str, np.ndarray]) -> Any:
    # Both kinds are stored as numpy (the same safetensors bytes); the reference says which comes back.
    if _is_torch_tensor(value):
        try:
            tensors[path] = np.array(value.detach().cpu().numpy(), order="C")  # (a copy; 0-d stays 0-d)
        except TypeError as e:  # a dtype numpy has no name for (bfloat16): no engine of ours writes one
            raise CheckpointError(f"{path}: a {value.dtype} tensor cannot be checkpointed: {e}") from e
        return {_TENSOR: path}
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            raise CheckpointError(f"{path}: numpy arrays of Python objects cannot be checkpointed")
        tensors[path] = np.array(value, order="C")
        return {_ARRAY: path}
    if isinstance(value, dict):
        out = {}
        for key, item in value.items():
            if not isinstance(key, str) or key in (_TENSOR, _ARRAY, _TUPLE):
                raise CheckpointError(
                    f"{path}: key {key!r} cannot be checkpointed (keys are strings, not {_TENSOR}/{_ARRAY}/{_TUPLE})"
                )
            out[key] = _split(item, f"{path}/{key}" if path else key, tensors)
        return out
    if isinstance(value, tuple):
        return {_TUPLE: [_split(v, f"{path}/{i}", tensors) for i, v in enumerate(value)]}
    if isinstance(value, list):
        return [_split(v, f"{path}/{i}", tensors) for i, v in enumerate(value)]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return value.item()
    raise CheckpointError(
        f"{path}: a {type(value).__name__} cannot be checkpointed (tensors, arrays, dicts, "
        "lists, tuples, numbers, strings and None can)"
    )


def _join(value: Any, tensors: dict[str, np.ndarray]) -> Any:
    if isinstance(value, dict):
        if len(value) == 1 and _TENSOR in value:
            import torch  # a state that holds torch tensors (torch engine, older CPU-engine files)

            return torch.from_numpy(tensors[value[_TENSOR]])
        if len(value) == 1 and _ARRAY in value:
            return tensors[value[_ARRAY]]
        if len(value) == 1 and _TUPLE in value:
            return tuple(_join(v, tensors) for v in value[_TUPLE])
        return {k: _join(v, tensors) for k, v in value.items()}
    if isinstance(value, list):
        return [_join(v, tensors) for v in value]
    return value


# --- bytes ----------------------------------------------------------------------------------------------


def encode(kind: str, state: dict[str, Any]) -> bytes:
    """The file's bytes for `state` of an object of `kind` (see the module doc)."""
    tensors: dict[str, np.ndarray] = {}
    skeleton = _split(state, "", tensors)
    meta = json.dumps({"kind": kind, "state": skeleton}, allow_nan=True)
    body = safetensors.numpy.save(tensors, metadata={"earl": meta})
    return MAGIC + b" " + hashlib.sha256(body).hexdigest().encode() + b"\n" + body


def decode(data: bytes, kind: str, source: str = "checkpoint") -> dict[str, Any]:
    """The state in `data` if it is a checkpoint of `kind`; CheckpointError otherwise."""
    found, state = _decode_any(data, source)
    if found != kind:
        raise CheckpointError(f"{source} holds a {found!r} checkpoint, not a {kind!r} one")
    if not isinstance(state, dict):
        raise CheckpointError(f"{source} has no state")
    return state


def _decode_any(data: bytes, source: str) -> tuple[str | None, Any]:
    header, sep, body = data.partition(b"\n")
    parts = header.split(b" ")
    if sep and len(parts) == 2 and parts[0] == MAGIC:
        _check_hash(body, parts[1], source)
        return _decode_safetensors(body, source)
    if sep and len(parts) == 2 and parts[0] == LEGACY_MAGIC:
        _check_hash(body, parts[1], source)
        state = _legacy_torch(body, source)
        inner = state.pop("format", None) if isinstance(state, dict) else None
        return LEGACY_INNER_KINDS.get(inner), state
    if data.startswith(b"PK\x03\x04"):  # torch's zip container: the batch runners' and reproduce's old format
        blob = _legacy_torch(data, source)
        if not isinstance(blob, dict) or blob.get("format") != LEGACY_MAGIC.decode():
            found = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
            raise CheckpointError(f"{source} has format {found!r}; expected {MAGIC.decode()!r}")
        return blob.get("kind"), blob.get("state")
    raise CheckpointError(f"{source} is corrupt or not an EARL checkpoint (bad header)")


def _check_hash(body: bytes, expected: bytes, source: str) -> None:
    if hashlib.sha256(body).hexdigest().encode() != expected:
        raise CheckpointError(f"{source}: checksum mismatch (truncated or altered file)")


def _decode_safetensors(body: bytes, source: str) -> tuple[str | None, Any]:
    try:
        (length,) = struct.unpack("<Q", body[:8])
        index = json.loads(body[8 : 8 + length])
        meta = json.loads(index["__metadata__"]["earl"])
        tensors = safetensors.numpy.load(body)
        return meta["kind"], _join(meta["state"], tensors)
    except (struct.error, ValueError, KeyError, TypeError, RecursionError, safetensors.SafetensorError) as e:
        raise CheckpointError(f"{source} is corrupt: {e}") from e


def _legacy_torch(payload: bytes, source: str) -> Any:
    import torch  # the old formats are torch pickles

    try:
        return torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as e:  # the weights-only unpickler raises many kinds; all mean "not usable"
        raise CheckpointError(f"{source} (an earl-checkpoint/1 file) cannot be loaded safely: {e}") from e


# --- files ----------------------------------------------------------------------------------------------


def previous_path(path: str | os.PathLike) -> Path:
    """Where `save` keeps the file it replaces: checkpoint.bin -> checkpoint.prev.bin."""
    path = Path(path)
    return path.with_name(f"{path.stem}.prev{path.suffix}")


def save(path: str | os.PathLike, kind: str, state: dict[str, Any]) -> None:
    """Write `state` atomically to `path`, keeping the file it replaces as `previous_path(path)`.

    The last good file stays in place until its successor is safely on disk: the new bytes go to a temporary
    file first (fsync'd), so a full disk or a crash mid-write leaves `path` and its previous file as they were;
    `path` is then linked to the previous name and the new file renamed over it, so there is never a moment
    without `path`."""
    path = Path(path)
    data = encode(kind, state)  # before touching the files: a state that cannot be saved changes nothing
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")  # one writer's own: two never share a temp file
    keep = previous_path(path).with_name(f"{previous_path(path).name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if path.exists():
            try:
                os.link(path, keep)
            except OSError:  # a file system without hard links: a copy does the same, slower
                keep.write_bytes(path.read_bytes())
            os.replace(keep, previous_path(path))
        os.replace(tmp, path)
    except BaseException:
        for leftover in (tmp, keep):
            leftover.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def set_aside(path: str | os.PathLike) -> Path | None:
    """Move a refused newest checkpoint out of the way (to `<name>.refused<suffix>`), so that the next `save`
    does not make it the previous file in place of the good one it fell back to. Returns where it went."""
    path = Path(path)
    if not path.exists():
        return None
    target = path.with_name(f"{path.stem}.refused{path.suffix}")
    os.replace(path, target)
    fsync_dir(path.parent)
    return target


def load(path: str | os.PathLike, kind: str) -> dict[str, Any]:
    """The state saved by `save(path, kind, ...)`; CheckpointError for anything else."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError as e:
        raise CheckpointError(f"checkpoint {path} does not exist") from e
    except OSError as e:
        raise CheckpointError(f"checkpoint {path} cannot be read: {e}") from e
    return decode(data, kind, source=f"checkpoint {path}")


def load_latest(
    path: str | os.PathLike, kind: str, check: Callable[[dict[str, Any]], None] | None = None
) -> tuple[dict[str, Any], str | None] | None:
    """(state, None) from `path`; or (state, why `path` was skipped) from its previous file when `path` is
    missing or unusable; None when neither exists; CheckpointError naming both problems when neither can
    be used. `check(state)` (one of `rig.checkpoint_validation`'s) raises CheckpointError for a state that
    does not fit the learner it is meant for: such a file is skipped like a torn one."""
    path = Path(path)

    def usable(candidate: Path) -> dict[str, Any]:
        state = load(candidate, kind)
        if check is not None:
            try:
                check(state)
            except CheckpointError as e:
                raise CheckpointError(f"checkpoint {candidate} does not fit this learner: {e}") from e
        return state

    skipped = None if path.exists() else f"checkpoint {path} does not exist"
    if skipped is None:
        try:
            return usable(path), None
        except CheckpointError as e:
            skipped = str(e)
    previous = previous_path(path)
    if not previous.exists():
        if not path.exists():
            return None
        raise CheckpointError(skipped)
    try:
        return usable(previous), skipped
    except CheckpointError as e:
        raise CheckpointError(f"{skipped}; {e}") from e
