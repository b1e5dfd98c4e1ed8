"""Sticker tracker robustness: one sticker covered for 3 s, a sticker-sized distractor with head jumps,
and JPEG-compressed video (with and without the per-user sticker colour learnt at calibration).

covered: for each simulated user and each of the 9 stickers, a 30 fps sequence: 1 s with every sticker
  visible, then 3 s (90 frames) with that sticker covered by a skin-coloured disc while the head sways
  (+-40/+-20 px, roll +-10 deg, scale +-10 %) and the expression changes every second (neutral, happy,
  fear). Counted: covered frames whose dominant expression is the one shown (no face = wrong).
distractor: every frame a fresh random head pose (the accuracy benchmark's range: jumps of up to
  120 px between frames) plus one sticker-sized blue disc at a random place more than 200 px from every
  sticker; the tracker keeps its history (as live). Counted: frames correct.
jpeg: the accuracy benchmark's test (fresh random scenes) with every frame JPEG-compressed at --quality,
  for stickers printed at hue --jpeg-hue; calibration frames are compressed the same way. Compared:
  the configured hue (110 +- 15) and the hue measured at calibration (saved with the prototypes).
Calibrated prototypes come from calibration renders of each user (calibrate_synthetic, other draws).

    .venv/bin/python bench/sticker_robustness.py --users 4
"""

from __future__ import annotations

import argparse
import sys
import time

import cv2
import numpy as np

from rig.messages import EXPRESSIONS
from rig.recognition.calibration import CalibrationSession
from rig.recognition.evaluation import AccuracyResult, calibrate_synthetic, evaluate_renders
from rig.recognition.face_geometry import POINT_NAMES
from rig.recognition.prototypes import CalibrationStore
from rig.recognition.recognizer import Recognizer
from rig.recognition.synthetic import STICKER_RADIUS, SKIN_BGR, FaceIdentity, FaceScene, random_scene, render
from rig.recognition.tracking import StickerTracker, TrackerSettings


def covered_sequence(identity: FaceIdentity, sticker: int, recognizer: Recognizer, rng) -> tuple[int, int, int]:
    """(correct, found, total) over the 90 covered frames."""
    tracker = StickerTracker()
    correct = found = 0
    for n in range(120):
        t = n / 30
        expression = EXPRESSIONS[(n // 30) % 3]
        scene = FaceScene(
            center=(320 + 40 * np.sin(t), 250 + 20 * np.sin(1.3 * t)),
            roll_deg=10 * np.sin(0.8 * t),
            scale=1 + 0.1 * np.sin(0.5 * t),
            noise_sigma=3,
            identity=identity,
        )
        image, true = render({expression: 1.0}, scene, rng)
        if n >= 30:
            x, y = true[sticker]
            cv2.circle(image, (round(x), round(y)), int(STICKER_RADIUS * scene.scale + 3), SKIN_BGR, -1)
        reading = recognizer.recognise(tracker.track(image))
        if n >= 30:
            found += reading.found
            correct += reading.found and reading.dominant == expression
    return correct, found, 90


def distractor_frames(identity: FaceIdentity, recognizer: Recognizer, rng, frames: int = 150) -> int:
    tracker = StickerTracker()
    correct = 0
    for n in range(frames):
        expression = EXPRESSIONS[n % 3]
        image, true = render({expression: 1.0}, random_scene(rng).with_(identity=identity), rng)
        while True:  # somewhere off the face
            spot = rng.uniform((20, 20), (620, 460))
            if np.hypot(*(true - spot).T).min() > 200:
                break
        cv2.circle(image, (round(spot[0]), round(spot[1])), int(STICKER_RADIUS), (255, 60, 20), -1, cv2.LINE_AA)
        reading = recognizer.recognise(tracker.track(image))
        correct += reading.found and reading.dominant == expression
    return correct


def jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    return cv2.imdecode(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])[1], cv2.IMREAD_COLOR)


def jpeg_accuracy(
    identity: FaceIdentity, hue: int, quality: int, per_expression: int, rng, store_dir: str
) -> tuple[AccuracyResult, AccuracyResult, float | None, float]:
    """(configured hue, learnt hue, learnt hue value, median hue of the compressed sticker pixels)."""

    def render_jpeg(expression: str, rng_, motion=1.0, noise=1.0) -> np.ndarray:
        scene = random_scene(rng_, motion=motion, noise=noise).with_(identity=identity, sticker_hue=hue)
        return jpeg(render({expression: 1.0}, scene, rng_)[0], quality)

    # The calibration wizard, as live: calm head, every frame compressed, colour learnt.
    settings = TrackerSettings()
    session = CalibrationSession(
        "jpeg", CalibrationStore(store_dir), frames_per_expression=10, settle_seconds=0.0, stickers=settings
    )
    tracker = StickerTracker(settings)
    while session.active:
        session.capture()
        for _ in range(200):
            if not session.capturing:
                break
            image = render_jpeg(session.expression, rng, motion=0.3, noise=0.5)
            session.feed(tracker.track(image), time.time(), image)
        else:
            break
    prototypes = session.result
    if prototypes is None:
        raise RuntimeError(f"calibration on JPEG frames failed: {session.error}")
    plain = evaluate_renders(prototypes, render_jpeg, StickerTracker(settings), rng, per_expression)
    learnt_settings = TrackerSettings(sticker_hue=int(round(prototypes.sticker_hue)) % 180)
    learnt = evaluate_renders(prototypes, render_jpeg, StickerTracker(learnt_settings), rng, per_expression)
    image, true = render({"neutral": 1.0}, FaceScene(identity=identity, sticker_hue=hue), rng)
    hsv = cv2.cvtColor(jpeg(image, quality), cv2.COLOR_BGR2HSV)
    pixels = np.concatenate([hsv[int(y) - 2 : int(y) + 3, int(x) - 2 : int(x) + 3, 0].ravel() for x, y in true])
    return plain, learnt, prototypes.sticker_hue, float(np.median(pixels))


def add(a: AccuracyResult | None, b: AccuracyResult) -> AccuracyResult:
    return b if a is None else AccuracyResult(a.confusion + b.confusion, a.no_face + b.no_face)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--users", type=int, default=4)
    parser.add_argument("--seed", type=int, default=2028)
    parser.add_argument("--quality", type=int, default=50, help="JPEG quality of the compressed video")
    parser.add_argument("--jpeg-hue", type=int, default=124, help="the stickers' hue before compression")
    parser.add_argument("--per-expression", type=int, default=50)
    parser.add_argument("--store", default="/tmp/earl-bench-robustness", help="scratch calibration directory")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    rng = np.random.default_rng(args.seed)
    covered = np.zeros((len(POINT_NAMES), 3), int)
    distractor_correct = distractor_total = 0
    plain_total = learnt_total = None
    for user in range(args.users):
        identity = FaceIdentity.random(args.seed + user)
        recognizer = Recognizer(calibrate_synthetic(identity, rng))
        for sticker in range(len(POINT_NAMES)):
            covered[sticker] += covered_sequence(identity, sticker, recognizer, rng)
        distractor_correct += distractor_frames(identity, recognizer, rng)
        distractor_total += 150
        plain, learnt, learnt_hue, median_hue = jpeg_accuracy(
            identity, args.jpeg_hue, args.quality, args.per_expression, rng, args.store
        )
        plain_total, learnt_total = add(plain_total, plain), add(learnt_total, learnt)
        print(
            f"user {user}: jpeg q{args.quality}, stickers at hue {args.jpeg_hue}: compressed median hue "
            f"{median_hue:.0f}, learnt {learnt_hue}; configured hue {100 * plain.accuracy:.1f}%, "
            f"learnt hue {100 * learnt.accuracy:.1f}%",
            flush=True,
        )
    print(
        f"\none sticker covered for 3 s (90 frames at 30 fps, head swaying, expression changing every second), "
        f"{args.users} users x 9 stickers, calibrated prototypes:"
    )
    for name, (correct, found, total) in zip(POINT_NAMES, covered):
        print(f"  {name:16} correct {correct}/{total} = {100 * correct / total:.1f}%   face found {found}/{total}")
    correct, found, total = covered.sum(axis=0)
    print(f"  all: correct {correct}/{total} = {100 * correct / total:.1f}%   face found {found}/{total}")
    print(
        f"\nsticker-sized distractor + random head jumps (history kept): {distractor_correct}/{distractor_total} = "
        f"{100 * distractor_correct / distractor_total:.1f}% correct"
    )
    print(f"\nJPEG q{args.quality}, stickers at hue {args.jpeg_hue}, configured hue 110 +- 15:")
    print(plain_total.table())
    print("same frames, the hue learnt at calibration:")
    print(learnt_total.table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
