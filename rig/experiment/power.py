"""What a "does not hold" can mean: the power of the paired test, and the pairs an effect of the measured size needs.

`earl reproduce --quick` runs 8 pairs; a finding whose effect is real but small then reads "does not hold"
although 8 pairs could not have shown it. For each primary window whose verdict is "does not hold", the
summary states the pairs needed for POWER at the level the first of the m Holm-corrected tests must reach
(alpha / m: conservative, the later tests of Holm's step-down get more), and the power the run had.

The effect size is the measured one: dz = mean(d) / sd(d) of the paired log ratios d, with sd(d) taken back
from the window's 95% bootstrap CI of mean d (half-width = z * sd / sqrt(n)), so it needs nothing but the
numbers summary.json already holds. Power uses the normal approximation of the paired Wilcoxon test: a
t-test's n divided by the Wilcoxon's asymptotic relative efficiency 3/pi (normal differences).
"""

from __future__ import annotations

import math


from rig.experiment.analysis import ALPHA, CONFIDENCE

POWER = 0.8
WILCOXON_EFFICIENCY = 3 / math.pi  # asymptotic relative efficiency to the t-test, normal differences
MAX_PAIRS = 100_000  # beyond this an effect is "too small to test" rather than a number


def effect_size(pairs: int, ratio: float, ci_low: float, ci_high: float) -> float | None:
    """dz of the paired log ratios, from the geometric-mean ratio and its bootstrap CI; None if unknown."""
    from scipy import special  # norm.ppf is special.ndtri, norm.cdf special.ndtr; scipy loads when used

    values = (ratio, ci_low, ci_high)
    if pairs < 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in values):
        return None
    z = special.ndtri(0.5 + CONFIDENCE / 2)
    sd = (math.log(ci_high) - math.log(ci_low)) / (2 * z) * math.sqrt(pairs)
    if sd <= 0:
        return None
    return math.log(ratio) / sd


def power_of(dz: float, pairs: int, alpha: float) -> float:
    """Two-sided power of the paired Wilcoxon test with `pairs` pairs for effect dz (normal approximation)."""
    from scipy import special  # norm.ppf is special.ndtri, norm.cdf special.ndtr; scipy loads when used

    shift = abs(dz) * math.sqrt(pairs * WILCOXON_EFFICIENCY)
    z = special.ndtri(1 - alpha / 2)
    return float(special.ndtr(shift - z) + special.ndtr(-shift - z))


def pairs_needed(dz: float, alpha: float, power: float = POWER) -> int | None:
    """The smallest number of pairs with at least `power` for effect dz at `alpha`; None when beyond MAX_PAIRS."""
    from scipy import special  # norm.ppf is special.ndtri, norm.cdf special.ndtr; scipy loads when used

    if dz == 0:
        return None
    z = special.ndtri(1 - alpha / 2) + special.ndtri(power)
    n = max(2, math.ceil((z / abs(dz)) ** 2 / WILCOXON_EFFICIENCY))
    while n > 2 and power_of(dz, n - 1, alpha) >= power:  # the approximation's exact crossing
        n -= 1
    return n if n <= MAX_PAIRS else None


def does_not_hold_notes(arms: dict[str, dict], tests: int) -> list[dict]:
    """For each primary window of summary["arms"] whose verdict is "does not hold": the measured effect, the
    power this run had and the pairs needed (at ALPHA / tests)."""
    alpha = ALPHA / max(tests, 1)
    notes = []
    for name, arm in arms.items():
        for window, c in arm["windows"].items():
            if c is None or c.get("finding") is None or c.get("verdict") != "does not hold":
                continue
            dz = effect_size(c["pairs"], c["ratio"], c["ci_low"], c["ci_high"])
            notes.append(
                {
                    "arm": name,
                    "window": window,
                    "finding": c["finding"],
                    "pairs": c["pairs"],
                    "ratio": c["ratio"],
                    "effect_size": dz,
                    "alpha": alpha,
                    "power_target": POWER,
                    "power": power_of(dz, c["pairs"], alpha) if dz is not None else None,
                    "pairs_needed": pairs_needed(dz, alpha) if dz is not None else None,
                }
            )
    return notes


def render_note(note: dict) -> str:
    head = f"{note['arm']}, {note['window']} window (finding {note['finding']}), {note['pairs']} pairs"
    if note["effect_size"] is None:
        return f"{head}: the effect size cannot be estimated (no spread between the pairs)."
    effect = f"the measured ratio {note['ratio']:.3f} is an effect of dz = {note['effect_size']:+.2f}"
    power = f"{note['pairs']} pairs had a power of {note['power']:.0%} to show it at alpha {note['alpha']:.3g}"
    if note["pairs_needed"] is None:
        need = "no practical number of pairs would show an effect this small"
    else:
        need = f"about {note['pairs_needed']:,} pairs would give {note['power_target']:.0%} power"
    return f"{head}: {effect}; {power}; {need}."
