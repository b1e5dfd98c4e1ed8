"""Analysis across participants: the paired comparison of conditions and a mixed-effects model.

The unit is one participant's run of one condition; its outcome is y = log(mean steps over the analysis
window's trials) (the window: `analysis.window`, by default the first social condition's critical window),
the quantity rig.experiment.analysis pairs runs on. Trials inside one run are not independent
observations (the learner carries each into the next), so they are averaged into y before any test.

- Paired (within): per participant d = y(condition) - y(baseline), the baseline being the study's first
  condition; ratio = exp(mean d) with a percentile bootstrap CI, paired Wilcoxon signed-rank
  (rig.experiment.analysis), Holm over the conditions compared.
- Mixed model (statsmodels MixedLM, REML), what fits the design:
  within: y ~ condition + period, random intercept per participant. The intercept absorbs how fast a
  participant's runs are overall (their learner seed, their face); period (1st, 2nd, ... condition of
  the visit) takes out order effects, which the Latin square balances but does not remove.
  between: log steps per window trial ~ condition, random intercept per participant: each participant
  has one condition, so their trials are the repeated measures and the intercept keeps them from
  counting as independent people.
  The condition coefficient is a log ratio of steps; exp() of it and of its 95% CI is the reported ratio.
- Per participant: exp(d) and, descriptive only, a Mann-Whitney U of the window trials' log steps.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats

from rig.experiment.analysis import bootstrap_ratio_ci, holm, wilcoxon_p
from rig.study.schema import Study
from rig.study.store import StudyStore


class ModelError(ValueError):
    """The data cannot carry the model (no variance, too few participants); said in the report."""


@dataclass(frozen=True)
class ModelResult:
    formula: str
    term: str  # the condition's coefficient
    coef: float  # log ratio against the baseline condition
    ci_low: float
    ci_high: float
    p: float | None
    ratio: float
    ratio_low: float
    ratio_high: float
    participants: int
    observations: int
    converged: bool
    warnings: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class PairedResult:
    condition: str
    baseline: str
    pairs: int
    ratio: float
    ci_low: float
    ci_high: float
    fewer_steps: int  # participants with fewer steps in `condition` than in the baseline
    p_wilcoxon: float | None
    p_holm: float | None = None


def collect(study: Study, store: StudyStore) -> tuple[list[dict], list[str]]:
    """Trial rows of every active participant's finished conditions, each with participant, condition,
    period (1-based place in their order) and slot; and the ids with a condition not finished yet."""
    rows, incomplete = [], []
    for p in store.participants():
        states = store.progress(p)
        if any(s.state != "finished" for s in states):
            incomplete.append(p.id)
        for period, s in enumerate(states, 1):
            if s.state != "finished" or s.session is None:
                continue
            for r in s.session.read_trials():
                rows.append({"participant": p.id, "condition": s.condition, "period": period, "slot": p.slot, **r})
    return rows, incomplete


def window_outcomes(rows: list[dict], window: tuple[int, int]) -> dict[tuple[str, str], dict]:
    """(participant, condition) -> {y, period, trials}: y = log mean steps over the window's trials."""
    cells: dict[tuple[str, str], dict] = {}
    for r in rows:
        if window[0] <= r["trial"] <= window[1]:
            cell = cells.setdefault((r["participant"], r["condition"]), {"steps": [], "period": r["period"]})
            cell["steps"].append(float(r["steps"]))
    return {
        k: {
            "y": math.log(np.mean(v["steps"])),
            "period": v["period"],
            "trials": len(v["steps"]),
            "log_steps": [math.log(s) for s in v["steps"]],
        }
        for k, v in cells.items()
        if v["steps"]
    }


def paired(cells: dict[tuple[str, str], dict], conditions: tuple[str, ...]) -> list[PairedResult]:
    baseline, out = conditions[0], []
    people = sorted({p for p, _ in cells})
    for c in conditions[1:]:
        d = np.array(
            [
                cells[(p, c)]["y"] - cells[(p, baseline)]["y"]
                for p in people
                if (p, c) in cells and (p, baseline) in cells
            ]
        )
        low, high = bootstrap_ratio_ci(d)
        out.append(
            PairedResult(
                c,
                baseline,
                len(d),
                float(np.exp(d.mean())) if len(d) else float("nan"),
                low,
                high,
                int((d < 0).sum()),
                wilcoxon_p(d),
            )
        )
    adjusted = holm([r.p_wilcoxon for r in out])
    return [PairedResult(**{**asdict(r), "p_holm": a}) for r, a in zip(out, adjusted)]


def per_participant(cells: dict[tuple[str, str], dict], conditions: tuple[str, ...]) -> list[dict]:
    baseline, out = conditions[0], []
    for p in sorted({p for p, _ in cells}):
        entry: dict = {"participant": p}
        for c in conditions:
            if (p, c) in cells:
                entry[f"steps_{c}"] = float(np.exp(cells[(p, c)]["y"]))
        for c in conditions[1:]:
            if (p, c) in cells and (p, baseline) in cells:
                a, b = cells[(p, c)], cells[(p, baseline)]
                entry[f"ratio_{c}"] = float(np.exp(a["y"] - b["y"]))
                test = (
                    stats.mannwhitneyu(a["log_steps"], b["log_steps"])
                    if min(len(a["log_steps"]), len(b["log_steps"])) > 1
                    else None
                )
                entry[f"p_trials_{c}"] = float(test.pvalue) if test is not None else None
        out.append(entry)
    return out


def fit_model(cells: dict[tuple[str, str], dict], conditions: tuple[str, ...], design: str) -> list[ModelResult]:
    """The design's mixed model (module doc); one result per non-baseline condition. Conditions enter as
    0/1 columns against the baseline (treatment coding), named c1, c2, ... so that any condition name works."""
    import pandas as pd
    import statsmodels.formula.api as smf

    if design == "within":
        frame = pd.DataFrame(
            [{"participant": p, "condition": c, "period": v["period"], "y": v["y"]} for (p, c), v in cells.items()]
        )
    else:
        frame = pd.DataFrame(
            [
                {"participant": p, "condition": c, "period": 1, "y": y}
                for (p, c), v in cells.items()
                for y in v["log_steps"]
            ]
        )
    terms = {c: f"c{k}" for k, c in enumerate(conditions[1:], 1) if (frame["condition"] == c).any()}
    for c, column in terms.items():
        frame[column] = (frame["condition"] == c).astype(float)
    formula = "y ~ " + " + ".join(terms.values()) + (" + C(period)" if frame["period"].nunique() > 1 else "")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            fit = smf.mixedlm(formula, frame, groups=frame["participant"]).fit(reml=True)
        except (np.linalg.LinAlgError, ValueError) as e:  # e.g. no variance at all (every trial capped)
            raise ModelError(f"the mixed model {formula} + (1 | participant) could not be fitted: {e}") from e
    ci = fit.conf_int()
    notes = sorted({str(w.message).splitlines()[0][:200] for w in caught})
    shown = formula
    for c, column in terms.items():
        shown = shown.replace(column, f"[condition = {c}]")
    out = []
    for c, column in terms.items():
        coef, low, high = float(fit.params[column]), float(ci.loc[column, 0]), float(ci.loc[column, 1])
        p = float(fit.pvalues[column]) if np.isfinite(fit.pvalues[column]) else None
        out.append(
            ModelResult(
                formula=f"{shown} + (1 | participant)",
                term=c,
                coef=coef,
                ci_low=low,
                ci_high=high,
                p=p,
                ratio=math.exp(coef),
                ratio_low=math.exp(low),
                ratio_high=math.exp(high),
                participants=int(frame["participant"].nunique()),
                observations=len(frame),
                converged=bool(getattr(fit, "converged", True)),
                warnings=notes,
            )
        )
    return out


def analyse_rows(rows: list[dict], window: tuple[int, int], conditions: tuple[str, ...], design: str) -> dict:
    """Everything `earl study analyse` reports, from trial rows (participant, condition, period, trial, steps)."""
    cells = window_outcomes(rows, window)
    result = {
        "window": list(window),
        "design": design,
        "conditions": list(conditions),
        "participants": sorted({p for p, _ in cells}),
        "model": [],
        "model_error": None,
        "capped": {
            c: [
                sum(
                    1 for r in rows if r["condition"] == c and window[0] <= r["trial"] <= window[1] and r.get("capped")
                ),
                sum(1 for r in rows if r["condition"] == c and window[0] <= r["trial"] <= window[1]),
            ]
            for c in conditions
        },
    }
    try:
        result["model"] = [asdict(m) for m in fit_model(cells, conditions, design)]
    except ModelError as e:
        result["model_error"] = str(e)
    if design == "within":
        result["paired"] = [asdict(r) for r in paired(cells, conditions)]
        result["per_participant"] = per_participant(cells, conditions)
    else:
        result["groups"] = {
            c: {
                "participants": sum(1 for _, k in cells if k == c),
                "mean_steps": float(np.exp(np.mean([v["y"] for (_, k), v in cells.items() if k == c]))),
            }
            for c in conditions
            if any(k == c for _, k in cells)
        }
    return result


def analyse(study: Study, store: StudyStore, out: Path, *, figures: bool = True) -> dict:
    """Collect, analyse, write summary.json, report.md and the figures under `out`."""
    rows, incomplete = collect(study, store)
    if study.design == "within":  # the paired analysis needs every condition of a participant
        rows = [r for r in rows if r["participant"] not in incomplete]
    if not rows:
        raise ValueError("no participant has finished every condition yet: nothing to analyse")
    result = analyse_rows(rows, study.window, study.condition_names, study.design)
    result["study"] = study.name
    result["left_out_incomplete"] = incomplete
    result["withdrawn"] = store.withdrawn_count()
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(result, indent=1) + "\n")
    if figures:
        from rig.study.figures import plot_participants, plot_pooled

        result["figures"] = [
            str(p.relative_to(out))
            for p in plot_participants(out / "participants", rows, study) + [plot_pooled(out, rows, study)]
        ]
    (out / "report.md").write_text(report(result, study))
    return result


def _p(p: float | None) -> str:
    return "n/a" if p is None else f"{p:.3g}"


def report(result: dict, study: Study) -> str:
    w = result["window"]
    lines = [
        f"# Study {study.name}: analysis",
        "",
        f"Design {study.design}, conditions {', '.join(result['conditions'])} (baseline "
        f"{result['conditions'][0]}); analysis window trials {w[0]}-{w[1]}; {len(result['participants'])} "
        f"participants analysed, {len(result['left_out_incomplete'])} left out as incomplete "
        f"({', '.join(result['left_out_incomplete']) or 'none'}), {result['withdrawn']} withdrawn (no data kept).",
        "",
        "Outcome: y = log(mean steps over the window) per participant and condition; ratios are "
        "geometric means of steps against the baseline (below 1: fewer steps, faster learning).",
        "Window trials that hit the step cap (agent.cap; their steps are the cap, a floor on the truth): "
        + ", ".join(f"{c} {n}/{total}" for c, (n, total) in result["capped"].items())
        + ".",
        "",
    ]
    if "paired" in result:
        lines += [
            "## Paired comparison (pooled)",
            "",
            "| condition | pairs | ratio | 95% bootstrap CI | fewer steps | Wilcoxon p | Holm p |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in result["paired"]:
            lines.append(
                f"| {r['condition']} vs {r['baseline']} | {r['pairs']} | {r['ratio']:.3f} | "
                f"{r['ci_low']:.3f}-{r['ci_high']:.3f} | {r['fewer_steps']}/{r['pairs']} | "
                f"{_p(r['p_wilcoxon'])} | {_p(r['p_holm'])} |"
            )
        lines += ["", "## Per participant", ""]
        conds = result["conditions"]
        head = [
            "participant",
            *[f"steps {c}" for c in conds],
            *[f"ratio {c}" for c in conds[1:]],
            *[f"trials MWU p {c} (descriptive)" for c in conds[1:]],
        ]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for e in result["per_participant"]:
            cells = [
                e["participant"],
                *[f"{e.get(f'steps_{c}', float('nan')):.1f}" for c in conds],
                *[f"{e.get(f'ratio_{c}', float('nan')):.3f}" for c in conds[1:]],
                *[_p(e.get(f"p_trials_{c}")) for c in conds[1:]],
            ]
            lines.append("| " + " | ".join(cells) + " |")
    else:
        lines += ["## Groups", "", "| condition | participants | geometric mean steps |", "|---|---|---|"]
        for c, g in result["groups"].items():
            lines.append(f"| {c} | {g['participants']} | {g['mean_steps']:.1f} |")
    lines += ["", "## Mixed-effects model", ""]
    if result["model_error"]:
        lines.append(f"Not fitted: {result['model_error']}")
    for m in result["model"]:
        lines += [
            f"`{m['formula']}` (statsmodels MixedLM, REML; {m['participants']} participants, "
            f"{m['observations']} observations{'' if m['converged'] else ', DID NOT CONVERGE'})",
            "",
            f"- {m['term']} vs {result['conditions'][0]}: coefficient {m['coef']:+.3f} (95% CI "
            f"{m['ci_low']:+.3f} to {m['ci_high']:+.3f}, p {_p(m['p'])}): steps ratio {m['ratio']:.3f} "
            f"({m['ratio_low']:.3f}-{m['ratio_high']:.3f})",
        ]
        if m["warnings"]:
            lines.append(f"- fit warnings: {'; '.join(m['warnings'])}")
    if result.get("figures"):
        lines += ["", "## Figures", ""] + [f"- [{f}]({f})" for f in result["figures"]]
    return "\n".join(lines) + "\n"
