"""Markerless (landmarks) recognition accuracy on a real photograph warped to happy- and fear-like geometry.

The face is skimage's astronaut() (rig/recognition/photo_face.py): neutral is the photograph itself,
happy and fear move its landmarks by action-unit-like offsets (lip corners up and out; brows up and
together, mouth stretched, jaw dropped) at --amplitude times the full offsets, and the image is warped so
they land there. Calibration: --calibration-frames renders per expression with calm head motion
(--calibration-motion) drawn from --calibration-seed. Test: --per-expression fresh renders per
expression from --seed (a different draw: no test frame was used for calibration) with head motion
(translation +-60/+-40 px, roll +-15 deg, yaw and pitch +-10 deg as foreshortening, scale +-20 %), light
(gain, side gradient), blur and pixel noise, each frame tracked cold (a fresh detection). Prints the
confusion matrix with the calibrated and with the built-in prototypes.

This is NOT accuracy on real people's expressions: one face, geometric warps, no real muscles or skin.

`--cuts`: instead, a video tracked frame after frame as the camera does (`camera.landmark_detect_every`
from --detect-every): 12 runs of 25 frames of one expression, each run starting at a new random head
position (a sudden jump), with a cut to 10 frames without a face (the photograph's lower part: the suit,
no face) after every other run (300 face frames, 60 without). It prints, with the presence check on and
off, the face frames recognised correctly, the no-face frames read as a face (target 0) and the process
CPU time per frame.

    .venv/bin/python bench/landmarks_accuracy.py --per-expression 50
    .venv/bin/python bench/landmarks_accuracy.py --per-expression 50 --amplitude 0.5
    .venv/bin/python bench/landmarks_accuracy.py --cuts
"""

from __future__ import annotations

import argparse
import sys

import cv2
import numpy as np

from rig.recognition.evaluation import calibrate_renders, cuts_and_jumps, evaluate_renders, evaluate_sequence
from rig.recognition.landmarks import LandmarkTracker
from rig.recognition.photo_face import no_face_frame, render_photo
from rig.recognition.prototypes import Prototypes
from rig.recognition.synthetic import random_scene


def renderer(motion: float, noise: float, amplitude: float):
    def render_expression(expression: str, rng: np.random.Generator) -> np.ndarray:
        return render_photo({expression: 1.0}, random_scene(rng, motion=motion, noise=noise), rng, amplitude)

    return render_expression


def cuts(args, calibrated) -> None:
    frames = cuts_and_jumps(
        lambda e, scene, rng: render_photo({e: 1.0}, scene, rng, args.amplitude),
        no_face_frame,
        np.random.default_rng(args.seed),
    )
    print(
        f"\nlandmarks tracker on a video with cuts and jumps ({len(frames)} frames, seed {args.seed}), "
        f"detector every {args.detect_every} frames, calibrated prototypes:"
    )
    for check in (False, True):
        tracker = LandmarkTracker(detect_every=args.detect_every, check_presence=check)
        result = evaluate_sequence(calibrated, frames, tracker)
        extra = f" ({tracker.presence_detections} asked by the check)" if check else ""
        print(f"  presence check {'on ' if check else 'off'}: {result.line()}{extra}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--per-expression", type=int, default=50)
    parser.add_argument("--calibration-frames", type=int, default=10)
    parser.add_argument("--calibration-motion", type=float, default=0.3)
    parser.add_argument("--motion", type=float, default=1.0)
    parser.add_argument("--noise", type=float, default=1.0)
    parser.add_argument("--amplitude", type=float, default=1.0, help="expression strength (1 = full offsets)")
    parser.add_argument("--calibration-seed", type=int, default=11)
    parser.add_argument("--seed", type=int, default=2027)
    parser.add_argument("--cuts", action="store_true", help="the video with cuts and jumps (see above)")
    parser.add_argument("--detect-every", type=int, default=10, help="--cuts: the detector every N frames")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    tracker = LandmarkTracker(detect_every=1)
    calibrated = calibrate_renders(
        renderer(args.calibration_motion, 0.5, args.amplitude),
        tracker,
        np.random.default_rng(args.calibration_seed),
        args.calibration_frames,
    )
    if args.cuts:
        cuts(args, calibrated)
        return 0
    for name, prototypes in (("calibrated", calibrated), ("built-in (sticker geometry)", Prototypes.built_in())):
        result = evaluate_renders(
            prototypes,
            renderer(args.motion, args.noise, args.amplitude),
            tracker,
            np.random.default_rng(args.seed),
            args.per_expression,
        )
        print(
            f"\nlandmarks tracker, {name} prototypes: astronaut photograph warped at amplitude {args.amplitude}, "
            f"{args.per_expression} frames per expression, motion {args.motion}, noise {args.noise}, "
            f"calibration {args.calibration_frames} frames per expression (seed {args.calibration_seed}), "
            f"test seed {args.seed}:"
        )
        print(result.table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
