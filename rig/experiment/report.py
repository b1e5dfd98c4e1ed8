"""summary.json and summary.md for a finished `earl reproduce` directory."""

from __future__ import annotations

import json
import math
from pathlib import Path

from rig.experiment.analysis import (
    ALPHA,
    BLOCK_RUNS,
    EQUIVALENCE,
    POST_TRIALS,
    WINDOW_NAMES,
    ArmAnalysis,
    finding_verdicts,
)
from rig.experiment.power import does_not_hold_notes, render_note
from rig.files import atomic_write

FINDINGS = {
    1: "an arm without a learned model needs fewer steps during its window (the paper: a and b)",
    2: "after the window it drifts back to the non-social curve (equivalent within +-20%, 15 trials)",
    3: "an arm with a learned social model keeps a benefit after its window (the paper: c, after trial 45)",
}


def build_summary(
    arms: list[ArmAnalysis], meta: dict, capped: dict[str, dict], social_models: dict | None = None
) -> dict:
    """Everything summary.md shows, as JSON-able data. `meta` holds the run's arguments and timing;
    `social_models` the quality of the learned R_social per arm (`rig.experiment.social_model`)."""
    verdicts = finding_verdicts(arms)
    arm_dicts = {
        a.setting.name: {
            "setting": a.setting.as_dict(),
            "windows": {w: (c.as_dict() if c is not None else None) for w, c in a.windows.items()},
        }
        for a in arms
    }
    tests = sum(1 for a in arms for c in a.windows.values() if c is not None and c.finding is not None)
    return {
        "schema": 2,
        "observer": "scripted (a program standing in for the human; not human data)",
        **meta,
        "alpha": ALPHA,
        "equivalence": list(EQUIVALENCE),
        "post_trials": POST_TRIALS,
        "capped_trials": capped,
        "arms": arm_dicts,
        "findings": {str(n): {"claim": claim, "verdicts": verdicts[n]} for n, claim in FINDINGS.items()},
        "does_not_hold": does_not_hold_notes(arm_dicts, tests),  # power and pairs needed (rig.experiment.power)
        "social_models": social_models or {},
    }


def render_markdown(summary: dict) -> str:
    lines = ["# Reproduction of the paper's protocol", ""]
    lines += [f"Observer: **{summary['observer']}**.", ""]
    lines += ["| | |", "|---|---|"]
    blocks = summary.get("blocks") or []
    if blocks:
        lines.append(
            f"| seed blocks | {len(blocks)} (block b: run ids b*{BLOCK_RUNS} + k; a verdict holds only "
            "when the pooled test holds and every block points the same way) |"
        )
    for key in (
        "variant",
        "variant_switches",
        "seed",
        "runs",
        "social_runs",
        "trials",
        "recorded_trials",
        "cap",
        "maze",
        "settings_file",
        "device",
        "engine",
        "precision",
        "command",
    ):
        if key in summary:
            value = summary[key]
            if isinstance(value, dict):  # the variant's switches
                value = ", ".join(f"{k}={v}" for k, v in value.items())
            lines.append(f"| {key.replace('_', ' ')} | `{value}` |")
    timing = summary.get("timing", {})
    if timing:
        # compute_seconds is wall-clock time spent running (summed over sessions), not CPU time
        lines.append(
            f"| run time (wall clock) | {timing['compute_seconds']:.1f} s over {timing['sessions']} session(s) |"
        )
        if "session_wall_seconds" in timing:
            lines.append(
                f"| wall time of the last session | {timing['session_wall_seconds']:.1f} s "
                f"({timing.get('threads', '?')} thread(s)) |"
            )
        lines.append(f"| agent steps | {timing['agent_steps']:,} ({timing['steps_per_second']:,.0f} steps/s) |")
    lines += ["", "## Arms x windows (paired with the non-social run of the same seed)", ""]
    lines += [
        "Ratio: geometric mean over pairs of (arm's mean steps / paired non-social run's) in the window; "
        "< 1 means the arm needed fewer steps. CI: 95% bootstrap. p paired: two-sided Wilcoxon "
        "signed-rank on the log ratios (for the post window of arms without a model: the TOST p of "
        f"equivalence within {summary['equivalence'][0]:g}-{summary['equivalence'][1]:g}). p Holm: "
        "adjusted over all primary tests (the windows marked with a finding). p unpaired: Mann-Whitney "
        "U of the window means (secondary).",
        "",
    ]
    lines += [
        "| arm | window | trials | finding | pairs | ratio | 95% CI | arm better | p paired | p Holm "
        "| verdict | mean steps arm / non-social | p unpaired |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, arm in summary["arms"].items():
        for w in WINDOW_NAMES:
            c = arm["windows"].get(w)
            if c is None:
                continue
            p = c["p_equivalence"] if c["finding"] == 2 else c["p_paired"]
            lines.append(
                f"| {name} | {w} | {c['trials'][0]}-{c['trials'][1]} | {c['finding'] or ''} "
                f"| {c['pairs']} | {_ratio(c['ratio'])} | {_ratio(c['ci_low'])}-{_ratio(c['ci_high'])} "
                f"| {c['better']}/{c['pairs']} | {_p(p)} | {_p(c['p_holm'])} | **{c['verdict']}** "
                f"| {_num(c['mean_arm'])} / {_num(c['mean_non_social'])} | {_p(c['p_unpaired'])} |"
            )
    if blocks:
        lines += render_blocks(summary["arms"], blocks)
    lines += ["", "## Findings", ""]
    for number, finding in summary["findings"].items():
        parts = ", ".join(f"{arm}: **{v}**" for arm, v in finding["verdicts"].items()) or "no arm"
        lines.append(f"{number}. {finding['claim']}: {parts}")
    notes = summary.get("does_not_hold") or []
    if notes:
        lines += [
            "",
            '### "does not hold" is not "no effect": the power of these pairs',
            "",
            "The test did not show the effect with this many pairs. Power and pairs needed are for the "
            "measured effect, at the level the first Holm-corrected test must reach (conservative), by "
            "the normal approximation of the Wilcoxon test (rig/experiment/power.py):",
            "",
        ]
        lines += [f"- {render_note(n)}" for n in notes]
    models = summary.get("social_models") or {}
    if models:
        lines += ["", "## The learned social reward R_social (at the end of each run's window)", ""]
        lines += [
            "| arm | runs | maze mean | at e: happy headings (target +m) | fear headings (target -m) "
            "| neutral headings (0) | RMSE at e |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, m in models.items():
            lines.append(
                f"| {name} | {m['runs']} | {m['maze_mean']:+.3f} | {m['e_happy']:+.3f} | {m['e_fear']:+.3f} "
                f"| {m['e_neutral']:+.3f} | {m['e_rmse']:.3f} |"
            )
        for name, m in models.items():
            lines += [
                "",
                f"Mean R_social over headings and runs, per cell ({name}; `#` wall, values x 100):",
                "",
                "```",
                *m["map_text"],
                "```",
            ]
    lines += ["", "## Capped trials", "", "| setting | capped | of trials |", "|---|---|---|"]
    for name, c in summary["capped_trials"].items():
        lines.append(f"| {name} | {c['capped']} | {c['trials']} |")
    lines += [
        "",
        f"Tests and thresholds are defined in docs/experiments.md. Significance level {summary['alpha']}.",
        "",
    ]
    return "\n".join(lines)


def render_blocks(arms: dict, blocks: list[dict]) -> list[str]:
    """Each block's ratio and paired p (Holm within the block) beside the pooled ones, for the windows
    that test a finding."""
    head = " | ".join(f"block {b['block']}" for b in blocks)
    lines = [
        "",
        "## Seed blocks",
        "",
        "Each block alone: ratio (p Holm within the block). The pooled verdict stands only where every "
        "block points its way (below 1 for holds, above 1 for reversed, inside the margin for equivalent).",
        "",
        f"| arm | window | finding | pooled ratio | {head} | verdict |",
        "|---|---|---|---|" + "---|" * len(blocks) + "---|",
    ]
    for name, arm in arms.items():
        for w in WINDOW_NAMES:
            c = arm["windows"].get(w)
            if c is None or c["finding"] is None:
                continue
            cells = []
            for b in blocks:
                bc = b["arms"].get(name, {}).get(w)
                cells.append("n/a" if bc is None else f"{_ratio(bc['ratio'])} ({_p(bc['p_holm'])})")
            lines.append(
                f"| {name} | {w} | {c['finding']} | {_ratio(c['ratio'])} | {' | '.join(cells)} | **{c['verdict']}** |"
            )
    return lines


def write_summary(out: Path, summary: dict) -> None:
    text = json.dumps(_finite(summary), indent=2, default=_json_default, allow_nan=False)
    atomic_write(out / "summary.json", text + "\n")
    atomic_write(out / "summary.md", render_markdown(summary))


def _finite(value):
    """NaN (a mean over no runs) becomes null: JSON has no NaN and remote readers need plain JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _json_default(value):
    if hasattr(value, "item"):  # numpy scalars
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _num(x: float) -> str:
    return "n/a" if x is None or math.isnan(x) else f"{x:.0f}"


def _p(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3g}"


def _ratio(x: float | None) -> str:
    return "n/a" if x is None or math.isnan(x) else f"{x:.2f}"
