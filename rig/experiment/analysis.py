"""Statistics for the paper's protocol: learning curves, paired window comparisons, and the three findings.

Everything here works on per-trial rows (setting, run, trial, steps, ...) as written by `earl reproduce`
and is defined precisely in docs/experiments.md. In short:

- A setting's curve is, per run, the moving average of steps over 6 trials (centred: trials t-3..t+2,
  fewer at the ends), then the mean over runs with a 95% t-interval of that mean.
- Run k of every arm shares its seed with non-social run k and is the same run until its window opens,
  so a window (before, during, post = the 15 trials after it, after = the rest of the run) is compared
  pair by pair: d_k = log(mean steps of arm run k / mean steps of non-social run k) over the window's
  trials. Ratio = exp(mean d) (a geometric mean) with a percentile bootstrap CI; paired Wilcoxon
  signed-rank test on d (two-sided); Holm's correction over the primary tests.
- Finding 1 (an arm without a learned model: fewer steps during the window) and finding 3 (an arm with
  one: fewer steps after it) hold when the ratio is below 1 with Holm-adjusted p < ALPHA, and are
  "reversed" when it is above 1 with Holm-adjusted p < ALPHA. Finding 2 (drift back) is an equivalence
  test: two one-sided Wilcoxon tests (TOST) that the post-window ratio lies within [0.8, 1.2].
- The unpaired Mann-Whitney U comparison of the runs' window means stays as a secondary figure.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass

import numpy as np

from rig.settings import Setting

ALPHA = 0.05
SMOOTHING = 6  # trials in the moving average: the paper's width (its alignment, centred, is docs/experiments.md's)
CONFIDENCE = 0.95
WINDOW_NAMES = ("before", "during", "post", "after")
POST_TRIALS = 15  # finding 2's window: the 15 trials after the critical window
EQUIVALENCE = (0.8, 1.2)  # finding 2's margin on the ratio (+-20%)
BOOTSTRAP = 10_000  # resamples of the pairs for the ratio's CI
BOOTSTRAP_SEED = 0


def steps_matrix(
    settings: list[str], runs: list[int], trials: list[int], steps: list[float], setting: str, n_trials: int
) -> np.ndarray:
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
        from scipy import special  # stats.t.ppf is special.stdtrit; scipy.stats alone takes 0.7 s to import

        half = special.stdtrit(np.maximum(n - 1, 1), 0.5 + CONFIDENCE / 2) * sd / np.sqrt(n)
    half = np.where(n > 1, half, np.nan)
    return Curve(mean, mean - half, mean + half, n)


def trial_windows(setting: Setting, n_trials: int) -> dict[str, tuple[int, int] | None]:
    """Inclusive trial ranges (from 1) before, during, just after (post: POST_TRIALS trials) and after the
    critical window, clipped to the run; None where a range is empty (a window past the last trial, or one
    starting at trial 1)."""
    if setting.window is None:
        return {name: None for name in WINDOW_NAMES}
    first, last = setting.window
    ranges = {
        "before": (1, first - 1),
        "during": (first, last),
        "post": (last + 1, last + POST_TRIALS),
        "after": (last + 1, n_trials),
    }
    return {name: (lo, min(hi, n_trials)) if lo <= min(hi, n_trials) else None for name, (lo, hi) in ranges.items()}


def window_means(matrix: np.ndarray, trials: tuple[int, int]) -> np.ndarray:
    """Each run's mean steps over the inclusive trial range (runs with no trial there are dropped)."""
    block = matrix[:, trials[0] - 1 : trials[1]]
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

    def as_dict(self) -> dict:
        return {**asdict(self), "trials": list(self.trials)}


def compare(social: np.ndarray, non_social: np.ndarray, trials: tuple[int, int]) -> Comparison:
    """Social vs non-social runs over one trial range (each run contributes its mean over the range)."""
    s, n = window_means(social, trials), window_means(non_social, trials)
    mean_s = float(s.mean()) if len(s) else float("nan")
    mean_n = float(n.mean()) if len(n) else float("nan")
    if len(s) < 2 or len(n) < 2:
        return Comparison(trials, len(s), len(n), mean_s, mean_n, None, None, None)
    from scipy import stats  # here, not at the top: the dashboard's moving average needs no scipy

    less = stats.mannwhitneyu(s, n, alternative="less")
    both = stats.mannwhitneyu(s, n, alternative="two-sided")
    # U counts pairs (social, non-social) with social > non-social, ties as a half.
    delta = 2.0 * float(both.statistic) / (len(s) * len(n)) - 1.0
    return Comparison(trials, len(s), len(n), mean_s, mean_n, _p(less.pvalue), _p(both.pvalue), delta)


def _p(value: float) -> float | None:
    # Identical samples (e.g. every run capped) give NaN: nothing can be told apart.
    return None if np.isnan(value) else float(value)


# --- paired statistics ---------------------------------------------------------------------------------


def paired_log_ratios(arm: np.ndarray, non_social: np.ndarray, trials: tuple[int, int]) -> np.ndarray:
    """d_k = log(window mean of arm run k / window mean of non-social run k), for the runs both have.
    Rows are runs in run-id order (`steps_matrix`); the arm's run k is paired with non-social run k."""
    n = min(len(arm), len(non_social))
    a = arm[:n, trials[0] - 1 : trials[1]]
    b = non_social[:n, trials[0] - 1 : trials[1]]
    keep = ~(np.isnan(a).all(axis=1) | np.isnan(b).all(axis=1))
    with np.errstate(invalid="ignore"):
        return np.log(np.nanmean(a[keep], axis=1) / np.nanmean(b[keep], axis=1)) if keep.any() else np.zeros(0)


def wilcoxon_p(d: np.ndarray, alternative: str = "two-sided", method: str = "auto") -> float | None:
    """Paired Wilcoxon signed-rank test of d against 0 (scipy's defaults: zero differences dropped);
    None when it cannot be computed (fewer than 2 pairs, or every difference 0). `method`: scipy's (`earl
    plan` asks for "approx" on resampled studies with ties, where "auto" would run a slow permutation test)."""
    d = np.asarray(d, dtype=np.float64)
    if len(d) < 2 or not np.any(d != 0):
        return None
    from scipy import stats

    return _p(stats.wilcoxon(d, alternative=alternative, method=method).pvalue)


def bootstrap_mean_ci(
    d: np.ndarray, resamples: int = BOOTSTRAP, seed: int = BOOTSTRAP_SEED, confidence: float = CONFIDENCE
) -> tuple[float, float]:
    """Percentile bootstrap CI of mean d, resampling pairs (fixed seed: the summary is reproducible)."""
    d = np.asarray(d, dtype=np.float64)
    if len(d) < 2:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, len(d), size=(resamples, len(d)))].mean(axis=1)
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(means, [tail, 100 - tail])
    return float(low), float(high)


def bootstrap_ratio_ci(
    d: np.ndarray, resamples: int = BOOTSTRAP, seed: int = BOOTSTRAP_SEED, confidence: float = CONFIDENCE
) -> tuple[float, float]:
    """Percentile bootstrap CI of exp(mean d), resampling pairs (fixed seed: the summary is reproducible)."""
    low, high = bootstrap_mean_ci(d, resamples, seed, confidence)
    return float(np.exp(low)), float(np.exp(high))


def equivalence_p(d: np.ndarray, bounds: tuple[float, float] = EQUIVALENCE, method: str = "auto") -> float | None:
    """TOST with Wilcoxon signed-rank tests: the larger of p(d > log low) and p(d < log high). Small
    means the ratio lies inside the bounds. `method` as in `wilcoxon_p`."""
    d = np.asarray(d, dtype=np.float64)
    if len(d) < 2:
        return None
    low, high = np.log(bounds[0]), np.log(bounds[1])
    from scipy import stats

    p_low = stats.wilcoxon(d - low, alternative="greater", method=method).pvalue
    p_high = stats.wilcoxon(d - high, alternative="less", method=method).pvalue
    return _p(max(p_low, p_high))


def holm(p_values: list[float | None]) -> list[float | None]:
    """Holm's step-down adjustment (None entries are not tests and stay None)."""
    tested = {k: p for k, p in enumerate(p_values) if p is not None}
    adjusted: list[float | None] = [None] * len(p_values)
    running = 0.0
    m = len(tested)
    for rank, k in enumerate(sorted(tested, key=tested.__getitem__)):
        running = max(running, min(1.0, (m - rank) * tested[k]))
        adjusted[k] = running
    return adjusted


# What each arm's windows test: findings 1 and 2 for arms without a learned model, 3 for arms with one.
ROLES = {False: {"during": 1, "post": 2}, True: {"after": 3}}


@dataclass(frozen=True)
class PairedWindow:
    window: str
    trials: tuple[int, int]
    pairs: int
    ratio: float  # exp(mean log ratio): geometric mean of arm / paired non-social window means
    ci_low: float
    ci_high: float
    better: int  # pairs in which the arm needed fewer steps
    p_paired: float | None  # two-sided paired Wilcoxon signed-rank
    p_equivalence: float | None  # TOST within EQUIVALENCE (finding 2's test)
    mean_arm: float
    mean_non_social: float
    p_unpaired: float | None  # two-sided Mann-Whitney U of the window means (secondary)
    finding: int | None  # which finding this window tests (None: descriptive)
    p_holm: float | None = None  # Holm-adjusted p of this window's primary test
    verdict: str = ""

    def as_dict(self) -> dict:
        return {**asdict(self), "trials": list(self.trials)}


def paired_window(
    name: str, arm: np.ndarray, non_social: np.ndarray, trials: tuple[int, int], finding: int | None
) -> PairedWindow:
    d = paired_log_ratios(arm, non_social, trials)
    ratio = float(np.exp(d.mean())) if len(d) else float("nan")
    low, high = bootstrap_ratio_ci(d)
    unpaired = compare(arm, non_social, trials)
    return PairedWindow(
        name,
        trials,
        len(d),
        ratio,
        low,
        high,
        int(np.sum(d < 0)),
        wilcoxon_p(d),
        equivalence_p(d) if finding == 2 else None,
        unpaired.mean_social,
        unpaired.mean_non_social,
        unpaired.p_two_sided,
        finding,
    )


def primary_p(w: PairedWindow) -> float | None:
    return w.p_equivalence if w.finding == 2 else w.p_paired


def verdict(w: PairedWindow) -> str:
    """The rules of docs/experiments.md. Primary windows use the Holm-adjusted p, others the plain one."""
    if w.pairs < 2:
        return "not testable"
    if w.finding == 2:
        return "equivalent" if w.p_holm is not None and w.p_holm < ALPHA else "not shown equivalent"
    if w.p_paired is None:  # every pair had the same mean: the arm's runs did what the non-social ones did
        return "identical" if w.finding is None else "does not hold"
    if w.finding is None:
        if w.p_paired >= ALPHA:
            return "no difference"
        return "fewer steps" if w.ratio < 1 else "more steps"
    if w.p_holm is not None and w.p_holm < ALPHA:  # a primary test always has its Holm p
        return "holds" if w.ratio < 1 else "reversed"
    return "does not hold"


@dataclass(frozen=True)
class ArmAnalysis:
    setting: Setting
    windows: dict[str, PairedWindow | None]


def analyse(
    matrices: dict[str, np.ndarray], settings: dict[str, Setting], baseline: str, n_trials: int
) -> list[ArmAnalysis]:
    """Every social arm against the baseline, window by window, paired; Holm over all primary tests."""
    arms = []
    for name, setting in settings.items():
        if not setting.social or name not in matrices:
            continue
        roles = ROLES[setting.learns_social_model]
        windows = {
            w: (paired_window(w, matrices[name], matrices[baseline], r, roles.get(w)) if r is not None else None)
            for w, r in trial_windows(setting, n_trials).items()
        }
        arms.append(ArmAnalysis(setting, windows))
    primary = [(a, w) for a in arms for w, c in a.windows.items() if c is not None and c.finding is not None]
    adjusted = holm([primary_p(a.windows[w]) for a, w in primary])
    for (a, w), p in zip(primary, adjusted):
        window = a.windows[w]
        assert window is not None  # primary holds windows that exist
        a.windows[w] = dataclasses.replace(window, p_holm=p)
    for a in arms:
        for w, c in a.windows.items():
            if c is not None:
                a.windows[w] = dataclasses.replace(c, verdict=verdict(c))
    return arms


def finding_verdicts(arms: list[ArmAnalysis]) -> dict[int, dict[str, str]]:
    """Per finding, per arm it applies to, the verdict of its primary window (finding 2 is only asked
    where finding 1 holds: without a drop there is nothing to drift back from)."""
    out: dict[int, dict[str, str]] = {1: {}, 2: {}, 3: {}}
    for a in arms:
        name = a.setting.name
        for w in a.windows.values():
            if w is None or w.finding is None:
                continue
            out[w.finding][name] = w.verdict
        for number, window in ((1, "during"), (2, "post"), (3, "after")):
            if a.windows.get(window) is None and number in ROLES[a.setting.learns_social_model].values():
                out[number][name] = "not testable"
        if 2 in out and name in out[2] and out[1].get(name) != "holds":
            out[2][name] = f"not testable (finding 1 {out[1].get(name, 'not testable')}); post window " + out[2][name]
    return out


# --- seed blocks ---------------------------------------------------------------------------------------

# Block b of a protocol holds run ids b * BLOCK_RUNS + k (k = 0 .. runs - 1), each with the seed
# `run_seed(seed, id)` = seed * 1_000_003 + id: blocks never share a seed with each other nor, while
# MAX_BLOCKS * BLOCK_RUNS stays below run_seed's stride of 1_000_003, with any block of another --seed.
# Block 0 is the single-block protocol of before, unchanged.
BLOCK_RUNS = 10_000
MAX_BLOCKS = 100


def block_of(run: int) -> int:
    return int(run) // BLOCK_RUNS


def block_run_ids(blocks: int, runs: int) -> list[int]:
    """The run ids of `runs` runs in each of `blocks` blocks, block by block."""
    return [b * BLOCK_RUNS + k for b in range(blocks) for k in range(runs)]


def pooled_matrix(
    settings: list[str],
    runs: list[int],
    trials: list[int],
    steps: list[float],
    setting: str,
    n_trials: int,
    ids: list[int],
) -> np.ndarray:
    """`steps_matrix` with one row per run id in `ids` (NaN rows where the setting has no such run): every
    arm's matrix over the same ids keeps pairs aligned by run id when arms have different run counts."""
    matrix = np.full((len(ids), n_trials), np.nan)
    s, run, trial = np.asarray(settings), np.asarray(runs), np.asarray(trials)
    value = np.asarray(steps, dtype=np.float64)
    mask = (s == setting) & (trial >= 1) & (trial <= n_trials) & np.isin(run, ids)
    order = np.asarray(ids)
    rows = np.searchsorted(order, run[mask])
    matrix[rows, trial[mask] - 1] = value[mask]
    return matrix


def block_agreement(pooled: PairedWindow, blocks: list[PairedWindow | None]) -> str:
    """The pooled verdict, kept only when every block points the same way (docs/experiments.md): a ratio
    below 1 in each block for "holds" / "fewer steps", above 1 for "reversed" / "more steps", inside the
    equivalence margin for "equivalent". With one block the pooled verdict stands as it is."""
    v = pooled.verdict
    if len(blocks) < 2:
        return v
    ratios = [b.ratio if b is not None else float("nan") for b in blocks]
    if v in ("holds", "fewer steps"):
        agree = [r < 1 for r in ratios]
    elif v in ("reversed", "more steps"):
        agree = [r > 1 for r in ratios]
    elif v == "equivalent":
        agree = [EQUIVALENCE[0] <= r <= EQUIVALENCE[1] for r in ratios]
    else:
        return v
    if all(agree):
        return v
    against = ", ".join(str(b + 1) for b, ok in enumerate(agree) if not ok)
    if v == "equivalent":
        return f"not shown equivalent (pooled equivalent; block {against} outside the margin)"
    outcome = "does not hold" if pooled.finding is not None else "mixed"
    return f"{outcome} (pooled {v}; block {against} the other way)"


def analyse_blocks(
    pooled: dict[str, np.ndarray],
    per_block: list[dict[str, np.ndarray]],
    settings: dict[str, Setting],
    baseline: str,
    n_trials: int,
) -> tuple[list[ArmAnalysis], list[list[ArmAnalysis]]]:
    """`analyse` on the pooled pairs and on each block alone (each with its own Holm correction); the
    pooled verdicts then pass `block_agreement`. Returns (pooled arms, arms of each block)."""
    arms = analyse(pooled, settings, baseline, n_trials)
    blocks = [analyse(m, settings, baseline, n_trials) for m in per_block] if len(per_block) > 1 else []
    for k, a in enumerate(arms):
        for w, c in a.windows.items():
            if c is not None and blocks:
                a.windows[w] = dataclasses.replace(c, verdict=block_agreement(c, [b[k].windows.get(w) for b in blocks]))
    return arms, blocks
