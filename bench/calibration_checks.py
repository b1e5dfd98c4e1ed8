"""What the calibration checks see: spread, drift and separation of clean captures and of captures that
straddle two expressions, for the sticker tracker (rendered simulated users) and the landmarks tracker
(the warped astronaut photograph). The defaults of camera.calibration_max_spread / _max_drift /
_min_separation (rig/recognition/capture_quality.py) were chosen between the two groups on seeds 1-2
(spread, separation) and 3-5 (drift); --seeds picks others to confirm on.

    .venv/bin/python bench/calibration_checks.py --seeds 6 7 8
"""

from __future__ import annotations

import argparse
import sys

import cv2
import numpy as np

from rig.messages import EXPRESSIONS
from rig.recognition.capture_quality import CaptureLimits, capture_problem, separation_problem, summarise
from rig.recognition.evaluation import sticker_renderer
from rig.recognition.landmarks import LandmarkTracker
from rig.recognition.photo_face import render_photo
from rig.recognition.recognizer import DEFAULT_WEIGHTS, weighted_distance
from rig.recognition.synthetic import FaceIdentity, random_scene
from rig.recognition.tracking import StickerTracker


def samples(render_expression, tracker, expressions, rng) -> list[np.ndarray]:
    out = []
    for expression in expressions:
        while True:
            c = tracker.track(render_expression(expression, rng))
            if c.complete:
                out.append(c.points)
                break
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[6, 7, 8])
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--motion", type=float, default=0.3, help="head motion while calibrating")
    parser.add_argument("--noise", type=float, default=0.5)
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    limits, w = CaptureLimits(), DEFAULT_WEIGHTS
    print(f"limits: {limits}")
    trackers = {
        "stickers": (
            StickerTracker(),
            lambda seed: sticker_renderer(FaceIdentity.random(seed), args.motion, args.noise),
        ),
        "landmarks": (
            LandmarkTracker(detect_every=1),
            lambda seed: (
                lambda e, rng: render_photo({e: 1.0}, random_scene(rng, motion=args.motion, noise=args.noise), rng)
            ),
        ),
    }
    half = args.frames // 2
    for name, (tracker, make) in trackers.items():
        for seed in args.seeds:
            rng, render_expression = np.random.default_rng(seed), make(seed)
            clean = {
                e: summarise(e, samples(render_expression, tracker, [e] * args.frames, rng), args.frames, w)
                for e in EXPRESSIONS
            }
            straddle = summarise(
                "happy",
                samples(render_expression, tracker, ["neutral"] * half + ["happy"] * (args.frames - half), rng),
                args.frames,
                w,
            )
            separations = {
                f"{a}-{b}": weighted_distance(clean[a].prototype, clean[b].prototype, w)
                for a, b in (("neutral", "happy"), ("neutral", "fear"), ("happy", "fear"))
            }
            refused_clean = [e for e, c in clean.items() if capture_problem(c, limits)] or (
                [separation_problem(clean, limits, w)[0]] if separation_problem(clean, limits, w) else []
            )
            print(
                f"{name:9} seed {seed}: clean spread "
                + " ".join(f"{c.spread:.3f}" for c in clean.values())
                + "  drift "
                + " ".join(f"{c.drift:.3f}" for c in clean.values())
                + "  separation "
                + " ".join(f"{k} {v:.3f}" for k, v in separations.items())
                + f" | straddling: spread {straddle.spread:.3f} drift {straddle.drift:.3f}"
                + f" | refused: clean {refused_clean or 'none'}, straddling "
                + ("yes" if capture_problem(straddle, limits) else "NO")
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
