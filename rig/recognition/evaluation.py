"""Accuracy of the recognition chain on rendered faces: calibrate on some frames, test on others.

A simulated user (a random `FaceIdentity`) is calibrated exactly as a person would be (frames of each
expression averaged into prototypes, through the real tracker), then tested on fresh renders with their
own head motion, lighting, blur and noise. Calibration and test frames come from different random draws,
so no test frame was seen during calibration. Used by bench/recognition_accuracy.py and its test.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.messages import EXPRESSIONS
from rig.recognition.prototypes import Prototypes
from rig.recognition.recognizer import DEFAULT_WEIGHTS, Recognizer
from rig.recognition.synthetic import FaceIdentity, FaceScene, random_scene, render
from rig.recognition.tracking import StickerTracker, TrackerSettings


@dataclass
class AccuracyResult:
    confusion: np.ndarray  # rows: shown expression, columns: recognised dominant (EXPRESSIONS order)
    no_face: int  # test frames where no face was found (counted as wrong)

    @property
    def total(self) -> int:
        return int(self.confusion.sum()) + self.no_face

    @property
    def accuracy(self) -> float:
        return float(np.trace(self.confusion)) / self.total if self.total else 0.0

    def table(self) -> str:
        width = max(len(e) for e in EXPRESSIONS) + 2
        lines = ["shown \\ recognised".ljust(20) + "".join(e.rjust(width) for e in EXPRESSIONS)]
        for i, expression in enumerate(EXPRESSIONS):
            lines.append(expression.ljust(20) + "".join(str(int(v)).rjust(width) for v in self.confusion[i]))
        lines.append(f"no face: {self.no_face}   correct: {np.trace(self.confusion)}/{self.total} "
                     f"= {100 * self.accuracy:.1f}%")
        return "\n".join(lines)


def calibrate_synthetic(identity: FaceIdentity, rng: np.random.Generator, frames: int = 10,
                        motion: float = 0.3, noise: float = 0.5,
                        tracker: StickerTracker | None = None) -> Prototypes:
    """Prototypes for a simulated user, averaged from `frames` tracked renders of each expression."""
    tracker = tracker or StickerTracker()
    points = {}
    for expression in EXPRESSIONS:
        samples = []
        while len(samples) < frames:
            image, _ = render({expression: 1.0}, random_scene(rng, motion=motion, noise=noise).with_(
                identity=identity), rng)
            tracker.reset()
            constellation = tracker.track(image)
            if constellation.complete:
                samples.append(constellation.points)
        points[expression] = np.mean(samples, axis=0)
    return Prototypes(points=points, user="synthetic", source="calibrate_synthetic",
                      frames={e: frames for e in EXPRESSIONS})


def evaluate(prototypes: Prototypes, identity: FaceIdentity, rng: np.random.Generator, per_expression: int = 50,
             motion: float = 1.0, noise: float = 1.0, weights=DEFAULT_WEIGHTS, temperature: float = 0.03,
             tracker_settings: TrackerSettings | None = None, scene: FaceScene | None = None) -> AccuracyResult:
    """Balanced test: `per_expression` fresh renders of each pure expression, each frame tracked cold."""
    tracker = StickerTracker(tracker_settings)
    recognizer = Recognizer(prototypes, weights, temperature)
    confusion = np.zeros((len(EXPRESSIONS), len(EXPRESSIONS)), int)
    no_face = 0
    for n in range(per_expression * len(EXPRESSIONS)):
        shown = n % len(EXPRESSIONS)
        image, _ = render({EXPRESSIONS[shown]: 1.0},
                          random_scene(rng, base=scene, motion=motion, noise=noise).with_(identity=identity), rng)
        tracker.reset()  # every frame on its own: no help from the previous one
        reading = recognizer.recognise(tracker.track(image))
        if not reading.found:
            no_face += 1
            continue
        confusion[shown, EXPRESSIONS.index(reading.dominant)] += 1
    return AccuracyResult(confusion, no_face)
