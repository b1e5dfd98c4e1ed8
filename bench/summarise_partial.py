"""Paired summary of an unfinished `earl reproduce` directory, over the trials that every run has finished.

    .venv/bin/python bench/summarise_partial.py DIR     # writes DIR/partial_summary.md and .json

For a protocol that could not finish in the time there was (interrupt it first: Ctrl-C checkpoints it, and
rerunning the same `earl reproduce` command continues it later). The table uses only trials 1..H, where H
is the last trial that every run of every arm has recorded, so windows past H are missing or cut short
(the summary says which trials each window covers). R_social's quality needs the finished runs: not here.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pyarrow.csv as pa_csv

from rig.experiment.analysis import analyse, steps_matrix
from rig.experiment.report import build_summary, render_markdown
from rig.experiment.reproduce import SCHEMA
from rig.experiment.settings import Setting
from rig.files import atomic_write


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
    matrices = {name: steps_matrix(columns["setting"], columns["run"], columns["trial"], columns["steps"], name,
                                   horizon) for name in settings}
    baseline = next(name for name, s in settings.items() if not s.social)
    meta = {key: protocol[key] for key in ("variant", "seed", "runs", "social_runs", "trials", "cap", "maze")}
    meta["recorded_trials"] = horizon
    meta["command"] = f"partial: trials 1-{horizon} of every run, from {args.out}"
    summary = build_summary(analyse(matrices, settings, baseline, horizon), meta, {})
    atomic_write(args.out / "partial_summary.json", json.dumps(summary, indent=2, default=float) + "\n")
    atomic_write(args.out / "partial_summary.md", render_markdown(summary))
    print(f"trials 1-{horizon} of {len(last)} runs: {args.out / 'partial_summary.md'}")


if __name__ == "__main__":
    main()
