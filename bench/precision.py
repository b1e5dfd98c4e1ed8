"""Does the CPU engine's float32 mode learn as float64 does? Two checks, both printed with their numbers.

    .venv/bin/python bench/precision.py                 # learning: 200 runs x 200 trials in each precision
    .venv/bin/python bench/precision.py --paired        # also the recommended paired experiment in each
    .venv/bin/python bench/precision.py --paired-only   # that alone
    .venv/bin/python bench/precision.py --runs 40 --trials 60 --window 41 60   # a shorter look

Learning: `--runs` non-social runs of the default variant (run k seeded k, 200 trials, cap 5000, the
reference maze) in float64 and in float32, run k against run k. Each run's mean steps over trials
`--window` (181-200) is compared with the project's own equivalence test (`rig.experiment.analysis`:
TOST with Wilcoxon signed-rank tests on the paired log-ratios) at a margin of +-5%: p below 0.05 means
float32's mean lies within 5% of float64's. The two precisions share the seeds but not the runs: rounding
differences grow until the runs take other paths (docs/learner.md), so pairing is by seed only.

--paired: the recommended paired experiment of docs/experiments.md (`earl reproduce --variant default
--pairs 40 --stop-after-trial 100 --arms ...`) in each precision, and whether every verdict is the same.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rig.agent.cpu_engine import CpuRunner
from rig.agent.specs import RunSpec
from rig.experiment.analysis import equivalence_p, paired_log_ratios
from rig.settings import get_setting
from rig.world.maze import load_maze

MARGIN = 0.05
PAIRED_ARMS = "non-social,a,b,c,a-policy,b-policy,c-policy-bias,c-nomodel"


def steps_matrix(runs: int, trials: int, precision: str) -> tuple[np.ndarray, float]:
    """(steps of run k in trial t, at [k, t - 1]; the wall seconds it took)."""
    setting = get_setting("non-social")
    runner = CpuRunner(
        load_maze("reference"),
        [RunSpec(setting, run=k, seed=k) for k in range(runs)],
        trials=trials,
        precision=precision,
    )
    steps = np.full((runs, trials), np.nan)
    started = time.perf_counter()
    while not runner.finished:
        for record in runner.advance(5000):
            steps[record.run, record.trial - 1] = record.steps
    return steps, time.perf_counter() - started


def learning(args: argparse.Namespace) -> None:
    first, last = args.window
    matrices = {}
    for precision in ("float64", "float32"):
        matrices[precision], seconds = steps_matrix(args.runs, args.trials, precision)
        window = matrices[precision][:, first - 1 : last]
        print(
            f"{precision}: {args.runs} runs x {args.trials} trials in {seconds:.0f} s wall "
            f"({int(np.nansum(matrices[precision])):,} agent-steps); mean steps in trials {first}-{last} "
            f"{np.nanmean(window):.1f} (run means: median {np.nanmedian(window.mean(axis=1)):.1f})"
        )
    d = paired_log_ratios(matrices["float32"], matrices["float64"], (first, last))
    p = equivalence_p(d, (1 - MARGIN, 1 + MARGIN))
    same = int(np.sum(d == 0))  # runs whose window means are equal in both (their paths may still differ)
    low, high = np.exp(np.percentile(d, [5, 95]))
    print(
        f"float32 / float64, trials {first}-{last}, {len(d)} seed pairs: ratio of means "
        f"{np.nanmean(matrices['float32'][:, first - 1 : last]) / np.nanmean(matrices['float64'][:, first - 1 : last]):.3f}, "
        f"geometric mean of the run ratios {np.exp(d.mean()):.3f} (5th-95th percentile of the run ratios "
        f"{low:.2f}-{high:.2f}; {same} runs with equal means); TOST at +-{MARGIN:.0%}: p = {p:.3g} -> "
        + ("equivalent" if p is not None and p < 0.05 else "NOT shown equivalent")
    )
    # Runs whose actions never parted count as pairs at ratio 1 and carry much of that p: the same test on
    # the runs that differ says whether those agree as well.
    differ = d[d != 0]
    if len(differ) >= 2:
        p_differ = equivalence_p(differ, (1 - MARGIN, 1 + MARGIN))
        print(
            f"  the {len(differ)} runs whose means differ: geometric mean of their ratios "
            f"{np.exp(differ.mean()):.3f}, TOST at +-{MARGIN:.0%}: p = {p_differ:.3g} -> "
            + ("equivalent" if p_differ is not None and p_differ < 0.05 else "NOT shown equivalent")
        )


def _verdict(window: dict | None) -> tuple:
    """(verdict, ratio, primary p, p Holm) of a summary.json window; ("",) where it was not tested."""
    if window is None:
        return ("",)
    p = window["p_equivalence"] if window["finding"] == 2 else window["p_paired"]
    return window["verdict"], window["ratio"], p, window["p_holm"]


def _said(verdict: tuple) -> str:
    if len(verdict) == 1:
        return "untested"
    name, ratio, p, holm = verdict
    return f"{name!r} (ratio {ratio:.3f}, p {p if p is None else f'{p:.3g}'}, p Holm {holm if holm is None else f'{holm:.3g}'})"


def paired(args: argparse.Namespace) -> None:
    from rig.experiment import reproduce

    verdicts = {}
    with tempfile.TemporaryDirectory() as tmp:
        for precision in ("float64", "float32"):
            out = Path(tmp) / precision
            started = time.perf_counter()
            status = reproduce.main(
                [
                    "--out",
                    str(out),
                    "--variant",
                    "default",
                    "--pairs",
                    "40",
                    "--stop-after-trial",
                    "100",
                    "--arms",
                    PAIRED_ARMS,
                    "--no-progress",
                    "--precision",
                    precision,
                ]
            )
            if status != 0:
                sys.exit(f"earl reproduce --precision {precision} exited with {status}")
            summary = json.loads((out / "summary.json").read_text())
            verdicts[precision] = {
                f"{arm} {window}": _verdict(w)
                for arm, a in summary["arms"].items()
                for window, w in a["windows"].items()
            }
            print(f"paired experiment, {precision}: {time.perf_counter() - started:.0f} s wall")
    changed = {
        k: (v, verdicts["float32"].get(k))
        for k, v in verdicts["float64"].items()
        if verdicts["float32"].get(k, ("",))[0] != v[0]
    }
    print(
        f"paired experiment: {len(verdicts['float64'])} arm-window verdicts, "
        f"{len(changed)} changed by float32"
        + "".join(f"\n  {k}: float64 {_said(a)}, float32 {_said(b)}" for k, (a, b) in changed.items())
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--window", type=int, nargs=2, default=(181, 200), metavar=("FIRST", "LAST"))
    parser.add_argument("--paired", action="store_true", help="also the paired experiment in each precision")
    parser.add_argument("--paired-only", action="store_true", help="the paired experiment alone")
    args = parser.parse_args(argv)
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}; cpus: {os.cpu_count()}")
    if not args.paired_only:
        learning(args)
    if args.paired or args.paired_only:
        paired(args)
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
