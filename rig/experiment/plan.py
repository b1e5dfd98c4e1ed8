"""`earl plan --out DIR --arms A,B --population NAME|FILE`: how many participants a study needs.

Two steps, both resumable (rerun the same command after Ctrl-C):

1. `earl reproduce` into DIR/runs with `--pairs POOL` virtual participants of the population: participant k
   watches run k of every arm, paired by seed with non-social run k (the same flags as `earl reproduce`).
2. For each study size N in `--sizes` (default 4, 8, ..., 40), `--simulations` studies of N participants
   drawn with replacement from the pool (one draw per study, shared by every arm, as one participant
   watches every arm); each study gets the analysis of `earl reproduce` (`rig.experiment.analysis`): the
   paired log ratios of each arm's primary windows, the same Wilcoxon / TOST tests, Holm's correction over
   the study's primary tests, the same verdicts. The power of a window at N is the share of studies whose
   verdict is the pool's ("holds" where the pool's ratio is below 1, "reversed" above 1; "equivalent" for
   finding 2).

Writes DIR/power.csv (arm, window, finding, N, power), DIR/power.png (power against N, the 80% line) and
DIR/plan.md / plan.json (the pool's own verdicts, the power table, N for 80% power, timing).
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import shlex
import sys
import time
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from tqdm import tqdm

from rig.config import ConfigError
from rig.experiment import reproduce
from rig.experiment.analysis import (
    ALPHA,
    ROLES,
    analyse,
    equivalence_p,
    holm,
    paired_log_ratios,
    steps_matrix,
    trial_windows,
    wilcoxon_p,
)
from rig.files import atomic_write
from rig.logs import setup_logging

log = logging.getLogger("earl.plan")

TARGET_POWER = 0.8
DEFAULT_SIZES = tuple(range(4, 41, 4))
DEFAULT_POOL = 60
DEFAULT_SIMULATIONS = 1000
SIMULATION_SEED = 0


def matrices_of(reproduction: reproduce.Reproduction) -> dict[str, np.ndarray]:
    """Each arm's (runs, trials) steps from DIR/runs/trials.csv, rows in run order."""
    table = reproduction.read_rows()
    columns = {name: table.column(name).to_pylist() for name in ("setting", "run", "trial", "steps")}
    return {
        name: steps_matrix(
            columns["setting"],
            columns["run"],
            columns["trial"],
            columns["steps"],
            name,
            reproduction.protocol.recorded_trials,
        )
        for name in reproduction.settings
    }


def primary_windows(
    reproduction: reproduce.Reproduction, matrices: dict[str, np.ndarray]
) -> list[tuple[str, str, int, np.ndarray]]:
    """(arm, window, finding, per-pair log ratios d over the pool) for every primary window of every
    social arm, in `analyse`'s order (the pairs in run order, so index k is participant k everywhere)."""
    n_trials = reproduction.protocol.recorded_trials
    baseline = matrices[reproduction.baseline]
    out = []
    for name, setting in reproduction.settings.items():
        if not setting.social:
            continue
        roles = ROLES[setting.learns_social_model]
        for window, trials in trial_windows(setting, n_trials).items():
            if trials is not None and window in roles:
                out.append((name, window, roles[window], paired_log_ratios(matrices[name], baseline, trials)))
    return out


def _study_verdicts(windows, pick: np.ndarray) -> list[str]:
    """One simulated study (the pool's pairs `pick`): each primary window's verdict, Holm over them all."""
    ds = [d[pick] for _, _, _, d in windows]
    # A participant drawn twice makes ties; for those scipy's exact test would become a slow permutation
    # test, so such a study takes the normal approximation (with its tie correction) instead.
    method = "auto" if len(np.unique(pick)) == len(pick) else "approx"
    p = [
        equivalence_p(d, method=method) if finding == 2 else wilcoxon_p(d, method=method)
        for d, (_, _, finding, _) in zip(ds, windows)
    ]
    adjusted = holm(p)
    verdicts = []
    for d, (_, _, finding, _), q in zip(ds, windows, adjusted):
        if q is None or q >= ALPHA:
            verdicts.append("not shown")
        elif finding == 2:
            verdicts.append("equivalent")
        else:
            verdicts.append("holds" if d.mean() < 0 else "reversed")
    return verdicts


def simulate_power(
    windows, sizes, simulations: int, seed: int = SIMULATION_SEED, progress: bool = True
) -> dict[tuple[str, str], dict[int, float]]:
    """Power per (arm, window) and study size N: the share of `simulations` studies (N pairs drawn with
    replacement from the pool) whose verdict is the pool's effect (`expected_verdict`)."""
    expected = [expected_verdict(finding, d) for _, _, finding, d in windows]
    pool = min(len(d) for *_, d in windows)
    rng = np.random.default_rng(seed)
    hits: dict[tuple, dict[int, float]] = {(arm, window): {} for arm, window, _, _ in windows}
    bar = tqdm(
        total=len(sizes) * simulations,
        unit="study",
        desc="power",
        disable=not progress,
        file=sys.stderr,
        dynamic_ncols=True,
    )
    try:
        for n in sizes:
            counts = np.zeros(len(windows))
            for _ in range(simulations):
                verdicts = _study_verdicts(windows, rng.integers(0, pool, size=n))
                counts += [v == e for v, e in zip(verdicts, expected)]
                bar.update()
            for (arm, window, _, _), c in zip(windows, counts):
                hits[(arm, window)][n] = float(c / simulations)
    finally:
        bar.close()
    return hits


def expected_verdict(finding: int, d: np.ndarray) -> str:
    """The effect a study tries to detect: the pool's direction (equivalence for finding 2)."""
    if finding == 2:
        return "equivalent"
    return "holds" if d.mean() < 0 else "reversed"


def n_for_power(curve: dict[int, float], target: float = TARGET_POWER) -> int | None:
    """The smallest N from which every larger N simulated has at least `target` power (None: none)."""
    sizes = sorted(curve)
    for k, n in enumerate(sizes):
        if all(curve[m] >= target for m in sizes[k:]):
            return n
    return None


def plot_power(path: Path, power: dict[tuple[str, str], dict[int, float]], title: str) -> None:
    figure = Figure(figsize=(7.5, 4.6), layout="constrained")
    FigureCanvasAgg(figure)
    ax = figure.subplots()
    for (arm, window), curve in power.items():
        sizes = sorted(curve)
        ax.plot(sizes, [curve[n] for n in sizes], marker="o", label=f"{arm} ({window})")
    ax.set_xticks(sorted({n for curve in power.values() for n in curve}))
    ax.axhline(TARGET_POWER, color="grey", linestyle="--", linewidth=1)
    ax.set_xlabel("participants N")
    ax.set_ylabel("power (share of simulated studies)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    figure.savefig(path, dpi=110)


def render(plan: dict) -> str:
    lines = [
        f"# earl plan: {plan['population']}",
        "",
        f"Command: `{plan['command']}`",
        "",
        f"Pool: {plan['pool']} virtual participants of population `{plan['population']}` (seed "
        f"{plan['seed']}), each watching every arm; {plan['simulations']} simulated studies per N, pairs "
        "drawn with replacement; verdicts as `earl reproduce` (paired Wilcoxon / TOST, Holm over the "
        "study's primary tests). Virtual participants, not human data.",
        "",
        "| arm | window | finding | pool ratio | pool verdict | effect sought | N for 80% power |",
        "|---|---|---|---|---|---|---|",
    ]
    for w in plan["windows"]:
        n = w["n_for_80"] if w["n_for_80"] is not None else f"> {max(plan['sizes'])}"
        lines.append(
            f"| {w['arm']} | {w['window']} | {w['finding']} | {w['pool_ratio']:.2f} | {w['pool_verdict']} "
            f"| {w['expected']} | {n} |"
        )
    lines += [
        "",
        "Power by N:",
        "",
        "| arm | window | " + " | ".join(str(n) for n in plan["sizes"]) + " |",
        "|---|---|" + "---|" * len(plan["sizes"]),
    ]
    for w in plan["windows"]:
        lines.append(
            f"| {w['arm']} | {w['window']} | " + " | ".join(f"{w['power'][str(n)]:.2f}" for n in plan["sizes"]) + " |"
        )
    t = plan["timing"]
    lines += [
        "",
        f"Timing: runs {t['runs_seconds']:.0f} s of compute, power simulation {t['power_seconds']:.0f} s.",
        "",
        "![power against N](power.png)",
        "",
    ]
    return "\n".join(lines)


def _sizes(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(sorted({int(v) for v in text.split(",") if v.strip()}))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected sizes like 4,8,12; got {text!r}") from None
    if not sizes or sizes[0] < 2:
        raise argparse.ArgumentTypeError(f"every size must be an integer >= 2; got {text!r}")
    return sizes


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="earl plan",
        description="Simulate a study with virtual participants and estimate, for each arm's primary windows, "
        "the power to detect its effect with N participants, and the N needed for 80%% power.",
    )
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory (reused to resume)")
    parser.add_argument("--arms", required=True, metavar="A,B,...", help="the arms (the non-social baseline is added)")
    parser.add_argument(
        "--population",
        required=True,
        metavar="NAME|FILE",
        help="virtual participants: ideal, typical, tired, inattentive, or a population file",
    )
    parser.add_argument(
        "--pool",
        type=reproduce._count(4),
        default=DEFAULT_POOL,
        metavar="N",
        help=f"virtual participants simulated (default {DEFAULT_POOL})",
    )
    parser.add_argument(
        "--sizes",
        type=_sizes,
        default=DEFAULT_SIZES,
        metavar="N,N,...",
        help="study sizes to estimate the power at (default 4,8,...,40)",
    )
    parser.add_argument(
        "--simulations",
        type=reproduce._count(10),
        default=DEFAULT_SIMULATIONS,
        metavar="N",
        help=f"simulated studies per size (default {DEFAULT_SIMULATIONS})",
    )
    parser.add_argument(
        "--seed",
        type=reproduce._count(0),
        default=0,
        metavar="N",
        help="base seed of the runs and the participants (default 0)",
    )
    parser.add_argument(
        "--stop-after-trial",
        type=reproduce._count(1),
        default=100,
        metavar="N",
        help="record trials 1..N of the 200-trial schedules (default 100)",
    )
    parser.add_argument("--variant", default="default", metavar="NAME", help="learner variant (default default)")
    parser.add_argument("--settings", default=None, metavar="FILE", help="settings file (default: the shipped one)")
    parser.add_argument("--maze", default="reference", metavar="NAME|FILE", help="maze (default reference)")
    parser.add_argument(
        "--threads",
        type=reproduce._count(1),
        default=None,
        metavar="N",
        help="CPU threads of the runs (default: every core)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    setup_logging()
    runs = [
        "--out",
        str(args.out / "runs"),
        "--arms",
        args.arms,
        "--pairs",
        str(args.pool),
        "--population",
        args.population,
        "--seed",
        str(args.seed),
        "--stop-after-trial",
        str(args.stop_after_trial),
        "--variant",
        args.variant,
        "--maze",
        args.maze,
    ]
    runs += ["--settings", args.settings] if args.settings else []
    runs += ["--threads", str(args.threads)] if args.threads else []
    runs += ["--no-progress"] if args.no_progress else []
    status = reproduce.main(runs)
    if status != 0:
        return status
    # The runs' compute time over every session (a resumed plan counts what it did before too).
    runs_seconds = json.loads((args.out / "runs" / "summary.json").read_text())["timing"]["compute_seconds"]
    try:
        protocol, maze, settings = reproduce.protocol_from_args(reproduce.build_parser().parse_args(runs))
    except ConfigError as e:
        print(f"earl plan: {e}", file=sys.stderr)
        return 2
    reproduction = reproduce.Reproduction(args.out / "runs", protocol, maze, settings, progress=False)
    matrices = matrices_of(reproduction)
    windows = primary_windows(reproduction, matrices)
    if not windows:
        print("earl plan: --arms has no social arm with a primary window inside the recorded trials", file=sys.stderr)
        return 2
    started = time.monotonic()
    power = simulate_power(windows, args.sizes, args.simulations, progress=not args.no_progress)
    power_seconds = time.monotonic() - started
    pooled = {
        (a.setting.name, w): c
        for a in analyse(matrices, settings, reproduction.baseline, protocol.recorded_trials)
        for w, c in a.windows.items()
        if c is not None
    }
    population = json.loads(protocol.population)["name"]
    plan = {
        "population": population,
        "arms": [n for n, s in settings.items() if s.social],
        "pool": args.pool,
        "seed": args.seed,
        "simulations": args.simulations,
        "sizes": list(args.sizes),
        "command": shlex.join(["earl", "plan", *argv]),
        "timing": {"runs_seconds": runs_seconds, "power_seconds": power_seconds},
        "windows": [],
    }
    for arm, window, finding, d in windows:
        curve = power[(arm, window)]
        plan["windows"].append(
            {
                "arm": arm,
                "window": window,
                "finding": finding,
                "pool_ratio": float(np.exp(d.mean())),
                "pool_verdict": pooled[(arm, window)].verdict,
                "expected": expected_verdict(finding, d),
                "n_for_80": n_for_power(curve),
                "power": {str(n): p for n, p in curve.items()},
            }
        )
    with open(args.out / "power.csv", "w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["arm", "window", "finding", "n", "power"])
        for w in plan["windows"]:
            writer.writerows([w["arm"], w["window"], w["finding"], n, p] for n, p in w["power"].items())
    plot_power(
        args.out / "power.png",
        power,
        f"population {population}, pool {args.pool}, {args.simulations} "
        f"studies per N; virtual participants (not human data)",
    )
    atomic_write(args.out / "plan.json", json.dumps(plan, indent=2) + "\n")
    atomic_write(args.out / "plan.md", render(plan))
    for w in plan["windows"]:
        n = w["n_for_80"] if w["n_for_80"] is not None else f"more than {max(args.sizes)}"
        print(
            f"{w['arm']} {w['window']}: pool ratio {w['pool_ratio']:.2f} ({w['pool_verdict']}); "
            f"N for 80% power to find '{w['expected']}': {n}"
        )
    print(f"earl plan: wrote {args.out}/plan.md, power.png, power.csv", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
