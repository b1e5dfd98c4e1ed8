"""The teaching experiment offline (docs/teaching.md): non-social vs face vs wire children, paired by seed.

    .venv/bin/python bench/teach_offline.py --parent PARENT.bin --out results/teach --runs 20 --trials 100

Writes <out>/trials.csv (arm, run, trial, steps, social_events) as trials finish, <out>/calibration/head.json
(the child's calibration on the head) and <out>/result.json (the confusion matrix of meant vs read
valence over the face arm's paced steps, the wire arm's meant valences, the run time). Prints progress.
`earl teach --report <out>` turns it into the paired tables.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

from rig.config import load_config
from rig.recognition.prototypes import CalibrationStore
from rig.settings import get_setting
from rig.teach.offline import calibrate_on_head, run_offline
from rig.teach.parent import load_parent
from rig.world.maze import load_maze


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--parent", required=True, help="the parent's checkpoint (a finished run)")
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1, help="base seed of the children's runs")
    parser.add_argument("--setting", default="a-policy", help="the taught children's setting (window, channel)")
    parser.add_argument("--config", default=None)
    args = parser.parse_args(argv)
    cfg = load_config(args.config, [])
    maze = load_maze(cfg.agent.maze)
    parent = load_parent(args.parent, maze)
    args.out.mkdir(parents=True, exist_ok=True)
    prototypes = calibrate_on_head(
        cfg.camera,
        CalibrationStore(args.out / "calibration"),
        params=dict(cfg.emotion.params) if cfg.emotion.model == "tdrl" else None,
    )
    started = time.monotonic()
    rows = open(args.out / "trials.csv", "w", newline="")
    writer = csv.writer(rows)
    writer.writerow(["arm", "run", "trial", "steps", "social_events"])

    def on_trial(arm, k, ended):
        writer.writerow([arm, k, ended.trial, ended.steps, ended.social_events])
        rows.flush()

    def progress(done, total):
        print(
            f"{done}/{total} runs done after {time.monotonic() - started:.0f} s (load {os.getloadavg()[0]:.1f})",
            flush=True,
        )

    result = run_offline(
        maze,
        parent,
        get_setting(args.setting),
        cfg.camera,
        runs=args.runs,
        trials=args.trials,
        base_seed=args.seed,
        prototypes=prototypes,
        progress=progress,
        on_trial=on_trial,
    )
    rows.close()
    (args.out / "result.json").write_text(
        json.dumps(
            {
                "parent": str(args.parent),
                "setting": args.setting,
                "runs": args.runs,
                "trials": args.trials,
                "seed": args.seed,
                "maze": cfg.agent.maze,
                "confusion": [[m, r, n] for (m, r), n in sorted(result.confusion.items())],
                "wire_meant": dict(result.wire_meant),
                "no_face": result.no_face,
                "seconds": round(result.seconds, 1),
                "load_at_end": os.getloadavg()[0],
            },
            indent=1,
        )
    )
    print(f"done in {result.seconds:.0f} s; {args.out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
