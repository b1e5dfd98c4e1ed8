"""Expression prototypes: the built-in defaults and per-user calibration files.

A calibration file is versioned JSON, one per user, in `camera.calibration_dir`:

    {"schema": "earl.calibration/1", "user": "alice", "created": "2026-12-14T02:00:00Z",
     "points": ["nose", "brow_left_outer", ...], "frames": {"neutral": 10, ...},
     "prototypes": {"neutral": [[x, y] x 9], "happy": [...], "fear": [...]},
     "sticker_hue": 112.5}

`sticker_hue` (optional) is the stickers' hue measured on this user's calibration frames: the sticker
tracker looks for it instead of `camera.sticker_hue` (a camera or compression shifts the colour).

Coordinates are normalised constellations (see face_geometry.normalise). A file that is not valid JSON,
has another schema, belongs to another user or has malformed prototypes is refused with a
`CalibrationFileError` naming the file and the problem; when a new calibration is saved over such a file,
the old one is moved aside with a timestamped name (and logged), never overwritten silently.
"""

from __future__ import annotations

import json
import logging
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.messages import EXPRESSIONS
from rig.recognition.face_geometry import N_POINTS, POINT_NAMES, canonical_prototypes

log = logging.getLogger(__name__)

SCHEMA = "earl.calibration/1"
USER_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class CalibrationFileError(ValueError):
    """A calibration file that cannot be used (corrupt, foreign, or for another user)."""


@dataclass(frozen=True)
class Prototypes:
    points: dict[str, np.ndarray]  # expression -> (9, 2) normalised constellation
    user: str | None = None
    source: str = "built-in"  # "built-in" or the file they came from
    frames: dict[str, int] = field(default_factory=dict)
    sticker_hue: float | None = None  # measured on the calibration frames (sticker tracker only)

    @classmethod
    def built_in(cls) -> Prototypes:
        return cls(points=canonical_prototypes())


def check_user(user: str) -> str:
    if not isinstance(user, str) or not USER_NAME.match(user):
        raise ValueError(
            f"user name {user!r} is not allowed; use 1-64 letters, digits, '.', '-' or '_', "
            "starting with a letter or digit"
        )
    return user


class CalibrationStore:
    """Per-user calibration files in one directory."""

    def __init__(self, directory: str | os.PathLike) -> None:
        self.directory = Path(directory).expanduser()

    def path_for(self, user: str) -> Path:
        return self.directory / f"{check_user(user)}.json"

    def load(self, user: str) -> Prototypes | None:
        """The user's prototypes, None when they have no file; CalibrationFileError when it is unusable."""
        path = self.path_for(user)
        if not path.exists():
            return None
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise CalibrationFileError(f"calibration file {path} is not readable JSON: {e}") from e
        return parse_calibration(data, user, str(path))

    def save(self, prototypes: Prototypes) -> Path:
        """Write atomically; an existing unusable file is first moved aside (`<user>.corrupt-<time>.json`)."""
        user = check_user(prototypes.user or "")
        path = self.path_for(user)
        self.directory.mkdir(parents=True, exist_ok=True)
        if path.exists():
            try:
                self.load(user)
            except CalibrationFileError as e:
                aside = path.with_name(f"{user}.corrupt-{time.strftime('%Y%m%dT%H%M%S')}.json")
                os.replace(path, aside)
                log.warning("%s; moved it aside to %s before saving the new calibration", e, aside)
        payload = {
            "schema": SCHEMA,
            "user": user,
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "points": list(POINT_NAMES),
            "frames": {e: int(prototypes.frames.get(e, 0)) for e in EXPRESSIONS},
            "prototypes": {e: np.round(prototypes.points[e], 6).tolist() for e in EXPRESSIONS},
        }
        if prototypes.sticker_hue is not None:
            payload["sticker_hue"] = float(prototypes.sticker_hue)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(payload, indent=1))
        os.replace(tmp, path)
        return path


def parse_calibration(data: object, user: str, where: str) -> Prototypes:
    def refuse(problem: str) -> CalibrationFileError:
        return CalibrationFileError(
            f"calibration file {where} {problem}; it was not used (recalibrate with `earl calibrate --user {user}`)"
        )

    if not isinstance(data, dict):
        raise refuse("does not hold a JSON object")
    schema = data.get("schema")
    if not isinstance(schema, str) or schema.split("/")[0] != SCHEMA.split("/")[0]:
        raise refuse(f"has schema {schema!r}, not {SCHEMA!r} (not an EARL calibration file)")
    if schema != SCHEMA:
        raise refuse(f"has version {schema!r}; this rig reads {SCHEMA!r}")
    if data.get("user") != user:
        raise refuse(f"belongs to user {data.get('user')!r}, not {user!r}")
    if data.get("points") != list(POINT_NAMES):
        raise refuse(f"names points {data.get('points')!r}, expected {list(POINT_NAMES)}")
    table = data.get("prototypes")
    if not isinstance(table, dict):
        raise refuse("has no 'prototypes' table")
    points = {}
    for expression in EXPRESSIONS:
        try:
            array = np.asarray(table[expression], dtype=float)
        except (KeyError, TypeError, ValueError):
            raise refuse(f"has no usable prototype for {expression!r}") from None
        if array.shape != (N_POINTS, 2) or not np.isfinite(array).all():
            raise refuse(
                f"has a {expression!r} prototype of shape {array.shape}, expected ({N_POINTS}, 2) finite numbers"
            )
        points[expression] = array
    hue = data.get("sticker_hue")
    if hue is not None and (isinstance(hue, bool) or not isinstance(hue, (int, float)) or not 0 <= hue < 180):
        raise refuse(f"has sticker_hue {hue!r}, expected an OpenCV hue in [0, 180)")
    frames = data.get("frames") if isinstance(data.get("frames"), dict) else {}
    return Prototypes(
        points=points,
        user=user,
        source=where,
        frames={e: int(frames.get(e, 0)) for e in EXPRESSIONS if isinstance(frames.get(e, 0), int)},
        sticker_hue=None if hue is None else float(hue),
    )
