"""Paired tables of the offline teaching experiment (bench/teach_offline.py --out DIR).

    .venv/bin/python bench/teach_report.py DIR

Decided before the results were seen: pairs are run k of each arm (same seed); the statistic is the
geometric mean over pairs of (arm's mean steps per trial / the other arm's) over trials 1-100 (primary),
20-30 (the window of a-policy) and 31-100 (after it), with a bootstrap 95% CI, the number of pairs in which
the first arm needed fewer steps and a two-sided paired Wilcoxon p (rig/experiment/analysis.py). Comparisons:
face vs non-social, wire vs non-social, face vs wire. Then the confusion matrix of the valence the parent
meant against what the child read, over the face arm's paced steps.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

from rig.experiment.analysis import paired_window

WINDOWS = {"trials 1-100": (1, 100), "window 20-30": (20, 30), "after 31-100": (31, 100)}
COMPARISONS = (("face", "non-social"), ("wire", "non-social"), ("face", "wire"))


def matrices(path: Path, runs: int, trials: int) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    with open(path) as f:
        for row in csv.DictReader(f):
            m = out.setdefault(row["arm"], np.full((runs, trials), np.nan))
            m[int(row["run"]), int(row["trial"]) - 1] = float(row["steps"])
    return out


def curves(steps: dict[str, np.ndarray], out: Path, meta: dict) -> None:
    """Mean steps per trial over runs, moving average of 6 trials (as docs/design.md's curves), log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rig.experiment.analysis import moving_average

    fig, ax = plt.subplots(figsize=(7, 3.6))
    for arm, m in steps.items():
        ax.plot(np.arange(1, m.shape[1] + 1), moving_average(np.nanmean(m, axis=0)), label=arm)
    ax.axvspan(20, 30, color="0.9", label="window (20-30)")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel("steps to food (mean over runs)")
    ax.set_title(f"child taught by the parent: {meta['runs']} pairs, setting {meta['setting']}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    directory = Path(argv[0])
    plot = Path(argv[argv.index("--plot") + 1]) if "--plot" in argv else None
    done = directory / "result.json"
    # a run still going (or stopped) has no result.json yet: report the trials its rows hold
    meta = (
        json.loads(done.read_text())
        if done.exists()
        else {
            "runs": 20,
            "trials": 100,
            "setting": "a-policy",
            "parent": "?",
            "seconds": float("nan"),
            "confusion": [],
            "wire_meant": {},
        }
    )
    steps = matrices(directory / "trials.csv", meta["runs"], meta["trials"])
    reached = min(int((~np.isnan(m)).sum(axis=1).min()) for m in steps.values())
    print(
        f"{meta['runs']} pairs, trials 1-{meta['trials']}, child setting {meta['setting']}, parent "
        f"{meta['parent']}, {meta['seconds']:.0f} s"
        + ("" if done.exists() else f"; PARTIAL: every run has reached trial {reached}, later trials are missing")
        + "\n"
    )
    print("| comparison | trials | pairs | ratio (geometric mean) | 95% CI | first arm better | p (Wilcoxon) |")
    print("|---|---|---|---|---|---|---|")
    for first, second in COMPARISONS:
        for name, trials in WINDOWS.items():
            if trials[0] > reached:
                continue
            w = paired_window(name, steps[first], steps[second], (trials[0], min(trials[1], reached)), None)
            name = f"{name} (to {reached})" if trials[1] > reached else name
            p = "-" if w.p_paired is None else f"{w.p_paired:.3g}"
            print(
                f"| {first} / {second} | {name} | {w.pairs} | {w.ratio:.3f} | {w.ci_low:.3f}-{w.ci_high:.3f} | "
                f"{w.better}/{w.pairs} | {p} |"
            )
    if plot is not None:
        curves(steps, plot, meta)
    means = {arm: np.nanmean(m[:, 19:30]) for arm, m in steps.items()}
    print("\nmean steps per trial in the window (20-30): " + ", ".join(f"{a} {v:.0f}" for a, v in means.items()))
    confusion = {(m, r): n for m, r, n in meta["confusion"]}
    reads = ["neutral", "happy", "fear", "no face"]
    total = sum(confusion.values())
    print(f"\nface arm, {total} paced steps: the valence the parent meant (rows) and what the child read (columns)\n")
    print("| meant \\ read | " + " | ".join(reads) + " | agreement |")
    print("|---|" + "---|" * (len(reads) + 1))
    for m in ("neutral", "happy", "fear"):
        row = [confusion.get((m, r), 0) for r in reads]
        share = row[reads.index(m)] / sum(row) if sum(row) else float("nan")
        print(f"| {m} | " + " | ".join(str(n) for n in row) + f" | {share:.1%} |")
    agree = sum(confusion.get((m, m), 0) for m in ("neutral", "happy", "fear"))
    print(
        f"\noverall agreement {agree}/{total} = {agree / max(total, 1):.1%}; wire arm meant "
        f"{meta['wire_meant']} over its paced steps"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
