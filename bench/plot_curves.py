"""Plot mean steps per trial (over runs, moving average of 6 trials) from bench/variants.py --csv files.

.venv/bin/python bench/plot_curves.py /tmp/final.csv --out docs/learner_curves.png
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("csv", nargs="+")
    parser.add_argument("--out", default="docs/learner_curves.png")
    parser.add_argument("--variants", nargs="*", default=None, help="only these variant names")
    parser.add_argument("--smooth", type=int, default=6)
    parser.add_argument(
        "--label",
        action="append",
        default=[],
        metavar="NAME=LABEL",
        help="legend label for a variant name (repeatable)",
    )
    args = parser.parse_args(argv)
    labels = {}
    for item in args.label:
        name, _, label = item.rpartition("=")
        labels[name] = label
    steps = defaultdict(lambda: defaultdict(dict))
    for path in args.csv:
        with open(path) as f:
            for row in csv.DictReader(f):
                steps[row["variant"]][int(row["run"])][int(row["trial"])] = int(row["steps"])
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, runs in steps.items():
        if args.variants and name not in args.variants:
            continue
        table = np.array([[r[t] for t in sorted(r)] for r in runs.values()])
        mean = table.mean(axis=0)
        kernel = np.ones(args.smooth) / args.smooth
        smooth = np.convolve(mean, kernel, mode="valid")
        trials = np.arange(args.smooth, len(mean) + 1)
        ax.plot(trials, smooth, label=f"{labels.get(name, name)} ({len(runs)} runs)")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel(f"mean steps per trial (moving average of {args.smooth})")
    ax.set_title("Reference maze, non-social, cap 5000")
    ax.axhline(66, color="grey", lw=0.8, ls=":", label="optimum (about 66)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
