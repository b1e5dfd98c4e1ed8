"""Accuracy of the recognition chain on rendered faces: calibrate on some frames, test on others.

A simulated user (a random `FaceIdentity`) is calibrated exactly as a person would be (frames of each
expression averaged into prototypes, through the real tracker), then tested on fresh renders with their
own head motion, lighting, blur and noise. Calibration and test frames come from different random draws,
so no test frame was seen during calibration. Used by bench/recognition_accuracy.py and its test.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rig.messages import EXPRESSIONS
from rig.recognition.prototypes import Prototypes
from rig.recognition.recognizer import DEFAULT_TEMPERATURE, DEFAULT_WEIGHTS, Recognizer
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
        lines.append(
            f"no face: {self.no_face}   correct: {np.trace(self.confusion)}/{self.total} = {100 * self.accuracy:.1f}%"
        )
        return "\n".join(lines)


Renderer = Callable[[str, np.random.Generator], np.ndarray]  # (expression, rng) -> a fresh BGR frame


def calibrate_renders(render_expression: Renderer, tracker, rng: np.random.Generator, frames: int = 10) -> Prototypes:
    """Prototypes averaged from `frames` completely tracked renders of each expression (each tracked cold)."""
    points = {}
    for expression in EXPRESSIONS:
        samples: list[np.ndarray] = []
        while len(samples) < frames:
            tracker.reset()
            constellation = tracker.track(render_expression(expression, rng))
            if constellation.complete:
                samples.append(constellation.points)
        points[expression] = np.mean(samples, axis=0)
    return Prototypes(
        points=points, user="synthetic", source="calibrate_renders", frames={e: frames for e in EXPRESSIONS}
    )


def evaluate_renders(
    prototypes: Prototypes,
    render_expression: Renderer,
    tracker,
    rng: np.random.Generator,
    per_expression: int = 50,
    weights=DEFAULT_WEIGHTS,
    temperature: float = DEFAULT_TEMPERATURE,
    cold: bool = True,
) -> AccuracyResult:
    """Balanced test: `per_expression` fresh renders of each pure expression (`cold`: each tracked on its own,
    no help from the previous frame)."""
    recognizer = Recognizer(prototypes, weights, temperature)
    confusion = np.zeros((len(EXPRESSIONS), len(EXPRESSIONS)), int)
    no_face = 0
    for n in range(per_expression * len(EXPRESSIONS)):
        shown = n % len(EXPRESSIONS)
        image = render_expression(EXPRESSIONS[shown], rng)
        if cold:
            tracker.reset()
        reading = recognizer.recognise(tracker.track(image))
        if not reading.found:
            no_face += 1
            continue
        confusion[shown, EXPRESSIONS.index(reading.dominant)] += 1
    return AccuracyResult(confusion, no_face)


def sticker_renderer(identity: FaceIdentity, motion: float, noise: float, scene: FaceScene | None = None) -> Renderer:
    def render_expression(expression: str, rng: np.random.Generator) -> np.ndarray:
        scene_ = random_scene(rng, base=scene, motion=motion, noise=noise).with_(identity=identity)
        return render({expression: 1.0}, scene_, rng)[0]

    return render_expression


def calibrate_synthetic(
    identity: FaceIdentity,
    rng: np.random.Generator,
    frames: int = 10,
    motion: float = 0.3,
    noise: float = 0.5,
    tracker: StickerTracker | None = None,
) -> Prototypes:
    """Prototypes for a simulated user, averaged from `frames` tracked renders of each expression."""
    return calibrate_renders(sticker_renderer(identity, motion, noise), tracker or StickerTracker(), rng, frames)


def evaluate(
    prototypes: Prototypes,
    identity: FaceIdentity,
    rng: np.random.Generator,
    per_expression: int = 50,
    motion: float = 1.0,
    noise: float = 1.0,
    weights=DEFAULT_WEIGHTS,
    temperature: float = DEFAULT_TEMPERATURE,
    tracker_settings: TrackerSettings | None = None,
    scene: FaceScene | None = None,
) -> AccuracyResult:
    """Balanced test on the rendered sticker face, every frame tracked cold."""
    return evaluate_renders(
        prototypes,
        sticker_renderer(identity, motion, noise, scene),
        StickerTracker(tracker_settings),
        rng,
        per_expression,
        weights,
        temperature,
    )


# --- a video with cuts and jumps (the markerless tracker's presence check) -------------------------------


@dataclass
class SequenceResult:
    """A sequence tracked frame after frame, as the camera does."""

    face_frames: int
    correct: int  # face frames whose dominant expression is the one shown
    face_missed: int  # face frames reported as no face
    no_face_frames: int
    no_face_read: int  # frames without a face reported as a face (so as an expression): the target is 0
    cpu_ms_per_frame: float  # process CPU time per tracked frame (tracking and recognition)
    detections: int

    def line(self) -> str:
        return (
            f"face frames {self.correct}/{self.face_frames} correct ({100 * self.correct / self.face_frames:.1f}%, "
            f"{self.face_missed} reported as no face); no-face frames read as a face: {self.no_face_read} of "
            f"{self.no_face_frames}; CPU {self.cpu_ms_per_frame:.2f} ms a frame; {self.detections} detections"
        )


def cuts_and_jumps(
    render_face: Callable[[str, FaceScene, np.random.Generator], np.ndarray],
    no_face: Callable[[np.random.Generator], np.ndarray],
    rng: np.random.Generator,
    segments: int = 12,
    per_segment: int = 25,
    cut_frames: int = 10,
    base: FaceScene | None = None,
) -> list[tuple[np.ndarray, str | None]]:
    """(frame, expression shown or None) in order: `segments` runs of about `per_segment` frames (+-5, so
    cuts and jumps do not fall on the detector's period) of one expression with a slowly moving head, each
    starting at a new random place (a sudden jump), and after every other run a cut to `cut_frames` frames
    without a face."""
    frames: list[tuple[np.ndarray, str | None]] = []
    for k in range(segments):
        expression = EXPRESSIONS[int(rng.integers(len(EXPRESSIONS)))]
        start = random_scene(rng, base=base, motion=1.0, noise=0.0)  # the jump
        for n in range(per_segment + int(rng.integers(-5, 6))):
            scene = start.with_(
                center=(start.center[0] + 1.5 * n, start.center[1] + 0.5 * np.sin(n / 4)),
                roll_deg=start.roll_deg + 0.2 * n,
                noise_sigma=3.0,
            )
            frames.append((render_face(expression, scene, rng), expression))
        if k % 2 == 1:
            frames += [(no_face(rng), None) for _ in range(cut_frames)]
    return frames


def evaluate_sequence(
    prototypes: Prototypes,
    frames: list[tuple[np.ndarray, str | None]],
    tracker,
    weights=DEFAULT_WEIGHTS,
    temperature: float = DEFAULT_TEMPERATURE,
) -> SequenceResult:
    recognizer = Recognizer(prototypes, weights, temperature)
    tracker.reset()
    before = getattr(tracker, "detections", 0)
    correct = missed = read = 0
    cpu = 0.0
    for image, shown in frames:
        t0 = time.process_time()
        reading = recognizer.recognise(tracker.track(image))
        cpu += time.process_time() - t0
        if shown is None:
            read += reading.found
        elif not reading.found:
            missed += 1
        else:
            correct += reading.dominant == shown
    faces = sum(shown is not None for _, shown in frames)
    return SequenceResult(
        faces,
        correct,
        missed,
        len(frames) - faces,
        read,
        1000 * cpu / len(frames),
        getattr(tracker, "detections", 0) - before,
    )
