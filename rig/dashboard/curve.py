"""The live learning curve: steps per trial of the current run, with the reference mean behind it."""

from __future__ import annotations

from textual_plotext import PlotextPlot

from rig.dashboard.reference import ReferenceCurve


class LearningCurve(PlotextPlot):
    """Redrawn only when the data changes: plotting is the costliest thing the dashboard does."""

    def __init__(self, reference: ReferenceCurve | None = None, **kwargs) -> None:
        super().__init__(**kwargs)
        self.reference = reference
        self._shown: tuple | None = None

    def on_mount(self) -> None:
        self._draw((), frozenset(), None)

    def show(self, curve: tuple[tuple[int, int], ...], capped: frozenset[int], window: tuple[int, int] | None) -> None:
        key = (curve, capped, window)
        if key == self._shown:
            return
        self._draw(curve, capped, window)

    def _draw(self, curve, capped, window) -> None:
        self._shown = (curve, capped, window)
        plt = self.plt
        plt.clear_data()
        plt.clear_figure()
        title = "steps per trial"
        if self.reference is not None and self.reference.ok:
            xs, ys = zip(*self.reference.points)
            plt.plot(list(xs), list(ys), label=f"non-social mean ({self.reference.runs} runs)", color="gray")
        if curve:
            xs, ys = zip(*curve)
            plt.plot(list(xs), list(ys), label="this run", color="cyan", marker="braille")
            hit_cap = [(t, s) for t, s in curve if t in capped]
            if hit_cap:
                plt.scatter([t for t, _ in hit_cap], [s for _, s in hit_cap], label="capped", color="red")
            title += f" — last: trial {xs[-1]}, {ys[-1]} steps"
        else:
            title += " — no finished trial yet"
        if window is not None:
            plt.vline(window[0], "yellow")
            plt.vline(window[1], "yellow")
        plt.title(title)
        plt.xlabel("trial")
        self.refresh()
