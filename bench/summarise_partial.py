"""Paired summary of an unfinished `earl reproduce` directory, over the trials that every run has finished.

    .venv/bin/python bench/summarise_partial.py DIR     # writes DIR/partial_summary.md and .json

For a protocol that could not finish in the time there was (interrupt it first: Ctrl-C checkpoints it, and
rerunning the same `earl reproduce` command continues it later). The table uses only trials 1..H, where H
is the last trial that every run of every arm has recorded, so windows past H are missing or cut short
(the summary says which trials each window covers). R_social's quality is taken from the checkpoint, for
the runs already past their window (R_social is frozen then).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pyarrow.csv as pa_csv

from rig import checkpoint
from rig.agent import core
from rig.agent.variants import get_variant
from rig.experiment import social_model
from rig.experiment.analysis import analyse, steps_matrix
from rig.experiment.reproduce import CHECKPOINT_KIND
from rig.experiment.report import build_summary, render_markdown
from rig.experiment.reproduce import SCHEMA
from rig.settings import Setting
from rig.files import atomic_write
from rig.world.maze import load_maze


def social_models(out: Path, settings: dict[str, Setting], protocol: dict) -> dict:
    """R_social's quality per arm, from the checkpoint's runs that are past their window."""
    runner = checkpoint.load(out / "checkpoint.pt", CHECKPOINT_KIND)["runner"]
    engine, specs = runner["engine"], runner["specs"]
    columns = slice(core.SOCIAL * core.HIDDEN, (core.SOCIAL + 1) * core.HIDDEN)
    weights = {int(k): {n: v.numpy() for n, v in w.items()} for k, w in runner.get("finished_models", {}).items()}
    for slot, index in enumerate(runner["slot_spec"]):
        setting = Setting.from_dict(specs[index][0]) if index >= 0 else None
        if setting is not None and setting.learns_social_model and setting.after_window(int(engine["trial"][slot])):
            weights[index] = {
                "w1": engine["w1t"][slot][:, columns].T.double().numpy(),
                "b1": engine["b1"][slot][columns].double().numpy(),
                "w2": engine["w2"][slot][core.SOCIAL].double().numpy(),
                "b2": engine["b2"][slot][core.SOCIAL].double().numpy(),
            }
    maze = load_maze(protocol["maze"])
    centre = get_variant(protocol["variant"]).centre_inputs
    out_models = {}
    for name, setting in settings.items():
        runs = [w for i, w in sorted(weights.items()) if specs[i][0]["name"] == name]
        if runs:
            out_models[name] = social_model.quality(maze, runs, setting.magnitude, centre)
    return out_models


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    args = parser.parse_args()
    protocol = json.loads((args.out / "manifest.json").read_text())["protocol"]
    settings = {s.name: s for s in (Setting.from_dict(json.loads(text)) for text in protocol["settings"])}
    table = pa_csv.read_csv(args.out / "trials.csv", convert_options=pa_csv.ConvertOptions(column_types=SCHEMA))
    columns = {name: table.column(name).to_pylist() for name in ("setting", "run", "trial", "steps")}
    last: dict[tuple[str, int], int] = {}
    for name, run, trial in zip(columns["setting"], columns["run"], columns["trial"]):
        last[(name, run)] = max(last.get((name, run), 0), trial)
    expected = sum(protocol["social_runs"] if s.social else protocol["runs"] for s in settings.values())
    horizon = min(last.values()) if len(last) == expected else 0
    matrices = {
        name: steps_matrix(columns["setting"], columns["run"], columns["trial"], columns["steps"], name, horizon)
        for name in settings
    }
    baseline = next(name for name, s in settings.items() if not s.social)
    meta = {key: protocol[key] for key in ("variant", "seed", "runs", "social_runs", "trials", "cap", "maze")}
    meta["recorded_trials"] = horizon
    meta["command"] = f"partial: trials 1-{horizon} of every run, from {args.out}"
    summary = build_summary(
        analyse(matrices, settings, baseline, horizon), meta, {}, social_models(args.out, settings, protocol)
    )
    atomic_write(args.out / "partial_summary.json", json.dumps(summary, indent=2, default=float) + "\n")
    atomic_write(args.out / "partial_summary.md", render_markdown(summary))
    print(f"trials 1-{horizon} of {len(last)} runs: {args.out / 'partial_summary.md'}")


if __name__ == "__main__":
    main()
