"""The live learning curve: steps per trial of the current run, as the paper draws it.

Raw per-trial points (faint), their moving average of 6 trials (the paper's smoothing, the same function as
`earl reproduce` uses), the reference non-social mean behind them, and the setting's critical window as two
vertical lines. Ticks are round numbers; `l` switches the step axis between linear and logarithmic (the
learned phase of a run is a few hundred steps against thousands before it). The legend is a line of text
below the plot (`legend`), never drawn over the data.
"""

from __future__ import annotations

import math

import numpy as np
from rich.text import Text
from textual_plotext import PlotextPlot

from rig.dashboard.reference import ReferenceCurve
from rig.experiment.analysis import SMOOTHING, moving_average

RAW, SMOOTH, REFERENCE, CAPPED, WINDOW = "gray", "cyan", "orange", "red", "yellow"  # plotext's names
LEGEND = {RAW: "grey62", SMOOTH: "cyan", REFERENCE: "dark_orange", CAPPED: "red", WINDOW: "yellow"}  # rich's
LOG_TICKS = (1, 2, 5)  # per decade


def smoothed(points: tuple[tuple[int, float], ...]) -> list[tuple[int, float]]:
    """The moving average of SMOOTHING trials over (trial, steps) points; missing trials are skipped."""
    if not points:
        return []
    first, last = points[0][0], points[-1][0]
    values = np.full(last - first + 1, np.nan)
    for trial, steps in points:
        values[trial - first] = steps
    average = moving_average(values)
    return [(first + i, float(v)) for i, v in enumerate(average) if not np.isnan(values[i])]


def round_ticks(lo: float, hi: float, most: int = 6, whole: bool = False) -> list[float]:
    """At most `most` ticks at multiples of 1, 2 or 5 x 10^k covering [lo, hi]; `whole`: steps of at least 1
    (trials are whole numbers: ticks at 1.5 and 2.5 were labelled `2` like 2 itself, `1 2 2 2 3`)."""
    if not math.isfinite(lo) or not math.isfinite(hi):
        return []
    if hi <= lo:
        return [lo]
    first = 0 if whole else math.floor(math.log10(hi - lo)) - 1
    for step in (m * 10**k for k in range(first, 12) for m in (1, 2, 5)):
        ticks = [t * step for t in range(math.ceil(lo / step), math.floor(hi / step) + 1)]
        if len(ticks) <= most:
            return [float(t) for t in ticks]
    return [lo, hi]


def log_ticks(lo: float, hi: float) -> list[float]:
    """1, 2, 5 x 10^k from the one at or below lo (>= 1) up to hi, thinned to whole decades when many."""
    lo, hi = max(lo, 1.0), max(hi, lo, 1.0)
    candidates = [
        m * 10.0**k for k in range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1) for m in LOG_TICKS
    ]
    floor = max([t for t in candidates if t <= lo], default=lo)
    ticks = [t for t in candidates if floor <= t <= hi]
    return ticks if len(ticks) <= 7 else [t for t in ticks if math.log10(t).is_integer()] or ticks


def tick_label(value: float) -> str:
    return f"{value:,.0f}" if value >= 1 or value == 0 else f"{value:g}"


def legend(reference: ReferenceCurve | None, window: tuple[int, int] | None, log_scale: bool) -> Text:
    text = Text()
    text.append("· ", LEGEND[RAW]).append("trials  ")
    text.append("━ ", LEGEND[SMOOTH]).append(f"moving average of {SMOOTHING}  ")
    if reference is not None and reference.ok:
        text.append("━ ", LEGEND[REFERENCE]).append(f"non-social mean ({reference.runs} runs)  ")
    text.append("● ", LEGEND[CAPPED]).append("capped  ")
    if window is not None:
        text.append("│ ", LEGEND[WINDOW]).append(f"window {window[0]}-{window[1]}  ")
    text.append("log" if log_scale else "linear", "bold").append(" (l)", "grey50")
    return text


class LearningCurve(PlotextPlot):
    """Redrawn only when the data changes: plotting is the costliest thing the dashboard does."""

    def __init__(self, reference: ReferenceCurve | None = None, **kwargs) -> None:
        super().__init__(**kwargs)
        self.reference = reference
        self.log_scale = False
        self._data: tuple = ((), frozenset(), None)
        self._shown: tuple | None = None

    def on_mount(self) -> None:
        self._draw()

    def show(self, curve: tuple[tuple[int, int], ...], capped: frozenset[int], window: tuple[int, int] | None) -> None:
        self._data = (curve, capped, window)
        if (self._data, self.log_scale) != self._shown:
            self._draw()

    def toggle_log(self) -> None:
        self.log_scale = not self.log_scale
        self._draw()

    def _draw(self) -> None:
        curve, capped, window = self._data
        self._shown = (self._data, self.log_scale)
        y = (lambda v: math.log10(max(v, 1.0))) if self.log_scale else float
        plt = self.plt
        plt.clear_data()
        plt.clear_figure()
        values: list[float] = []
        trials: list[int] = [1]
        if self.reference is not None and self.reference.ok:
            ref = smoothed(self.reference.points)
            plt.plot([t for t, _ in ref], [y(s) for _, s in ref], color=REFERENCE)
            values += [s for _, s in ref]
            trials += [t for t, _ in ref]
        title = "steps per trial"
        if curve:
            plt.scatter([t for t, _ in curve], [y(s) for _, s in curve], color=RAW, marker="dot")
            average = smoothed(curve)
            plt.plot([t for t, _ in average], [y(s) for _, s in average], color=SMOOTH, marker="braille")
            hit_cap = [(t, s) for t, s in curve if t in capped]
            if hit_cap:
                plt.scatter([t for t, _ in hit_cap], [y(s) for _, s in hit_cap], color=CAPPED, marker="●")
            values += [s for _, s in curve]
            trials += [t for t, _ in curve]
            title += f" — last: trial {curve[-1][0]}, {curve[-1][1]} steps"
        else:
            title += " — no finished trial yet"
        if window is not None:
            plt.vline(window[0], WINDOW)
            plt.vline(window[1], WINDOW)
            trials += list(window)
        if values:
            lo, hi = min(values), max(values)
            ticks = log_ticks(lo, hi) if self.log_scale else round_ticks(0.0, hi)
            plt.yticks([y(t) for t in ticks], [tick_label(t) for t in ticks])
            plt.ylim(y(ticks[0]) if self.log_scale else 0.0, y(hi) * 1.02 if hi > 0 else 1.0)
        xticks = [t for t in round_ticks(min(trials), max(trials), whole=True) if t >= 1] or [1.0]
        plt.xticks(xticks, [tick_label(t) for t in xticks])
        plt.title(title)
        plt.xlabel("trial")
        self.refresh()
