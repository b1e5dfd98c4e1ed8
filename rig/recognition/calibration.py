"""The calibration wizard: prompt each expression, capture while the user holds it, check, average, save.

One `CalibrationSession` is driven the same way from the dashboard (`cmd/calibrate` start / capture /
cancel, answered on `face/calibration`) and from the terminal (`earl calibrate`). Only frames where all 9
points are tracked count towards a prototype, so a hand in front of the face just slows the capture,
and frames taken in the first SETTLE_SECONDS after the key press are skipped (the face is still forming
the expression, and pressing a key moves the head). Every capture is checked (rig/recognition/
capture_quality.py): a capture that was poorly tracked, unsteady or straddles two expressions, or that
lies too close to another prototype, is refused with the reason, the same expression is prompted again,
and nothing is saved until all three pass. With the sticker tracker the stickers' hue is measured on
the captured frames and saved with the prototypes (the tracker then looks for this user's colour).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rig.messages import EXPRESSIONS, FaceCalibration
from rig.recognition.capture_quality import Capture, CaptureLimits, capture_problem, separation_problem, summarise
from rig.recognition.prototypes import CalibrationStore, Prototypes, check_user
from rig.recognition.recognizer import DEFAULT_WEIGHTS
from rig.recognition.tracking import Constellation, TrackerSettings, sticker_hue

log = logging.getLogger(__name__)

SETTLE_SECONDS = 0.3

PROMPTS = {
    "neutral": "Relax your face and look at the screen (neutral), then press space",
    "happy": "Smile as if the robot did well (happy), then press space",
    "fear": "Look alarmed, brows up, mouth open (fear), then press space",
}


def calibrated_prototypes(user: str, captures: dict[str, Capture], hues: Sequence[float]) -> Prototypes:
    """The prototypes of three accepted captures (and the stickers' median hue, when measured)."""
    return Prototypes(
        points={e: captures[e].prototype for e in EXPRESSIONS},
        user=user,
        frames={e: captures[e].frames for e in EXPRESSIONS},
        sticker_hue=round(float(np.median(hues)), 1) if len(hues) else None,
    )


class CalibrationSession:
    """State of one user's calibration; thread-safe (commands arrive on bus threads, frames on another)."""

    def __init__(
        self,
        user: str,
        store: CalibrationStore,
        frames_per_expression: int = 10,
        settle_seconds: float = SETTLE_SECONDS,
        limits: CaptureLimits | None = None,
        weights: Sequence[float] = DEFAULT_WEIGHTS,
        stickers: TrackerSettings | None = None,
    ) -> None:
        self.user = check_user(user)
        self.store = store
        self.frames_per_expression = frames_per_expression
        self.settle_seconds = settle_seconds
        self.limits = limits or CaptureLimits()
        self.weights = weights
        self.stickers = stickers  # the sticker tracker's settings (None: landmarks, no colour to learn)
        self._capture_from = 0.0
        self.captures: dict[str, Capture] = {}
        self.active = True
        self.capturing = False
        self.error: str | None = None
        self.refusals = 0  # captures refused so far
        self.saved: Path | None = None
        self.result: Prototypes | None = None
        self._samples: list[np.ndarray] = []
        self._offered = 0
        self._hues: list[float] = []
        self._capture_hues: list[float] = []
        self._lock = threading.Lock()

    @property
    def captured(self) -> dict[str, np.ndarray]:
        return {e: c.prototype for e, c in self.captures.items()}

    @property
    def frames(self) -> dict[str, int]:
        return {e: c.frames for e, c in self.captures.items()}

    @property
    def expression(self) -> str | None:
        remaining = [e for e in EXPRESSIONS if e not in self.captures]
        return remaining[0] if remaining and self.active else None

    @property
    def prompt(self) -> str:
        if self.saved is not None:
            return f"Calibration saved for {self.user}"
        if not self.active:
            return self.error or "Calibration cancelled"
        if self.capturing:
            return f"Hold it... ({len(self._samples)}/{self.frames_per_expression} frames)"
        if self.error:
            return f"{self.error}. {PROMPTS[self.expression]} to capture it again"
        return PROMPTS[self.expression]

    def capture(self) -> None:
        """The user is holding the prompted expression: collect the next frames."""
        with self._lock:
            if self.active and not self.capturing:
                self.capturing, self._samples, self._offered, self._capture_hues = True, [], 0, []
                self._capture_from = time.time() + self.settle_seconds

    def cancel(self) -> None:
        with self._lock:
            if self.active:
                self.active, self.capturing = False, False
                self.error = "Calibration cancelled; the previous prototypes stay in use"

    def feed(self, constellation: Constellation, capture_time: float, image: np.ndarray | None = None) -> bool:
        """Offer one tracked frame (and its image, to learn the stickers' colour); True when the state
        changed (a frame counted, an expression finished or was refused)."""
        with self._lock:
            if not (self.active and self.capturing and capture_time >= self._capture_from):
                return False
            self._offered += 1
            if not constellation.complete:
                return False
            self._samples.append(constellation.points.copy())
            if image is not None and self.stickers is not None:
                hue = sticker_hue(image, constellation, self.stickers)
                if hue is not None:
                    self._capture_hues.append(hue)
            if len(self._samples) < self.frames_per_expression:
                return True
            self._end_capture()
            return True

    def _end_capture(self) -> None:
        expression = self.expression
        capture = summarise(expression, self._samples, self._offered, self.weights)
        self.capturing, self._samples = False, []
        problem = capture_problem(capture, self.limits)
        if problem is None:
            self.captures[expression] = capture
            redo = separation_problem(self.captures, self.limits, self.weights)
            if redo is not None:
                expression, problem = redo
                del self.captures[expression]
        if problem is not None:
            self.refusals += 1
            self.error = f"{expression} capture refused: {problem}"
            log.warning("calibration of %s: %s", self.user, self.error)
            return
        self.error = None
        self._hues.extend(self._capture_hues)
        if len(self.captures) == len(EXPRESSIONS):
            self._finish()

    def _finish(self) -> None:
        prototypes = calibrated_prototypes(self.user, self.captures, self._hues)
        self.active = False
        try:
            self.saved = self.store.save(prototypes)
        except OSError as e:
            self.error = f"could not save the calibration to {self.store.path_for(self.user)}: {e}"
            log.error(self.error)
            return
        self.result = Prototypes(
            points=prototypes.points,
            user=self.user,
            source=str(self.saved),
            frames=prototypes.frames,
            sticker_hue=prototypes.sticker_hue,
        )
        log.info("calibration for %s saved to %s", self.user, self.saved)

    def status(self) -> FaceCalibration:
        with self._lock:
            progress = len(self._samples) / self.frames_per_expression if self.capturing else 0.0
            return FaceCalibration(
                user=self.user,
                file=str(self.saved or self.store.path_for(self.user)),
                stored=[e for e in EXPRESSIONS if e in self.captures],
                active=self.active,
                prompt=self.prompt,
                expression=self.expression,
                progress=progress,
                error=self.error,
            )
