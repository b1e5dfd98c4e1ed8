"""Checks that keep a bad calibration from being saved (the live wizard and `earl calibrate --from-video`).

Each capture (the frames averaged into one expression's prototype) must be
- tracked: at least `min_tracked` of the frames offered had every point;
- steady: its spread, the 90th percentile of the frames' distances to their mean, at most `max_spread`
  (a face that was not held);
- one expression: its drift, the distance between the means of its first and second half (in time
  order), at most `max_drift` (a capture that straddles two expressions drifts by about their distance);
and the three prototypes must be separated: every pair at least `min_separation` apart, and at least
twice the larger spread of the two (otherwise the recognizer cannot tell them apart reliably).
Distances are the recognizer's weighted distance (docs/recognition.md), in brow spans. The defaults sit
between what clean captures and straddling ones gave on rendered sticker faces and on the warped
photograph (bench/calibration_checks.py prints both).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from rig.messages import EXPRESSIONS
from rig.config import DEFAULTS
from rig.recognition.face_geometry import N_POINTS
from rig.recognition.recognizer import weighted_distance

SEPARATION_OVER_SPREAD = 2.0


@dataclass(frozen=True)
class CaptureLimits:
    """camera.calibration_max_spread, _max_drift, _min_separation and _min_tracked (docs/config.md)."""

    max_spread: float = DEFAULTS.camera.calibration_max_spread
    max_drift: float = DEFAULTS.camera.calibration_max_drift
    min_separation: float = DEFAULTS.camera.calibration_min_separation
    min_tracked: float = DEFAULTS.camera.calibration_min_tracked


@dataclass(frozen=True)
class Capture:
    expression: str
    prototype: np.ndarray  # (9, 2) mean of the samples
    spread: float
    drift: float
    tracked: float  # fraction of the offered frames that were completely tracked
    frames: int  # samples averaged


def summarise(expression: str, samples: Sequence[np.ndarray], offered: int, weights) -> Capture:
    if len(samples) == 0:
        return Capture(expression, np.full((N_POINTS, 2), np.nan), np.inf, np.inf, 0.0, 0)
    stack = np.asarray(samples, dtype=float)
    prototype = stack.mean(axis=0)
    distances = [weighted_distance(sample, prototype, weights) for sample in stack]
    half = len(stack) // 2
    drift = weighted_distance(stack[:half].mean(axis=0), stack[half:].mean(axis=0), weights) if half else 0.0
    return Capture(
        expression,
        prototype,
        float(np.percentile(distances, 90)),
        float(drift),
        len(stack) / max(offered, 1),
        len(stack),
    )


def capture_problem(capture: Capture, limits: CaptureLimits, min_frames: int = 1) -> str | None:
    """Why this capture cannot be used, or None."""
    if capture.frames < min_frames:
        return (
            f"only {capture.frames} {capture.expression} frames had every point tracked (need {min_frames}): "
            "check the light and that the face is fully visible"
        )
    if capture.tracked < limits.min_tracked:
        return (
            f"only {capture.tracked:.0%} of the {capture.expression} frames had every point tracked "
            f"(need {limits.min_tracked:.0%}): check the light and that the face is fully visible"
        )
    if capture.drift > limits.max_drift:
        return (
            f"the {capture.expression} face changed during the capture: its first and second half differ "
            f"by {capture.drift:.3f} (at most {limits.max_drift:.3f}), as when a capture straddles two "
            "expressions"
        )
    if capture.spread > limits.max_spread:
        return (
            f"the {capture.expression} frames spread {capture.spread:.3f} around their mean (at most "
            f"{limits.max_spread:.3f}): the expression was not held steadily"
        )
    return None


def separation_problem(captures: Mapping[str, Capture], limits: CaptureLimits, weights) -> tuple[str, str] | None:
    """(expression to capture again, why) for the closest pair of prototypes that is too close, or None.
    Of a pair, the expression other than neutral is redone (neutral is the easiest to hold), else the later."""
    pair = too_close_pair(captures, limits, weights)
    return None if pair is None else (pair[1], f"{pair[2]}: the {pair[1]} face was not different enough from {pair[0]}")


def too_close_pair(captures: Mapping[str, Capture], limits: CaptureLimits, weights) -> tuple[str, str, str] | None:
    """(a, b, why) for the closest pair of prototypes that is too close (a before b in EXPRESSIONS), or None.
    Nothing in two steady captures of one face says which was meant to be the other expression: a video's
    ranges name both (offline), the live wizard asks again for b (separation_problem)."""
    worst: tuple[float, str, str, float, float] | None = None
    for a, b in combinations([e for e in EXPRESSIONS if e in captures], 2):
        distance = weighted_distance(captures[a].prototype, captures[b].prototype, weights)
        needed = max(limits.min_separation, SEPARATION_OVER_SPREAD * max(captures[a].spread, captures[b].spread))
        if distance < needed and (worst is None or distance / needed < worst[0]):
            worst = (distance / needed, a, b, distance, needed)
    if worst is None:
        return None
    _, a, b, distance, needed = worst
    return a, b, f"the {a} and {b} prototypes are only {distance:.3f} apart (need {needed:.3f})"
