"""Recognition on a recorded video, every frame in order: `earl recognise` and `earl calibrate --from-video`.

The video is read by the same `VideoFileSource` the camera uses, unpaced (`pace=None`), so every frame is
decoded once, in order, and tracked by one tracker carried from frame to frame as live. Nothing depends
on the clock or on the machine's speed: the same video, config and calibration give the same output.
Frames are numbered from 0 and their time is number / the file's frame rate; `--neutral 120-180` in
`earl calibrate --from-video` uses the same numbers as `earl recognise`'s `frame` column.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rig.messages import EXPRESSIONS
from rig.recognition.calibration import calibrated_prototypes
from rig.recognition.capture_quality import Capture, CaptureLimits, capture_problem, summarise, too_close_pair
from rig.recognition.face_geometry import POINT_NAMES
from rig.recognition.prototypes import Prototypes
from rig.recognition.recognizer import Recognizer, weighted_distance
from rig.recognition.sources import Frame, SourceEnded, SourceLost, VideoFileSource
from rig.recognition.tracking import Constellation, TrackerSettings, sticker_hue

MIN_VIDEO_FRAMES = 3  # fully tracked frames a range must hold
RANGE = re.compile(r"^\s*(\d+(?:\.\d+)?)(s?)\s*-\s*(\d+(?:\.\d+)?)(s?)\s*$")


class VideoError(ValueError):
    """A video that cannot be read, or a frame range that does not fit it."""


def video_frames(path: str | Path) -> Iterator[tuple[VideoFileSource, Frame]]:
    """Every frame of the video in order (with the source, whose `fps` is the file's frame rate)."""
    source = VideoFileSource(str(path), loop=False, pace=None)
    try:
        source.open()
    except SourceLost as e:
        raise VideoError(str(e)) from e
    try:
        while True:
            try:
                frame = source.read()
            except SourceEnded:
                return
            yield source, frame
    finally:
        source.close()


@dataclass(frozen=True)
class FrameRange:
    first: int  # frame numbers, inclusive
    last: int

    def __contains__(self, frame: int) -> bool:
        return self.first <= frame <= self.last

    def __str__(self) -> str:
        return f"{self.first}-{self.last}"


def parse_range(text: str, fps: float) -> FrameRange:
    """'120-180' (frame numbers) or '4-6s' / '4s-6s' / '4.5-6.25s' (seconds) -> the frames inside, inclusive."""
    match = RANGE.match(text)
    if not match:
        raise VideoError(f"range {text!r} must be FIRST-LAST frame numbers (120-180) or seconds (4-6s)")
    start, unit_a, end, unit_b = match.groups()
    if unit_a or unit_b:
        first, last = math.ceil(float(start) * fps - 1e-9), math.floor(float(end) * fps + 1e-9)
    elif "." in start or "." in end:
        raise VideoError(f"range {text!r}: frame numbers are whole numbers (add 's' for seconds: {text}s)")
    else:
        first, last = int(start), int(end)
    if last < first:
        raise VideoError(f"range {text!r} is empty (its end comes before its start)")
    return FrameRange(first, last)


def csv_columns() -> list[str]:
    columns = ["frame", "time_s", "face_found", *EXPRESSIONS, "dominant", "confidence", "missing"]
    for name in POINT_NAMES:
        columns += [f"{name}_x", f"{name}_y", f"{name}_nx", f"{name}_ny"]
    return columns


def row(frame: Frame, constellation: Constellation, recognizer: Recognizer) -> dict:
    """One output row: image pixels (`_x`, `_y`) and normalised points (`_nx`, `_ny`); None where untracked."""
    reading = recognizer.recognise(constellation)
    out = {
        "frame": frame.video_frame,
        "time_s": round(frame.video_time, 6),
        "face_found": reading.found,
        **{e: round(reading.intensities[e], 6) for e in EXPRESSIONS},
        "dominant": reading.dominant,
        "confidence": round(reading.confidence, 6),
        "missing": " ".join(constellation.missing),
    }
    present = constellation.present if constellation.found else np.zeros(len(POINT_NAMES), bool)
    for i, name in enumerate(POINT_NAMES):
        pixel, normalised = constellation.image_points[i], constellation.points[i]
        values = (*pixel, *normalised) if present[i] else (None,) * 4
        for suffix, value in zip(("_x", "_y", "_nx", "_ny"), values):
            out[name + suffix] = None if value is None else round(float(value), 4)
    return out


def recognise_video(path: str | Path, tracker, recognizer: Recognizer) -> Iterator[dict]:
    for _, frame in video_frames(path):
        yield row(frame, tracker.track(frame.image), recognizer)


def write_table(rows: Iterator[dict], out: Path) -> int:
    """Write rows as CSV (`.csv`) or Parquet (`.parquet`); returns how many. Written to a temporary name
    and renamed, so an interrupted run leaves no half file under the real name."""
    columns = csv_columns()
    tmp = out.with_name(out.name + ".tmp")
    count = 0
    if out.suffix == ".parquet":
        table: dict[str, list] = {c: [] for c in columns}
        for r in rows:
            for c in columns:
                table[c].append(r[c])
            count += 1
        pq.write_table(pa.table(table), tmp)
    else:
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=columns, lineterminator="\n")
            writer.writeheader()
            for r in rows:
                writer.writerow({c: "" if r[c] is None else r[c] for c in columns})
                count += 1
    tmp.replace(out)
    return count


@dataclass
class VideoCalibration:
    prototypes: Prototypes | None  # None when a capture was refused
    captures: dict[str, Capture]
    problems: dict[str, str]  # expression -> why its capture was refused


def blame_close_pair(
    pair: tuple[str, str, str], captures: dict[str, Capture], ranges: dict[str, str], weights
) -> dict[str, str]:
    """Two ranges with the same face: the one whose face the built-in prototypes read as another expression
    is the wrong one (a neutral range that straddles into the happy frames looks happy); if that does not
    single one out, both are named, so the rerun never keeps the wrong range and replaces the right one."""
    a, b, why = pair
    built_in = Prototypes.built_in().points
    misread = {
        e: min(EXPRESSIONS, key=lambda p: weighted_distance(captures[e].prototype, built_in[p], weights))
        for e in (a, b)
    }
    wrong = [e for e in (a, b) if misread[e] != e]
    if len(wrong) == 1:
        e = wrong[0]
        return {e: f"{why}: the frames of --{e} {ranges[e]} show a {misread[e]} face, not {e}"}
    return {e: f"{why}: one of --{a} {ranges[a]} and --{b} {ranges[b]} shows the other's face" for e in (a, b)}


def refuse_overlaps(parsed: dict[str, FrameRange], ranges: dict[str, str]) -> None:
    """A frame shows one expression: two ranges that share frames are a mistake in one of them."""
    for a, b in combinations(EXPRESSIONS, 2):
        first, last = max(parsed[a].first, parsed[b].first), min(parsed[a].last, parsed[b].last)
        if first <= last:
            raise VideoError(
                f"--{a} {ranges[a]} and --{b} {ranges[b]} share frames {first}-{last}: each frame "
                "shows one expression, so one of the two ranges is wrong"
            )


def calibrate_from_video(
    path: str | Path,
    ranges: dict[str, str],
    tracker,
    user: str,
    limits: CaptureLimits,
    weights,
    stickers: TrackerSettings | None = None,
) -> VideoCalibration:
    """Prototypes from the frames of each expression's range (FrameRange text, see parse_range), with the
    same checks as the live wizard; every frame is tracked in order, only the ranges' frames count."""
    samples: dict[str, list[np.ndarray]] = {e: [] for e in EXPRESSIONS}
    offered = {e: 0 for e in EXPRESSIONS}
    hues: list[float] = []
    parsed: dict[str, FrameRange] | None = None
    frames_seen = 0
    for source, frame in video_frames(path):
        if parsed is None:
            parsed = {e: parse_range(ranges[e], source.fps) for e in EXPRESSIONS}
            refuse_overlaps(parsed, ranges)
            end = max(r.last for r in parsed.values())
        index = frame.video_frame
        assert index is not None  # a video file's frames carry their number
        if index > end:
            break
        frames_seen = index + 1
        constellation = tracker.track(frame.image)
        for expression, frame_range in parsed.items():
            if index in frame_range:
                offered[expression] += 1
                if constellation.complete:
                    samples[expression].append(constellation.points.copy())
                    hue = sticker_hue(frame.image, constellation, stickers) if stickers is not None else None
                    if hue is not None:
                        hues.append(hue)
    if parsed is None:
        raise VideoError(f"video file {path} yields no frames")
    for expression, frame_range in parsed.items():
        if frame_range.last >= frames_seen:
            raise VideoError(
                f"--{expression} {ranges[expression]}: the video has only {frames_seen} frames (0-{frames_seen - 1})"
            )
    captures = {e: summarise(e, samples[e], offered[e], weights) for e in EXPRESSIONS}
    problems = {e: p for e in EXPRESSIONS if (p := capture_problem(captures[e], limits, MIN_VIDEO_FRAMES))}
    if not problems:
        pair = too_close_pair(captures, limits, weights)
        if pair is not None:
            problems.update(blame_close_pair(pair, captures, ranges, weights))
    prototypes = None if problems else calibrated_prototypes(user, captures, hues)
    return VideoCalibration(prototypes, captures, problems)
