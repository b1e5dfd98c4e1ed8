"""Figure 2 of the paper: one panel per social setting, its curve against the non-social one, in a grid.

Drawn with matplotlib's object API on an Agg canvas (no pyplot, no global backend), so it works headless
and never disturbs another part of the program that uses matplotlib.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rig.experiment.analysis import CONFIDENCE, SMOOTHING, learning_curve
from rig.settings import Setting

COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")
PANEL_INCHES = (4.6, 3.9)  # width, height of one grid cell; the suptitle adds TITLE_INCHES on top
TITLE_INCHES = 0.3  # the suptitle's first line; each further line adds LINE_INCHES
LINE_INCHES = 0.17
TITLE_CHARACTERS_PER_INCH = 11  # of the suptitle's font: a longer line is wrapped (one panel is 4.6 inches)
# A fixed layout, in inches, where constrained layout measured every text of every panel and drew the
# figure twice to do so (half of the figure's time with twelve panels). Below a panel its tick labels and
# x label, above it its title; between columns nothing (the y axis is shared); between rows an x label and
# the next title. Only the left margin depends on the data (the width of the y tick labels): it is measured
# on one axis, the panels share it.
MARGINS = {"right": 0.05, "bottom": 0.49, "top": 0.18}  # top: below the suptitle
GAPS = {"wspace": 0.14, "hspace": 0.76}
PAD_INCHES = 3 / 72  # between the y label and the figure's edge: constrained layout's default pad


def plot_figure2(
    path: Path, matrices: dict[str, np.ndarray], settings: dict[str, Setting], baseline: str, title: str
) -> None:
    """Write the figure (`figure2`) as a PNG."""
    figure2(matrices, settings, baseline, title).savefig(path, dpi=120)


def figure2(matrices: dict[str, np.ndarray], settings: dict[str, Setting], baseline: str, title: str) -> Figure:
    """Each social setting with runs in its own panel against `baseline`, window shaded. Settings without
    runs (`--social-runs 0`) get no panel; with none left, one panel shows `baseline` alone."""
    social = [name for name, s in settings.items() if s.social and _runs(matrices.get(name)) > 0]
    rows, cols = grid_shape(max(len(social), 1))
    lines = textwrap.wrap(title, int(TITLE_CHARACTERS_PER_INCH * PANEL_INCHES[0] * cols)) or [""]
    title_inches = TITLE_INCHES + LINE_INCHES * (len(lines) - 1)
    figure = Figure(figsize=(PANEL_INCHES[0] * cols, PANEL_INCHES[1] * rows + title_inches))
    FigureCanvasAgg(figure)
    grid = figure.subplots(rows, cols, sharey=True, squeeze=False)
    axes = list(grid.flat)[: max(len(social), 1)]
    for spare in list(grid.flat)[len(axes) :]:  # the last row's empty places
        spare.set_axis_off()
    base = learning_curve(matrices[baseline]) if _runs(matrices.get(baseline)) > 0 else None
    for k, ax in enumerate(axes):
        if base is not None:
            _draw(ax, base, "grey", f"{baseline} ({_runs(matrices[baseline])} runs)")
        if k < len(social):
            _draw_setting(ax, social[k], settings[social[k]], matrices[social[k]], COLOURS[k % len(COLOURS)])
        elif any(s.social for s in settings.values()):
            ax.set_title(f"setting {baseline} (no social runs)")
        ax.set_xlabel("trial")
        if base is not None and len(base.mean) == 1:
            ax.set_xticks([1])  # not ticks at trial 0.96, 0.98, ...
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    for row in grid:
        row[0].set_ylabel(f"steps per trial (moving average of {SMOOTHING}, {CONFIDENCE:.0%} band)")
    figure.suptitle("\n".join(lines), fontsize="medium", y=1 - 0.06 / figure.get_figheight())
    figure.subplots_adjust(**fixed_layout(rows, cols, title_inches, _y_labels_inches(figure, grid[0][0])))
    _fit_titles(figure, axes)
    return figure


def grid_shape(panels: int) -> tuple[int, int]:
    """(rows, columns): the paper's three settings side by side; more in rows of at most 3 (nine settings
    made a 4,968 x 504 pixel strip)."""
    if panels <= 3:
        return 1, panels
    cols = min(3, math.ceil(math.sqrt(panels)))
    return math.ceil(panels / cols), cols


def fixed_layout(rows: int, cols: int, title_inches: float, left_inches: float) -> dict[str, float]:
    """`Figure.subplots_adjust` arguments that place the panels of a rows x cols grid below a suptitle of
    `title_inches`, `left_inches` from the left edge, with MARGINS and GAPS around them."""
    width, height = PANEL_INCHES[0] * cols, PANEL_INCHES[1] * rows + title_inches
    top = MARGINS["top"] + title_inches
    panel_width = (width - left_inches - MARGINS["right"] - (cols - 1) * GAPS["wspace"]) / cols
    panel_height = (height - top - MARGINS["bottom"] - (rows - 1) * GAPS["hspace"]) / rows
    return {
        "left": left_inches / width,
        "right": 1 - MARGINS["right"] / width,
        "bottom": MARGINS["bottom"] / height,
        "top": 1 - top / height,
        "wspace": GAPS["wspace"] / panel_width,
        "hspace": GAPS["hspace"] / panel_height,
    }


def _y_labels_inches(figure: Figure, ax) -> float:
    """Inches the y tick labels and y label of `ax` take left of it, with PAD_INCHES to the edge."""
    renderer = figure.canvas.get_renderer()
    labels = ax.yaxis.get_tightbbox(renderer)
    return (ax.get_window_extent(renderer).x0 - labels.x0) / figure.dpi + PAD_INCHES


def _fit_titles(figure: Figure, axes: list) -> None:
    """Shrink a panel title that is wider than its panel (a long setting name in a one-panel figure)."""
    renderer = figure.canvas.get_renderer()
    for ax in axes:
        room, width = ax.get_window_extent(renderer).width, ax.title.get_window_extent(renderer).width
        if width > room:
            ax.title.set_fontsize(ax.title.get_fontsize() * room / width)


def _draw_setting(ax, name: str, setting: Setting, matrix: np.ndarray, colour: str) -> None:
    first, last = setting.window
    ax.axvspan(first - 0.5, last + 0.5, color="gold", alpha=0.25, lw=0, label=f"window {first}-{last}")
    _draw(ax, learning_curve(matrix), colour, f"{name} ({_runs(matrix)} runs)")
    model = ", learned social model" if setting.learns_social_model else ""
    ax.set_title(f"setting {name}: m = {setting.magnitude:g}{model}")


def _draw(ax, curve, colour: str, label: str) -> None:
    trials = np.arange(1, len(curve.mean) + 1)
    marker = "o" if len(trials) == 1 else None  # a line through one trial would not show
    ax.plot(trials, curve.mean, color=colour, lw=1.6, marker=marker, label=label)
    ax.fill_between(trials, curve.low, curve.high, color=colour, alpha=0.2, lw=0)


def _runs(matrix: np.ndarray | None) -> int:
    """Runs with at least one trial in `matrix` (0 for none)."""
    if matrix is None or not len(matrix):
        return 0
    return int((~np.isnan(matrix)).any(axis=1).sum())
