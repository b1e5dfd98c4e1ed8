"""Checkpoint files: one torch file holding a state dict of tensors and plain values, written atomically.

Loading uses `torch.load(weights_only=True)`, so a checkpoint can hold no code. Anything wrong with the
file (truncated, not a checkpoint, another kind of checkpoint, a newer format) raises `CheckpointError`
naming the file: a run never silently restarts from scratch.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path

import torch

FORMAT = "earl-checkpoint/1"


class CheckpointError(RuntimeError):
    """A checkpoint file that cannot be used (says which file and why)."""


def save_checkpoint(path: str | os.PathLike, kind: str, state: dict) -> None:
    """Write `state` for an object of `kind` to `path`: to a temporary file first, then renamed over it,
    so a crash mid-write leaves the previous checkpoint intact."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": FORMAT, "kind": kind, "state": state}, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | os.PathLike, kind: str) -> dict:
    """The state saved by `save_checkpoint(path, kind, ...)`; `CheckpointError` for anything else."""
    path = Path(path)
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError as e:
        raise CheckpointError(f"checkpoint {path} does not exist") from e
    except (RuntimeError, pickle.UnpicklingError, EOFError, zipfile.BadZipFile, ValueError, OSError,
            KeyError, IndexError, TypeError, AttributeError) as e:
        raise CheckpointError(f"checkpoint {path} is corrupt or not a checkpoint: {e}") from e
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        found = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
        raise CheckpointError(f"checkpoint {path} has format {found!r}; expected {FORMAT!r}")
    if blob.get("kind") != kind:
        raise CheckpointError(f"checkpoint {path} holds a {blob.get('kind')!r}, not a {kind!r}")
    if not isinstance(blob.get("state"), dict):
        raise CheckpointError(f"checkpoint {path} has no state")
    return blob["state"]
