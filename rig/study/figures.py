"""The study's figures: one per participant (their conditions' learning curves) and one pooled (the paired
window means, and each condition's mean curve over participants). matplotlib's object API on Agg, as
rig/experiment/figure.py draws, so it works headless."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rig.experiment.analysis import SMOOTHING, learning_curve
from rig.study.schema import Study

COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")


def _curves(rows: list[dict], participant: str | None, condition: str, n: int) -> np.ndarray:
    """(participants, n) steps of `condition` (one participant's, or everyone's), NaN where missing."""
    people = sorted({r["participant"] for r in rows if participant in (None, r["participant"])})
    matrix = np.full((len(people), n), np.nan)
    for r in rows:
        if r["condition"] == condition and r["participant"] in people and 1 <= r["trial"] <= n:
            matrix[people.index(r["participant"]), r["trial"] - 1] = r["steps"]
    return matrix[~np.isnan(matrix).all(axis=1)]


def _axes_curve(ax, rows, participant, study: Study, n: int) -> None:
    for k, c in enumerate(study.condition_names):
        m = _curves(rows, participant, c, n)
        if not len(m):
            continue
        curve = learning_curve(m)
        x = np.arange(1, n + 1)
        ax.plot(x, curve.mean, color=COLOURS[k % len(COLOURS)], label=f"{c} ({len(m)})")
        if len(m) > 1:
            ax.fill_between(x, curve.low, curve.high, color=COLOURS[k % len(COLOURS)], alpha=0.2, linewidth=0)
    ax.axvspan(study.window[0] - 0.5, study.window[1] + 0.5, color="grey", alpha=0.15, label="analysis window")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel(f"steps (moving average of {SMOOTHING})")
    ax.legend(fontsize=8)


def plot_participants(out: Path, rows: list[dict], study: Study) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    n = max(r["trial"] for r in rows)
    paths = []
    for pid in sorted({r["participant"] for r in rows}):
        figure = Figure(figsize=(6, 3.6), layout="constrained")
        FigureCanvasAgg(figure)
        ax = figure.subplots()
        _axes_curve(ax, rows, pid, study, n)
        ax.set_title(f"{study.name}: participant {pid}")
        path = out / f"{pid}.png"
        figure.savefig(path, dpi=90)
        paths.append(path)
    return paths


def plot_pooled(out: Path, rows: list[dict], study: Study) -> Path:
    n = max(r["trial"] for r in rows)
    figure = Figure(figsize=(11, 4), layout="constrained")
    FigureCanvasAgg(figure)
    left, right = figure.subplots(1, 2, width_ratios=(1, 2))
    names = study.condition_names
    first, last = study.window
    people = sorted({r["participant"] for r in rows})
    means = np.full((len(people), len(names)), np.nan)
    for i, p in enumerate(people):
        for j, c in enumerate(names):
            steps = [
                r["steps"]
                for r in rows
                if r["participant"] == p and r["condition"] == c and first <= r["trial"] <= last
            ]
            if steps:
                means[i, j] = np.mean(steps)
    for i in range(len(people)):
        left.plot(range(len(names)), means[i], color="grey", alpha=0.6, marker="o", markersize=3)
    with np.errstate(invalid="ignore"):
        left.plot(
            range(len(names)),
            np.exp(np.nanmean(np.log(means), axis=0)),
            color="black",
            linewidth=2.5,
            marker="o",
            label="geometric mean",
        )
    left.set_xticks(range(len(names)), names)
    left.set_yscale("log")
    left.set_ylabel(f"mean steps, trials {first}-{last}")
    left.set_title(f"per participant ({len(people)})")
    left.legend(fontsize=8)
    _axes_curve(right, rows, None, study, n)
    right.set_title("mean over participants (95% CI)")
    figure.suptitle(f"{study.name}: {study.design} design")
    path = out / "pooled.png"
    figure.savefig(path, dpi=90)
    return path
