"""Learning curves of learner variants: N runs each on a maze, trial-window means and stuck counts.

    .venv/bin/python bench/variants.py --runs 30 paper default
    .venv/bin/python bench/variants.py --runs 30 "default:value_lr_scale=3,untrained_decay=0.1"

A variant is a name from rig.agent.variants.VARIANTS, optionally followed by ':key=value,...' changes
(an ad hoc variant for research). All variants run together (per-run variants), run k of every variant
uses seed base_seed + k. `--engine cpu` (the default) runs them on the numba CPU engine (float64, every
run on its own, over `--threads` cores); `--engine torch` on the torch lockstep engine (float32, `--slots`
runs per batch, the figures of docs/learner.md made before the CPU engine). A run is "stuck" when its
last 5 trials all hit the cap (locked in); "last capped" counts runs whose final trial hit it. `--csv`
writes every trial (variant, run, trial, steps, capped) for plots (bench/plot_curves.py).

    .venv/bin/python bench/variants.py --from-csv /tmp/confirm.csv --paired default

`--paired BASE` adds, for every other variant of the CSV files, the paired difference (run k against
BASE's run k: the same seed) of the runs' mean steps in the last 20 trials, with a 95% t interval and a
95% percentile bootstrap interval (10,000 resamples of the pairs).
"""

from __future__ import annotations

import argparse
import ast
import csv
import resource
import sys
import time
from collections import defaultdict

import numpy as np
from scipy import stats

from rig.agent.cpu_engine import CpuRunner
from rig.agent.runner import BatchRunner, RunSpec
from rig.agent.variants import Variant, get_variant
from rig.experiment.analysis import bootstrap_mean_ci
from rig.settings import get_setting
from rig.world.maze import load_maze

WINDOWS = ((1, 20), (91, 110), (181, 200))


def parse_variant(text: str) -> Variant:
    name, _, changes = text.partition(":")
    variant = get_variant(name)
    if not changes:
        return variant
    values = {}
    for item in changes.split(","):
        key, _, value = item.partition("=")
        values[key.strip()] = ast.literal_eval(value.strip())
    return variant.with_changes(name=text, **values)


def summarise(curves: dict[str, tuple[list[list[int]], list[list[bool]]]]) -> None:
    """Print, per variant, trial-window means, stuck runs (last 5 trials all capped: locked in), runs whose
    final trial was capped, and runs whose last 20 trials average under 150 steps."""
    trials = len(next(iter(curves.values()))[0][0])
    windows = [w for w in WINDOWS if w[1] <= trials] or [(1, trials)]
    head = " ".join(f"{f'{a}-{b}':>9}" for a, b in windows)
    print(f"{'variant':<60} {head} {'stuck':>6} {'last capped':>12} {'<150':>5} {'median last 20':>15}")
    for name, (steps, capped) in curves.items():
        table = np.array(steps)
        caps = np.array(capped, dtype=bool)
        means = " ".join(f"{table[:, a - 1 : b].mean():9.0f}" for a, b in windows)
        stuck = int(caps[:, -5:].all(axis=1).sum())
        good = int((table[:, -20:].mean(axis=1) < 150).sum())
        median = float(np.median(table[:, -20:]))
        print(f"{name:<60} {means} {stuck:>6} {int(caps[:, -1].sum()):>12} {good:>5} {median:>15.0f}")


def paired(curves: dict[str, tuple[list[list[int]], list[list[bool]]]], base: str) -> None:
    """Per variant against `base`: mean over pairs of (variant's run mean - base's run mean) in the last 20
    trials, its 95% t and bootstrap intervals, and both stuck counts."""
    if base not in curves:
        raise SystemExit(f"--paired: no variant {base!r} in the CSV files; there are {', '.join(curves)}")
    base_means = np.array(curves[base][0])[:, -20:].mean(axis=1)
    base_stuck = int(np.array(curves[base][1], dtype=bool)[:, -5:].all(axis=1).sum())
    print(f"\npaired against {base} (run k with run k), last 20 trials: variant - {base}")
    print(f"{'variant':<60} {'pairs':>5} {'mean diff':>9} {'95% t':>17} {'95% bootstrap':>17} {'stuck':>9}")
    for name, (steps, capped) in curves.items():
        if name == base:
            continue
        means = np.array(steps)[:, -20:].mean(axis=1)
        n = min(len(means), len(base_means))
        d = means[:n] - base_means[:n]
        half = stats.t.ppf(0.975, n - 1) * d.std(ddof=1) / np.sqrt(n) if n > 1 else float("nan")
        low, high = bootstrap_mean_ci(d)
        stuck = int(np.array(capped, dtype=bool)[:, -5:].all(axis=1).sum())
        print(
            f"{name:<60} {n:>5} {d.mean():9.1f} {f'[{d.mean() - half:.1f}, {d.mean() + half:.1f}]':>17} "
            f"{f'[{low:.1f}, {high:.1f}]':>17} {f'{stuck} vs {base_stuck}':>9}"
        )


def read_csv(paths: list[str]) -> dict[str, tuple[list[list[int]], list[list[bool]]]]:
    steps = defaultdict(lambda: defaultdict(dict))
    capped = defaultdict(lambda: defaultdict(dict))
    for path in paths:
        with open(path) as f:
            for row in csv.DictReader(f):
                steps[row["variant"]][int(row["run"])][int(row["trial"])] = int(row["steps"])
                capped[row["variant"]][int(row["run"])][int(row["trial"])] = row["capped"] == "1"
    return {
        name: (
            [[r[t] for t in sorted(r)] for _, r in sorted(runs.items())],
            [[capped[name][k][t] for t in sorted(r)] for k, r in sorted(runs.items())],
        )
        for name, runs in steps.items()
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("variants", nargs="*")
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--cap", type=int, default=5000)
    parser.add_argument("--maze", default="reference")
    parser.add_argument("--setting", default="non-social")
    parser.add_argument("--base-seed", type=int, default=1000)
    parser.add_argument("--engine", choices=("cpu", "torch"), default="cpu")
    parser.add_argument("--threads", type=int, default=None, help="the CPU engine's threads (default: every core)")
    parser.add_argument("--slots", type=int, default=240, help="the torch engine's batch size")
    parser.add_argument("--csv", default=None)
    parser.add_argument("--progress", type=float, default=60.0, help="seconds between progress reports")
    parser.add_argument("--from-csv", nargs="+", default=None, help="only summarise these earlier --csv files")
    parser.add_argument(
        "--paired", default=None, metavar="BASE", help="also compare every variant with BASE, run by run"
    )
    args = parser.parse_args(argv)
    if args.from_csv:
        curves = read_csv(args.from_csv)
        summarise(curves)
        if args.paired:
            paired(curves, args.paired)
        return 0

    variants = [parse_variant(v) for v in args.variants]
    setting = get_setting(args.setting)
    specs = [
        RunSpec(setting, run=i * args.runs + k, seed=args.base_seed + k, variant=v)
        for i, v in enumerate(variants)
        for k in range(args.runs)
    ]
    if args.engine == "cpu":
        runner = CpuRunner(load_maze(args.maze), specs, trials=args.trials, cap=args.cap, threads=args.threads)
    else:
        runner = BatchRunner(load_maze(args.maze), specs, slots=args.slots, trials=args.trials, cap=args.cap)
    steps = defaultdict(dict)  # run -> trial -> steps
    capped = defaultdict(dict)
    start = last = time.perf_counter()
    total_steps = 0
    while not runner.finished:
        for r in runner.advance(2000):
            steps[r.run][r.trial] = r.steps
            capped[r.run][r.trial] = r.capped
            total_steps += r.steps
        if time.perf_counter() - last > args.progress:
            last = time.perf_counter()
            print(
                f"  ... {runner.runs_done}/{runner.runs_total} runs, {runner.trials_done} trials, "
                f"{total_steps / (last - start):,.0f} agent-steps/s",
                file=sys.stderr,
                flush=True,
            )
            for i, v in enumerate(variants):
                runs = range(i * args.runs, (i + 1) * args.runs)
                recent = [np.mean([steps[r][t] for t in sorted(steps[r])[-10:]]) for r in runs if steps[r]]
                looping = sum(all(capped[r].get(t) for t in sorted(capped[r])[-3:]) for r in runs if capped[r])
                done = int(np.median([len(steps[r]) for r in runs]))
                print(
                    f"      {v.name:<58} trial ~{done:3d}: last-10 mean {np.mean(recent):6.0f}, "
                    f"last 3 capped in {looping} runs",
                    file=sys.stderr,
                    flush=True,
                )
    elapsed = time.perf_counter() - start
    curves = {
        v.name: (
            [[steps[r][t] for t in range(1, args.trials + 1)] for r in range(i * args.runs, (i + 1) * args.runs)],
            [[capped[r][t] for t in range(1, args.trials + 1)] for r in range(i * args.runs, (i + 1) * args.runs)],
        )
        for i, v in enumerate(variants)
    }
    summarise(curves)
    if args.paired:
        paired(curves, args.paired)
    print(
        f"{args.runs} runs x {len(variants)} variants, {args.trials} trials, cap {args.cap}, {args.engine} engine: "
        f"{elapsed:.0f} s, {total_steps / elapsed:,.0f} agent-steps/s, "
        f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB"
    )
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["variant", "run", "trial", "steps", "capped"])
            for i, v in enumerate(variants):
                for k, r in enumerate(range(i * args.runs, (i + 1) * args.runs)):
                    for t in range(1, args.trials + 1):
                        w.writerow([v.name, k, t, steps[r][t], int(capped[r][t])])
    return 0


if __name__ == "__main__":
    sys.exit(main())
