"""The reference learning curve: the non-social mean of a finished `earl reproduce` run.

The directory holds `trials.parquet` and/or `trials.csv` with at least the columns setting, run, trial,
steps (one row per trial of a run). The file is written by another tool and may be missing, partial or
corrupt: every problem becomes a one-line note for the screen, never an exception.
"""

from __future__ import annotations

import csv
import logging
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import pyarrow
import pyarrow.parquet as pq

log = logging.getLogger(__name__)

REFERENCE_SETTING = "non-social"
COLUMNS = ("setting", "run", "trial", "steps")


@dataclass(frozen=True)
class ReferenceCurve:
    points: tuple[tuple[int, float], ...]  # (trial, mean steps over runs), sorted by trial
    runs: int
    source: str
    note: str | None = None  # why there is no curve, or what was skipped

    @property
    def ok(self) -> bool:
        return bool(self.points)


def load_reference(directory: str | Path | None) -> ReferenceCurve | None:
    """None when no reference is configured; otherwise a curve, possibly empty with a note."""
    if directory is None:
        return None
    d = Path(directory).expanduser()
    problems = []
    for name, reader in (("trials.parquet", _read_parquet), ("trials.csv", _read_csv)):
        path = d / name
        if not path.is_file():
            continue
        try:
            rows = reader(path)
        except (OSError, ValueError, KeyError, pyarrow.ArrowException) as e:
            problems.append(f"{name}: {e}")
            continue
        curve = _mean_curve(rows, str(path))
        if curve.ok:
            return curve
        problems.append(f"{name}: {curve.note}")
    if not problems:
        problems.append(f"no trials.parquet or trials.csv in {d}")
    note = "reference unavailable: " + "; ".join(problems)
    log.warning(note)
    return ReferenceCurve((), 0, str(d), note)


def _read_parquet(path: Path) -> list[dict]:
    table = pq.read_table(path)
    missing = [c for c in COLUMNS if c not in table.column_names]
    if missing:
        raise ValueError(f"missing column(s) {missing}")
    return table.select(list(COLUMNS)).to_pylist()


def _read_csv(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"missing column(s) {missing}")
        return list(reader)


def _mean_curve(rows: list[dict], source: str) -> ReferenceCurve:
    per_trial: dict[int, list[float]] = defaultdict(list)
    runs, skipped = set(), 0
    for row in rows:
        if str(row.get("setting")) != REFERENCE_SETTING:
            continue
        try:
            trial, steps, run = int(row["trial"]), float(row["steps"]), row["run"]
        except (TypeError, ValueError):
            skipped += 1  # a half-written or hand-edited line: use the rest
            continue
        per_trial[trial].append(steps)
        runs.add(run)
    if not per_trial:
        return ReferenceCurve((), 0, source, f"no usable {REFERENCE_SETTING!r} rows")
    points = tuple((t, sum(v) / len(v)) for t, v in sorted(per_trial.items()))
    note = f"skipped {skipped} unreadable row(s)" if skipped else None
    return ReferenceCurve(points, len(runs), source, note)
