"""Statistics for the paper's protocol: learning curves, window comparisons, and the three findings.

Everything here works on per-trial rows (setting, run, trial, steps, ...) as written by `earl reproduce`
and is defined precisely in docs/experiments.md. In short:

- A setting's curve is, per run, the moving average of steps over 6 trials (centred: trials t-3..t+2,
  fewer at the ends), then the mean over runs with a 95% t-interval of that mean.
- A window (before, during, after the critical window) is compared by each run's mean steps over the
  window's trials: social runs against non-social runs, with Mann-Whitney U (one-sided "social fewer
  steps" and two-sided) and Cliff's delta (P(social > non-social) - P(social < non-social); negative means
  the social runs needed fewer steps).
- Finding 1 (a, b: drop during the window), finding 2 (a, b: back to the non-social curve after it) and
  finding 3 (c: benefit kept after the window) are decided from those comparisons at ALPHA.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats

from rig.experiment.settings import Setting

ALPHA = 0.05
SMOOTHING = 6  # trials in the moving average, as in the paper
CONFIDENCE = 0.95
WINDOW_NAMES = ("before", "during", "after")


def steps_matrix(settings: list[str], runs: list[int], trials: list[int], steps: list[float],
                 setting: str, n_trials: int) -> np.ndarray:
    """(runs, n_trials) steps of one setting, NaN where a trial has no row (yet); rows sorted by run id."""
    s = np.asarray(settings)
    mask = s == setting
    run = np.asarray(runs)[mask]
    trial = np.asarray(trials)[mask]
    value = np.asarray(steps, dtype=np.float64)[mask]
    ids = np.unique(run)
    matrix = np.full((len(ids), n_trials), np.nan)
    keep = (trial >= 1) & (trial <= n_trials)
    matrix[np.searchsorted(ids, run[keep]), trial[keep] - 1] = value[keep]
    return matrix


def moving_average(values: np.ndarray, width: int = SMOOTHING) -> np.ndarray:
    """Centred moving average along the last axis (trials t - width//2 .. t + width - 1 - width//2),
    over whichever of those trials exist and are not NaN."""
    values = np.asarray(values, dtype=np.float64)
    n = values.shape[-1]
    before, after = width // 2, width - 1 - width // 2
    present = ~np.isnan(values)
    filled = np.where(present, values, 0.0)
    zeros = np.zeros(values.shape[:-1] + (1,))
    total = np.concatenate([zeros, np.cumsum(filled, axis=-1)], axis=-1)
    count = np.concatenate([zeros, np.cumsum(present, axis=-1)], axis=-1)
    lo = np.clip(np.arange(n) - before, 0, n)
    hi = np.clip(np.arange(n) + after + 1, 0, n)
    window_count = count[..., hi] - count[..., lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(window_count > 0, (total[..., hi] - total[..., lo]) / window_count, np.nan)


@dataclass(frozen=True)
class Curve:
    mean: np.ndarray  # (trials,) smoothed mean over runs
    low: np.ndarray  # lower and upper bounds of the 95% t-interval of that mean (NaN with one run)
    high: np.ndarray
    runs: np.ndarray  # runs contributing at each trial


def learning_curve(matrix: np.ndarray, width: int = SMOOTHING) -> Curve:
    smoothed = moving_average(matrix, width)
    present = ~np.isnan(smoothed)
    n = present.sum(axis=0)
    values = np.where(present, smoothed, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, values.sum(axis=0) / n, np.nan)
        squares = np.where(present, (smoothed - mean) ** 2, 0.0).sum(axis=0)
        sd = np.sqrt(squares / (n - 1))
        half = stats.t.ppf(0.5 + CONFIDENCE / 2, np.maximum(n - 1, 1)) * sd / np.sqrt(n)
    half = np.where(n > 1, half, np.nan)
    return Curve(mean, mean - half, mean + half, n)


def trial_windows(setting: Setting, n_trials: int) -> dict[str, tuple[int, int] | None]:
    """Inclusive trial ranges (from 1) before, during and after the critical window, clipped to the run;
    None where a range is empty (a window past the last trial, or one starting at trial 1)."""
    if setting.window is None:
        return {name: None for name in WINDOW_NAMES}
    first, last = setting.window
    ranges = {"before": (1, first - 1), "during": (first, last), "after": (last + 1, n_trials)}
    return {name: (lo, min(hi, n_trials)) if lo <= min(hi, n_trials) else None for name, (lo, hi) in ranges.items()}


def window_means(matrix: np.ndarray, trials: tuple[int, int]) -> np.ndarray:
    """Each run's mean steps over the inclusive trial range (runs with no trial there are dropped)."""
    block = matrix[:, trials[0] - 1:trials[1]]
    present = ~np.isnan(block).all(axis=1)
    with np.errstate(invalid="ignore"):
        return np.nanmean(block[present], axis=1) if present.any() else np.zeros(0)


@dataclass(frozen=True)
class Comparison:
    trials: tuple[int, int]
    n_social: int
    n_non_social: int
    mean_social: float
    mean_non_social: float
    p_social_fewer: float | None  # one-sided Mann-Whitney U: social runs need fewer steps
    p_two_sided: float | None
    cliffs_delta: float | None

    @property
    def social_below(self) -> bool:
        return self.mean_social < self.mean_non_social

    @property
    def testable(self) -> bool:
        return self.p_two_sided is not None

    @property
    def significantly_fewer(self) -> bool:
        """Social runs needed fewer steps, one-sided p below ALPHA: what findings 1 and 3 ask for."""
        return self.social_below and self.p_social_fewer < ALPHA

    def as_dict(self) -> dict:
        return {**asdict(self), "trials": list(self.trials)}


def compare(social: np.ndarray, non_social: np.ndarray, trials: tuple[int, int]) -> Comparison:
    """Social vs non-social runs over one trial range (each run contributes its mean over the range)."""
    s, n = window_means(social, trials), window_means(non_social, trials)
    mean_s = float(s.mean()) if len(s) else float("nan")
    mean_n = float(n.mean()) if len(n) else float("nan")
    if len(s) < 2 or len(n) < 2:
        return Comparison(trials, len(s), len(n), mean_s, mean_n, None, None, None)
    less = stats.mannwhitneyu(s, n, alternative="less")
    both = stats.mannwhitneyu(s, n, alternative="two-sided")
    # U counts pairs (social, non-social) with social > non-social, ties as a half.
    delta = 2.0 * float(both.statistic) / (len(s) * len(n)) - 1.0
    return Comparison(trials, len(s), len(n), mean_s, mean_n, _p(less.pvalue), _p(both.pvalue), delta)


def _p(value: float) -> float | None:
    # Identical samples (e.g. every run capped) give NaN: nothing can be told apart.
    return None if np.isnan(value) else float(value)


@dataclass(frozen=True)
class Finding:
    number: int
    setting: str
    claim: str
    status: str  # "holds", "does not hold", "not testable"
    reason: str


def finding_drop(setting: str, during: Comparison | None) -> Finding:
    """(1) The social curve drops below the non-social one during the window."""
    claim = "the social curve drops below the non-social one during the critical window"
    if during is None or not during.testable:
        return Finding(1, setting, claim, "not testable", "too few runs or trials in the window")
    return Finding(1, setting, claim, "holds" if during.significantly_fewer else "does not hold",
                   _fewer_reason("during", during))


def finding_drift_back(setting: str, during: Comparison | None, after: Comparison | None) -> Finding:
    """(2) After the window the social curve drifts back to the non-social one."""
    claim = "after the critical window the social curve drifts back to the non-social one"
    if after is None or not after.testable or during is None or not during.testable:
        return Finding(2, setting, claim, "not testable", "too few runs or trials around the window")
    if not during.significantly_fewer:
        return Finding(2, setting, claim, "not testable",
                       "there was no significant drop during the window to drift back from")
    gap_during = during.mean_social - during.mean_non_social
    gap_after = after.mean_social - after.mean_non_social
    holds = after.p_social_fewer >= ALPHA and abs(gap_after) < abs(gap_during)
    return Finding(2, setting, claim, "holds" if holds else "does not hold",
                   f"after trials {_range(after)}: gap {gap_after:+.0f} steps (during: {gap_during:+.0f}), "
                   f"one-sided p = {after.p_social_fewer:.3g} (needs >= {ALPHA})")


def finding_kept(setting: str, after: Comparison | None) -> Finding:
    """(3) With a learned social-reward model the benefit is kept after the window."""
    claim = "the benefit is kept after the critical window"
    if after is None or not after.testable:
        return Finding(3, setting, claim, "not testable", "too few runs or trials after the window")
    return Finding(3, setting, claim, "holds" if after.significantly_fewer else "does not hold",
                   _fewer_reason("after", after))


def _fewer_reason(window: str, c: Comparison) -> str:
    return (f"{window} trials {_range(c)}: {c.mean_social:.0f} vs {c.mean_non_social:.0f} steps, "
            f"one-sided p = {c.p_social_fewer:.3g} (needs < {ALPHA})")


def _range(c: Comparison) -> str:
    return f"{c.trials[0]}-{c.trials[1]}"


@dataclass(frozen=True)
class SettingAnalysis:
    setting: Setting
    windows: dict[str, Comparison | None]
    findings: list[Finding]


def analyse(matrices: dict[str, np.ndarray], settings: dict[str, Setting], baseline: str,
            n_trials: int) -> list[SettingAnalysis]:
    """Compare every social setting with the baseline and decide the findings that apply to it:
    1 and 2 for settings that only use the human's reward, 3 for those that learn a social model."""
    results = []
    for name, setting in settings.items():
        if not setting.social or name not in matrices:
            continue
        windows = {w: (compare(matrices[name], matrices[baseline], r) if r is not None else None)
                   for w, r in trial_windows(setting, n_trials).items()}
        if setting.learns_social_model:
            findings = [finding_kept(name, windows["after"])]
        else:
            findings = [finding_drop(name, windows["during"]),
                        finding_drift_back(name, windows["during"], windows["after"])]
        results.append(SettingAnalysis(setting, windows, findings))
    return results


def overall(findings: list[Finding], number: int) -> str:
    """One verdict for finding `number` across the settings it applies to."""
    relevant = [f for f in findings if f.number == number]
    testable = [f for f in relevant if f.status != "not testable"]
    if not testable:
        return "not testable"
    if len(testable) == len(relevant) and all(f.status == "holds" for f in testable):
        return "holds"
    parts = [f"{f.status} in {f.setting}" for f in relevant]
    return ("partly holds: " if any(f.status == "holds" for f in testable) else "does not hold: ") + "; ".join(parts)
