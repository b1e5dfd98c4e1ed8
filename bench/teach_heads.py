"""The rendered head for the literature PAD emotions (rig/head/pad.py) and the parent's joy and fear, and
what the child's recogniser (calibrated on the head) reads on each: a first validation of the PAD mapping.

    .venv/bin/python bench/teach_heads.py --out docs/teaching_heads.png --frames 40

Each emotion is filmed `--frames` times by the head camera with the default sway, light and noise
(camera.synthetic_motion / synthetic_noise); the table gives the share of frames read as neutral, happy and
fear, and the mean distance to each prototype. The picture shows one clean frame of each.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from rig.config import load_config
from rig.head.pad import EMOTIONS, pad_to_pose
from rig.recognition.head_render import render_head
from rig.recognition.from_config import make_recognizer, tracker_settings
from rig.recognition.prototypes import CalibrationStore
from rig.recognition.tracking import StickerTracker
from rig.teach.offline import calibrate_on_head, head_source
from rig.emotion.tdrl import pure_emotion


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("docs/teaching_heads.png"))
    parser.add_argument("--frames", type=int, default=40)
    args = parser.parse_args(argv)
    cfg = load_config(None, [])
    with tempfile.TemporaryDirectory() as directory:
        prototypes = calibrate_on_head(cfg.camera, CalibrationStore(directory))
    recognizer = make_recognizer(cfg.camera, prototypes)
    shown = {
        "neutral": (0.0, 0.0, 0.0),
        **EMOTIONS,
        "parent joy": pure_emotion("joy"),
        "parent fear": pure_emotion("fear"),
    }
    tiles = []
    print("| shown | P, A, D | read neutral | read happy | read fear | no face |")
    print("|---|---|---|---|---|---|")
    for k, (name, pad) in enumerate(shown.items()):
        pose = pad_to_pose(*pad)
        source, tracker = head_source(cfg.camera, seed=k), StickerTracker(tracker_settings(cfg.camera, prototypes))
        reads = Counter()
        for i in range(args.frames):
            frame = source.film(pose.joints, pose.rgb, t=0.37 * i)
            reading = recognizer.recognise(tracker.track(frame.image))
            reads[reading.dominant if reading.found else "no face"] += 1
        share = {e: reads[e] / args.frames for e in ("neutral", "happy", "fear", "no face")}
        print(
            f"| {name} | {pad[0]:+.2f}, {pad[1]:+.2f}, {pad[2]:+.2f} | {share['neutral']:.0%} | "
            f"{share['happy']:.0%} | {share['fear']:.0%} | {share['no face']:.0%} |"
        )
        image, _ = render_head(pose.joints, pose.rgb, rng=np.random.default_rng(0))
        tile = cv2.resize(image[60:440, 120:520], (240, 228), interpolation=cv2.INTER_AREA)
        dominant = max(("neutral", "happy", "fear"), key=lambda e: share[e])
        for y, text in ((18, name), (218, f"read {dominant} {share[dominant]:.0%}")):
            cv2.putText(tile, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    rows = [np.hstack(tiles[i : i + 3]) for i in range(0, len(tiles), 3)]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), np.vstack(rows))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
