"""Figure 2 of the paper: one panel per social setting, its curve against the non-social one.

Drawn with matplotlib's object API on an Agg canvas (no pyplot, no global backend), so it works headless
and never disturbs another part of the program that uses matplotlib.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rig.experiment.analysis import CONFIDENCE, SMOOTHING, learning_curve
from rig.settings import Setting

COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")


def plot_figure2(path: Path, matrices: dict[str, np.ndarray], settings: dict[str, Setting], baseline: str,
                 title: str) -> None:
    """Write the figure: each social setting in its own panel against `baseline`, window shaded."""
    social = [name for name, s in settings.items() if s.social]
    panels = max(len(social), 1)
    figure = Figure(figsize=(4.6 * panels, 4.2), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, panels, sharey=True, squeeze=False)[0]
    base = learning_curve(matrices[baseline]) if baseline in matrices else None
    for k, ax in enumerate(axes):
        if base is not None:
            _draw(ax, base, "grey", f"{baseline} ({_runs(matrices[baseline])} runs)")
        if k < len(social):
            name = social[k]
            setting = settings[name]
            first, last = setting.window
            ax.axvspan(first - 0.5, last + 0.5, color="gold", alpha=0.25, lw=0, label=f"window {first}-{last}")
            if name in matrices and len(matrices[name]):
                _draw(ax, learning_curve(matrices[name]), COLOURS[k % len(COLOURS)],
                      f"{name} ({_runs(matrices[name])} runs)")
            model = ", learned social model" if setting.learns_social_model else ""
            ax.set_title(f"setting {name}: m = {setting.magnitude:g}{model}")
        ax.set_xlabel("trial")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    axes[0].set_ylabel(f"steps per trial (moving average of {SMOOTHING}, {CONFIDENCE:.0%} band)")
    figure.suptitle(title, fontsize="medium")
    figure.savefig(path, dpi=120)


def _draw(ax, curve, colour: str, label: str) -> None:
    trials = np.arange(1, len(curve.mean) + 1)
    ax.plot(trials, curve.mean, color=colour, lw=1.6, label=label)
    ax.fill_between(trials, curve.low, curve.high, color=colour, alpha=0.2, lw=0)


def _runs(matrix: np.ndarray) -> int:
    return int((~np.isnan(matrix)).any(axis=1).sum())
