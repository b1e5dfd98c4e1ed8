"""`earl recognise VIDEO --out FILE.csv`: recognise the expression on every frame of a recorded video.

Every frame is processed, in order, as fast as it goes (rig/recognition/offline.py); the same video,
config and calibration give identical output. One row per frame: `frame` (from 0), `time_s` (frame /
the file's frame rate), `face_found`, the intensities `neutral`, `happy`, `fear`, `dominant`,
`confidence` (fraction of the 9 points tracked), `missing` (untracked points, space-separated), and per
point `<name>_x`, `<name>_y` (image pixels) and `<name>_nx`, `<name>_ny` (normalised, what the
recognizer compares), empty where not tracked. `.parquet` writes Parquet instead of CSV.
The tracker (`camera.tracker`) and the user's calibration (`--user`, default `camera.user`) are the
camera's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2

from rig.config import ConfigError, add_config_arguments
from rig.recognition.from_config import config_for_user, load_prototypes, make_recognizer, make_tracker
from rig.recognition.offline import VideoError, recognise_video, write_table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="earl recognise", description=__doc__.split("\n\n")[0])
    parser.add_argument("video", help="a video file OpenCV can decode")
    parser.add_argument("--out", required=True, type=Path, help="output table: FILE.csv or FILE.parquet")
    parser.add_argument("--user", help="whose calibration (default: camera.user)")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    try:
        cfg, user = config_for_user(args)
    except (ConfigError, ValueError) as e:
        print(f"earl recognise: {e}", file=sys.stderr)
        return 2
    if args.out.suffix not in (".csv", ".parquet"):
        print(f"earl recognise: --out {args.out} must end in .csv or .parquet", file=sys.stderr)
        return 2
    cv2.setNumThreads(1)  # same results and the same single core as the live camera
    prototypes, problem = load_prototypes(cfg.camera, user)
    if problem:
        print(f"warning: {problem}; using the built-in prototypes", file=sys.stderr)
    elif prototypes.user is None:
        print(f"warning: no calibration for {user!r}; using the built-in prototypes (an average face)", file=sys.stderr)
    tracker = make_tracker(cfg.camera, prototypes)
    try:
        count = write_table(recognise_video(args.video, tracker, make_recognizer(cfg.camera, prototypes)), args.out)
    except VideoError as e:
        print(f"earl recognise: {e}", file=sys.stderr)
        return 1
    print(f"{count} frames recognised ({cfg.camera.tracker} tracker, {prototypes.source} prototypes) -> {args.out}")
    return 0 if count else 1
