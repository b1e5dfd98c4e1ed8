"""summary.json and summary.md for a finished `earl reproduce` directory."""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path

from rig.experiment.analysis import ALPHA, WINDOW_NAMES, SettingAnalysis, overall
from rig.files import atomic_write

FINDINGS = {
    1: "in a and b the social curve drops below the non-social one during the window",
    2: "after the window a and b drift back to the non-social curve",
    3: "in c the benefit is kept after the window (trial 45)",
}


def build_summary(analyses: list[SettingAnalysis], meta: dict, capped: dict[str, dict]) -> dict:
    """Everything summary.md shows, as JSON-able data. `meta` holds the run's arguments and timing."""
    findings = [f for a in analyses for f in a.findings]
    return {
        "schema": 1,
        "observer": "scripted (a program standing in for the human; not human data)",
        **meta,
        "alpha": ALPHA,
        "capped_trials": capped,
        "settings": {
            a.setting.name: {
                "magnitude": a.setting.magnitude,
                "window": list(a.setting.window),
                "learns_social_model": a.setting.learns_social_model,
                "windows": {w: (c.as_dict() if c is not None else None) for w, c in a.windows.items()},
                "findings": [asdict(f) for f in a.findings],
            }
            for a in analyses
        },
        "findings": {str(n): {"claim": claim, "verdict": overall(findings, n)} for n, claim in FINDINGS.items()},
    }


def render_markdown(summary: dict) -> str:
    lines = ["# Reproduction of the paper's protocol", ""]
    lines += [f"Observer: **{summary['observer']}**.", ""]
    lines += ["| | |", "|---|---|"]
    for key in ("variant", "seed", "runs", "social_runs", "trials", "cap", "maze", "settings_file", "device",
                "engine", "command"):
        if key in summary:
            lines.append(f"| {key.replace('_', ' ')} | `{summary[key]}` |")
    timing = summary.get("timing", {})
    if timing:
        lines.append(f"| compute time | {timing['compute_seconds']:.1f} s over {timing['sessions']} session(s) |")
        if "session_wall_seconds" in timing:
            lines.append(f"| wall time of the last session | {timing['session_wall_seconds']:.1f} s "
                         f"({timing.get('threads', '?')} torch thread(s)) |")
        lines.append(f"| agent steps | {timing['agent_steps']:,} ({timing['steps_per_second']:,.0f} steps/s) |")
    lines += ["", "## Findings", ""]
    for number, finding in summary["findings"].items():
        lines.append(f"{number}. {finding['claim']}: **{finding['verdict']}**")
    for name, s in summary["settings"].items():
        first, last = s["window"]
        lines += ["", f"## Setting {name} (m = {s['magnitude']:g}, window {first}-{last}"
                      f"{', learned social model' if s['learns_social_model'] else ''})", ""]
        lines += ["| window | trials | runs (social / non-social) | mean steps social | mean steps non-social "
                  "| p (social fewer) | p (two-sided) | Cliff's delta |",
                  "|---|---|---|---|---|---|---|---|"]
        for w in WINDOW_NAMES:
            c = s["windows"][w]
            if c is None:
                lines.append(f"| {w} | none | | | | | | |")
                continue
            lines.append(f"| {w} | {c['trials'][0]}-{c['trials'][1]} | {c['n_social']} / {c['n_non_social']} "
                         f"| {_num(c['mean_social'])} | {_num(c['mean_non_social'])} | {_p(c['p_social_fewer'])} "
                         f"| {_p(c['p_two_sided'])} | {_delta(c['cliffs_delta'])} |")
        lines.append("")
        for f in s["findings"]:
            lines.append(f"- finding {f['number']} ({f['claim']}): **{f['status']}**; {f['reason']}")
    lines += ["", "## Capped trials", "", "| setting | capped | of trials |", "|---|---|---|"]
    for name, c in summary["capped_trials"].items():
        lines.append(f"| {name} | {c['capped']} | {c['trials']} |")
    lines += ["", "Tests and thresholds are defined in docs/experiments.md. "
              f"Significance level {summary['alpha']}; Cliff's delta < 0 means the social runs needed fewer steps.",
              ""]
    return "\n".join(lines)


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


def _delta(x: float | None) -> str:
    return "n/a" if x is None else f"{x:+.2f}"
