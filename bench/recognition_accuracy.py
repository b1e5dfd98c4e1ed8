"""Recognition accuracy on rendered faces not used for calibration, with noise and head motion.

For each simulated user (a random face shape and expression strength) the chain is calibrated on
--calibration-frames renders per expression, then tested on --per-expression fresh renders of each of
neutral / happy / fear with head motion (translation +-60 px, roll +-15 deg, yaw and pitch +-10 deg, scale
+-20 %), lighting (gain, side light), blur and pixel noise. Prints the confusion matrix (shown x
recognised) per user and overall, for the calibrated prototypes and for the built-in defaults.

    .venv/bin/python bench/recognition_accuracy.py --users 4 --per-expression 50
"""

from __future__ import annotations

import argparse
import sys

import cv2
import numpy as np

from rig.recognition.evaluation import AccuracyResult, calibrate_synthetic, evaluate
from rig.recognition.prototypes import Prototypes
from rig.recognition.synthetic import FaceIdentity


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--users", type=int, default=4)
    parser.add_argument("--per-expression", type=int, default=50)
    parser.add_argument("--calibration-frames", type=int, default=10)
    parser.add_argument("--motion", type=float, default=1.0, help="head-motion range (1 = the documented one)")
    parser.add_argument("--noise", type=float, default=1.0, help="noise/blur/lighting range (1 = documented)")
    parser.add_argument("--shape-sigma", type=float, default=4.0, help="face-shape spread between users (px)")
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    rng = np.random.default_rng(args.seed)
    totals = {"calibrated": None, "built-in": None}
    for user in range(args.users):
        identity = FaceIdentity.random(args.seed + user, shape_sigma=args.shape_sigma)
        calibrated = calibrate_synthetic(identity, rng, frames=args.calibration_frames)
        for name, prototypes in (("calibrated", calibrated), ("built-in", Prototypes.built_in())):
            result = evaluate(prototypes, identity, rng, args.per_expression, args.motion, args.noise)
            print(f"user {user} (amplitude {identity.amplitude:.2f}), {name} prototypes: {100 * result.accuracy:.1f}%")
            previous = totals[name]
            totals[name] = (
                result
                if previous is None
                else AccuracyResult(previous.confusion + result.confusion, previous.no_face + result.no_face)
            )
    for name, result in totals.items():
        print(
            f"\nall {args.users} users, {name} prototypes "
            f"({args.per_expression} faces per expression per user, motion {args.motion}, noise {args.noise}):"
        )
        print(result.table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
