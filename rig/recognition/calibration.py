"""The calibration wizard: prompt each expression, capture while the user holds it, average, save.

One `CalibrationSession` is driven the same way from the dashboard (`cmd/calibrate` start / capture /
cancel, answered on `face/calibration`) and from the terminal (`earl calibrate`). Only frames where all 9
stickers are tracked count towards a prototype, so a hand in front of the face just slows the capture,
and frames taken in the first SETTLE_SECONDS after the key press are skipped (the face is still forming
the expression, and pressing a key moves the head).
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import numpy as np

from rig.messages import EXPRESSIONS, FaceCalibration
from rig.recognition.prototypes import CalibrationStore, Prototypes, check_user
from rig.recognition.tracking import Constellation

log = logging.getLogger(__name__)

SETTLE_SECONDS = 0.3

PROMPTS = {
    "neutral": "Relax your face and look at the screen (neutral), then press space",
    "happy": "Smile as if the robot did well (happy), then press space",
    "fear": "Look alarmed, brows up, mouth open (fear), then press space",
}


class CalibrationSession:
    """State of one user's calibration; thread-safe (commands arrive on bus threads, frames on another)."""

    def __init__(self, user: str, store: CalibrationStore, frames_per_expression: int = 10,
                 settle_seconds: float = SETTLE_SECONDS) -> None:
        self.user = check_user(user)
        self.store = store
        self.frames_per_expression = frames_per_expression
        self.settle_seconds = settle_seconds
        self._capture_from = 0.0
        self.captured: dict[str, np.ndarray] = {}
        self.frames: dict[str, int] = {}
        self.active = True
        self.capturing = False
        self.error: str | None = None
        self.saved: Path | None = None
        self.result: Prototypes | None = None
        self._samples: list[np.ndarray] = []
        self._lock = threading.Lock()

    @property
    def expression(self) -> str | None:
        remaining = [e for e in EXPRESSIONS if e not in self.captured]
        return remaining[0] if remaining and self.active else None

    @property
    def prompt(self) -> str:
        if self.saved is not None:
            return f"Calibration saved for {self.user}"
        if not self.active:
            return self.error or "Calibration cancelled"
        if self.capturing:
            return f"Hold it... ({len(self._samples)}/{self.frames_per_expression} frames)"
        return PROMPTS[self.expression]

    def capture(self) -> None:
        """The user is holding the prompted expression: collect the next frames."""
        with self._lock:
            if self.active and not self.capturing:
                self.capturing, self._samples = True, []
                self._capture_from = time.time() + self.settle_seconds

    def cancel(self) -> None:
        with self._lock:
            if self.active:
                self.active, self.capturing = False, False
                self.error = "Calibration cancelled; the previous prototypes stay in use"

    def feed(self, constellation: Constellation, capture_time: float) -> bool:
        """Offer one tracked frame; True when the state changed (a frame counted, an expression finished)."""
        with self._lock:
            if not (self.active and self.capturing and constellation.complete
                    and capture_time >= self._capture_from):
                return False
            self._samples.append(constellation.points.copy())
            if len(self._samples) < self.frames_per_expression:
                return True
            expression = self.expression
            self.captured[expression] = np.mean(self._samples, axis=0)
            self.frames[expression] = len(self._samples)
            self.capturing, self._samples = False, []
            if len(self.captured) == len(EXPRESSIONS):
                self._finish()
            return True

    def _finish(self) -> None:
        prototypes = Prototypes(points=dict(self.captured), user=self.user, frames=dict(self.frames))
        self.active = False
        try:
            self.saved = self.store.save(prototypes)
        except OSError as e:
            self.error = f"could not save the calibration to {self.store.path_for(self.user)}: {e}"
            log.error(self.error)
            return
        self.result = Prototypes(points=prototypes.points, user=self.user, source=str(self.saved),
                                 frames=prototypes.frames)
        log.info("calibration for %s saved to %s", self.user, self.saved)

    def status(self) -> FaceCalibration:
        with self._lock:
            progress = len(self._samples) / self.frames_per_expression if self.capturing else 0.0
            return FaceCalibration(
                user=self.user, file=str(self.saved or self.store.path_for(self.user)),
                stored=[e for e in EXPRESSIONS if e in self.captured], active=self.active,
                prompt=self.prompt, expression=self.expression, progress=progress, error=self.error)
