"""The channels x populations table of docs/experiments.md ("Which channels survive realistic participants").

    .venv/bin/python bench/participants_table.py DIR    # DIR/<population>-<seed> made by `earl reproduce`

Each DIR/<population>-<seed> is one seed block (`earl reproduce --seed S --population P`, the same arms and
pairs in every block). Per population, the blocks are pooled (block b's run k becomes pair b * pairs + k) and
analysed as `earl reproduce` analyses one directory (`rig.experiment.analysis.analyse`: paired log ratios,
Wilcoxon / TOST, Holm over every primary test of that population). A claim counts only if it holds pooled
and every block's ratio points the same way: "holds" (pooled holds, every block below 1), "reversed"
(pooled reversed, every block above 1), else "not shown" (with the pooled verdict when it was significant
but a block disagreed). Prints a markdown table (and writes DIR/table.md, DIR/table.json).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.csv as pa_csv

from rig.experiment.analysis import analyse, paired_log_ratios, steps_matrix, trial_windows
from rig.settings import Setting

PRIMARY = {1: "during", 3: "after"}  # the window each arm's claim is about (finding 2 is in the Holm family)


def block_matrices(directory: Path) -> tuple[dict[str, np.ndarray], dict, dict[str, Setting]]:
    manifest = json.loads((directory / "manifest.json").read_text())["protocol"]
    settings = {s["name"]: Setting.from_dict(s) for s in map(json.loads, manifest["settings"])}
    table = pa_csv.read_csv(directory / "trials.csv")
    columns = {c: table.column(c).to_pylist() for c in ("setting", "run", "trial", "steps")}
    n = manifest["stop_after_trial"] or manifest["trials"]
    matrices = {
        name: steps_matrix(columns["setting"], columns["run"], columns["trial"], columns["steps"], name, n)
        for name in settings
    }
    return matrices, manifest, settings


def population_rows(blocks: list[Path]) -> tuple[list[dict], int]:
    per_block = [block_matrices(b) for b in blocks]
    settings = per_block[0][2]
    n_trials = per_block[0][1]["stop_after_trial"] or per_block[0][1]["trials"]
    baseline = next(name for name, s in settings.items() if not s.social)
    pooled = {name: np.concatenate([m[name] for m, _, _ in per_block]) for name in settings}
    arms = analyse(pooled, settings, baseline, n_trials)
    rows = []
    for arm in arms:
        for window, comparison in arm.windows.items():
            if comparison is None or comparison.finding not in PRIMARY or PRIMARY[comparison.finding] != window:
                continue
            trials = trial_windows(arm.setting, n_trials)[window]
            ratios = [
                float(np.exp(paired_log_ratios(m[arm.setting.name], m[baseline], trials).mean()))
                for m, _, _ in per_block
            ]
            if comparison.verdict == "holds" and all(r < 1 for r in ratios):
                claim = "holds"
            elif comparison.verdict == "reversed" and all(r > 1 for r in ratios):
                claim = "reversed"
            elif comparison.verdict in ("holds", "reversed"):
                claim = f"not shown (pooled {comparison.verdict}, a block disagrees)"
            else:
                claim = "not shown"
            rows.append(
                {
                    "arm": arm.setting.name,
                    "window": window,
                    "trials": list(trials),
                    "ratio": comparison.ratio,
                    "ci": [comparison.ci_low, comparison.ci_high],
                    "better": comparison.better,
                    "pairs": comparison.pairs,
                    "p_holm": comparison.p_holm,
                    "blocks": ratios,
                    "claim": claim,
                }
            )
    return rows, len(blocks)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    root = Path(argv[0])
    groups: dict[str, list[Path]] = {}
    for d in sorted(root.iterdir()):
        if d.is_dir() and (d / "summary.json").exists():
            population, _, seed = d.name.rpartition("-")
            groups.setdefault(population, []).append(d)
    order = [p for p in ("ideal", "typical", "tired", "inattentive") if p in groups] + sorted(
        set(groups) - {"ideal", "typical", "tired", "inattentive"}
    )
    results = {p: population_rows(groups[p])[0] for p in order}
    lines = [
        "| arm | window | population | ratio | 95% CI | arm better | p Holm | blocks | claim |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    arms = list(dict.fromkeys(r["arm"] for rows in results.values() for r in rows))
    for arm in arms:
        for population in order:
            for r in results[population]:
                if r["arm"] != arm:
                    continue
                p = "" if r["p_holm"] is None else f"{r['p_holm']:.2g}"
                claim = f"**{r['claim']}**" if r["claim"] in ("holds", "reversed") else r["claim"]
                lines.append(
                    f"| {arm} | {r['window']} {r['trials'][0]}-{r['trials'][1]} | {population} | "
                    f"{r['ratio']:.2f} | {r['ci'][0]:.2f}-{r['ci'][1]:.2f} | {r['better']}/{r['pairs']} | "
                    f"{p} | {' / '.join(f'{b:.2f}' for b in r['blocks'])} | {claim} |"
                )
    text = "\n".join(lines) + "\n"
    print(text)
    (root / "table.md").write_text(text)
    (root / "table.json").write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
