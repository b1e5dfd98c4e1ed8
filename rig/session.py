"""Session directories of live runs: what a run leaves on disk, and how a restarted agent finds it again.

One live run = one directory under `rig.session_dir`, named `<UTC time>-<setting>-run<k>`:

- `session.json`   what the run is (setting, seed, variant and its switches, maze, trials, cap, run index)
                   and its state: `running` (resumable), `stopped` (ended by the experimenter), `finished`, or
                   `refused` (its checkpoints could not be read; left as it was for a person to look at).
- `config.toml`    the whole rig config at the start (a snapshot, so results can be traced to settings).
- `trials.jsonl`, `trials.csv`   one row per finished trial, appended, flushed and fsync'd at once.
- `checkpoint.bin` (+ `checkpoint.prev.bin`)   the learner's state with every finished trial's record,
                   written atomically (temp file, fsync, rename) each trial and on SIGTERM/SIGINT, in the
                   rig's one checkpoint format (`rig.checkpoint`: hashed, holds no code).

Resume rule: a restarted agent continues the newest `running` session whose setting, base seed, variant,
maze, trials and cap match its config (unless `--new`). It loads `checkpoint.bin`; if that is corrupt or
does not fit the learner (`rig.checkpoint_validation`) it falls back to `checkpoint.prev.bin` (one trial
older, that trial is then run again) and keeps the skipped file as `checkpoint.refused.bin`; if both fail the
session is marked `refused` and a new session starts beside it. An old directory is never overwritten.
The trial rows are reconciled with the checkpoint on resume: rows the checkpoint has but the file lacks
(a crash between the two writes) are appended; rows past the checkpoint (possible only with
`agent.checkpoint_every_trials` > 1) are moved to `trials.superseded.jsonl`, since those trials run again.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any
from collections.abc import Callable

from rig.files import atomic_write
from rig.messages import TRIAL_ROW_FIELDS, TRIAL_ROW_FIELDS_BEFORE_COUNTS

log = logging.getLogger(__name__)

CHECKPOINT_KIND = "agent session"
MAX_NAME_CHARS = 160  # a stamp (23), a setting name and the run: far below a file system's 255 bytes


def _checkpoint():
    """rig.checkpoint, imported when a checkpoint is read or written: it brings torch (seconds to import),
    which the recorder and the tools that only read session directories must not wait for."""
    from rig import checkpoint

    return checkpoint


def __getattr__(name: str):
    if name == "CheckpointError":  # rig.session.CheckpointError is rig.checkpoint's, imported on first use
        return _checkpoint().CheckpointError
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def name_problem(name: object) -> str | None:
    """Why `name` cannot be a session directory's name (None: it can). Every name that arrives from outside
    (a bus message, a command) is checked before it becomes a path: a plain name, no separators, no `..`,
    no control characters, bounded length."""
    if not isinstance(name, str) or not name:
        return "a session name must be a non-empty string"
    if len(name) > MAX_NAME_CHARS:
        return f"a session name has at most {MAX_NAME_CHARS} characters (this one {len(name)})"
    if name in (".", "..") or name.startswith("."):
        return "a session name cannot start with '.'"
    bad = sorted({c for c in name if c in "/\\" or not c.isprintable()})
    if bad:
        return f"a session name cannot hold {', '.join(repr(c) for c in bad[:5])}"
    return None


@dataclass(frozen=True)
class SessionInfo:
    """What identifies a run for resuming (must all match) plus its run index and seed."""

    setting: str
    base_seed: int
    variant: str
    maze: str
    trials: int
    cap: int
    run: int = 0
    seed: int = 0
    # What `variant` named when the run began ("default" is an alias); empty in sessions from before. A
    # checkpoint made with other switches is refused on resume (the engine checks its own variant).
    variant_switches: dict[str, Any] = field(default_factory=dict)

    def same_run_as(self, other: SessionInfo) -> bool:
        keys = ("setting", "base_seed", "variant", "maze", "trials", "cap")
        return all(getattr(self, k) == getattr(other, k) for k in keys)


class Session:
    """One session directory: metadata, trial rows and checkpoints."""

    def __init__(self, path: Path, info: SessionInfo, state: str = "running") -> None:
        self.path = Path(path)
        self.name = self.path.name  # cached: it goes into every agent/step
        self.info = info
        self.state = state

    # --- creation and discovery ---------------------------------------------------------------------

    @classmethod
    def create(cls, root: str | Path, info: SessionInfo, config_toml: str) -> Session:
        root = Path(root).expanduser()
        root.mkdir(parents=True, exist_ok=True)
        now = time.time()  # microseconds in the name: two sessions begun in one second still sort by age
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime(now)) + f".{int(now % 1 * 1e6):06d}Z"
        base = f"{stamp}-{info.setting}-run{info.run}"
        path, n = root / base, 1
        while path.exists():  # never reuse a directory
            n += 1
            path = root / f"{base}-{n}"
        path.mkdir()
        session = cls(path, info)
        (path / "config.toml").write_text(config_toml)
        with open(path / "trials.csv", "w", newline="") as f:
            csv.writer(f).writerow(TRIAL_ROW_FIELDS)
        (path / "trials.jsonl").touch()
        session.write_meta()
        return session

    @staticmethod
    def all_in(root: str | Path) -> list[Session]:
        """Every readable session under `root`, oldest first (by directory name, which starts with time)."""
        root = Path(root).expanduser()
        found: list[Session] = []
        if not root.is_dir():
            return found
        for meta in sorted(root.glob("*/session.json")):
            try:
                data = json.loads(meta.read_text())
                info = SessionInfo(**data["info"])
                found.append(Session(meta.parent, info, data.get("state", "running")))
            except (OSError, ValueError, KeyError, TypeError) as e:
                log.warning("ignoring session %s: unreadable session.json (%s)", meta.parent, e)
        return found

    @classmethod
    def find_resumable(cls, root: str | Path, want: SessionInfo) -> Session | None:
        candidates = [s for s in cls.all_in(root) if s.state == "running" and s.info.same_run_as(want)]
        return candidates[-1] if candidates else None

    @classmethod
    def next_run_index(cls, root: str | Path, want: SessionInfo) -> int:
        runs = [s.info.run for s in cls.all_in(root) if s.info.same_run_as(want)]
        return max(runs) + 1 if runs else 0

    def write_meta(self, **extra: Any) -> None:
        data = {"info": asdict(self.info), "state": self.state, "updated": time.time(), **extra}
        atomic_write(self.path / "session.json", (json.dumps(data, indent=2) + "\n").encode())

    def mark(self, state: str, **extra: Any) -> None:
        self.state = state
        self.write_meta(**extra)

    # --- trial rows ---------------------------------------------------------------------------------

    def append_trial(self, row: dict[str, Any]) -> None:
        """Append one finished trial to both files and force it to disk before returning."""
        with open(self.path / "trials.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")
            f.flush()
            os.fsync(f.fileno())
        fields = self.csv_fields()
        with open(self.path / "trials.csv", "a", newline="") as f:
            csv.writer(f).writerow([row.get(k, "") for k in fields])
            f.flush()
            os.fsync(f.fileno())

    def read_trials(self) -> list[dict[str, Any]]:
        rows: list[dict[str, Any]] = []
        path = self.path / "trials.jsonl"
        if not path.exists():
            return rows
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:
                log.warning("%s: skipping a torn line in trials.jsonl (a crash mid-write)", self.name)
        return rows

    def csv_fields(self) -> tuple[str, ...]:
        """The columns of this session's trials.csv: TRIAL_ROW_FIELDS, or the older columns of a session
        written before the reaction counts (kept, so that its file stays one table)."""
        try:
            with open(self.path / "trials.csv", newline="") as f:
                header = next(csv.reader(f), None)
        except OSError:
            return TRIAL_ROW_FIELDS
        return TRIAL_ROW_FIELDS_BEFORE_COUNTS if header == list(TRIAL_ROW_FIELDS_BEFORE_COUNTS) else TRIAL_ROW_FIELDS

    def read_csv_rows(self) -> tuple[list[list[str]], list[str]]:
        """The data rows of trials.csv and the problems found in it (header, field counts)."""
        path = self.path / "trials.csv"
        if not path.exists():
            return [], ["trials.csv is missing"]
        text = path.read_text(errors="replace")
        problems = []
        if text and not text.endswith("\n"):
            problems.append("trials.csv ends in a torn line (no newline)")
        rows = list(csv.reader(io.StringIO(text)))
        fields = self.csv_fields()
        if not rows or rows[0] != list(fields):
            problems.append("trials.csv has no header or the wrong one")
            return rows, problems
        for number, row in enumerate(rows[1:], 2):
            if len(row) != len(fields):
                problems.append(f"trials.csv line {number} has {len(row)} fields, expected {len(fields)}")
        return rows[1:], problems

    def verify(self, records: list[dict[str, Any]] | None) -> list[str]:
        """Every disagreement between trials.jsonl, trials.csv and `records` (the checkpoint's trials;
        None: no checkpoint). Empty: the session is whole."""
        problems = []
        jsonl = self.path / "trials.jsonl"
        lines = jsonl.read_text(errors="replace").splitlines() if jsonl.exists() else []
        rows = []
        for number, line in enumerate(lines, 1):
            try:
                rows.append(json.loads(line))
            except ValueError:
                problems.append(f"trials.jsonl line {number} is torn")
        csv_rows, csv_problems = self.read_csv_rows()
        problems += csv_problems
        if [r.get("trial") for r in rows] != list(range(1, len(rows) + 1)):
            problems.append(f"trials.jsonl holds trials {[r.get('trial') for r in rows]}, not 1..{len(rows)}")
        if not csv_problems and [self._csv_line(r, self.csv_fields()) for r in rows] != csv_rows:
            problems.append(f"trials.csv ({len(csv_rows)} rows) differs from trials.jsonl ({len(rows)} rows)")
        if records is not None and [r["trial"] for r in records] != [r.get("trial") for r in rows]:
            problems.append(
                f"the checkpoint holds trials 1..{len(records)}, trials.jsonl "
                f"{[r.get('trial') for r in rows][-3:]} at its end ({len(rows)} rows)"
            )
        return problems

    @staticmethod
    def _csv_line(row: dict[str, Any], fields: tuple[str, ...]) -> list[str]:
        buffer = io.StringIO()
        csv.writer(buffer).writerow([row.get(k, "") for k in fields])
        return next(csv.reader(io.StringIO(buffer.getvalue())))

    def reconcile_trials(self, records: list[dict[str, Any]]) -> set[int]:
        """Make the row files hold exactly `records` (the checkpoint's finished trials), see module doc.
        Returns the trials whose rows were missing and restored from `records`."""
        rows = self.read_trials()
        done = {r["trial"] for r in records}
        extra = [r for r in rows if r.get("trial") not in done]
        have = {r.get("trial") for r in rows}
        missing = [r for r in records if r["trial"] not in have]
        if extra:
            log.warning(
                "%s: trials %s are past the checkpoint and will run again; their old rows move to "
                "trials.superseded.jsonl",
                self.name,
                [r.get("trial") for r in extra],
            )
            with open(self.path / "trials.superseded.jsonl", "a") as f:
                f.writelines(json.dumps(r) + "\n" for r in extra)
        kept = [r for r in rows if r.get("trial") in done]
        canonical = "".join(json.dumps(r) + "\n" for r in kept)
        jsonl = self.path / "trials.jsonl"
        csv_rows, csv_problems = self.read_csv_rows()
        csv_whole = not csv_problems and csv_rows == [self._csv_line(r, self.csv_fields()) for r in rows]
        if (
            extra
            or len(rows) != len(have)
            or not csv_whole
            or (jsonl.read_text() if jsonl.exists() else "") != canonical
        ):
            if not csv_whole:
                log.warning(
                    "%s: trials.csv disagrees with trials.jsonl (%s); rewriting it",
                    self.name,
                    "; ".join(csv_problems) or "different rows",
                )
            self._rewrite_trials(kept)  # also drops a line torn by a crash mid-write
        for row in missing:
            log.info("%s: restoring the row of trial %d from the checkpoint", self.name, row["trial"])
            self.append_trial(row)
        return {r["trial"] for r in missing}

    def _rewrite_trials(self, rows: list[dict[str, Any]]) -> None:
        seen, unique = set(), []
        for r in rows:
            if r["trial"] not in seen:
                seen.add(r["trial"])
                unique.append(r)
        atomic_write(self.path / "trials.jsonl", "".join(json.dumps(r) + "\n" for r in unique).encode())
        fields = self.csv_fields()
        buffer = io.StringIO()
        writer = csv.writer(buffer)
        writer.writerow(fields)
        for r in unique:
            writer.writerow([r.get(k, "") for k in fields])
        atomic_write(self.path / "trials.csv", buffer.getvalue().encode())

    # --- checkpoints --------------------------------------------------------------------------------

    @property
    def checkpoint_path(self) -> Path:
        return self.path / "checkpoint.bin"

    @property
    def previous_checkpoint_path(self) -> Path:
        return _checkpoint().previous_path(self.checkpoint_path)

    def save_checkpoint(self, state: dict[str, Any]) -> None:
        """Keep the last good checkpoint as `.prev`, then atomically write the new one."""
        _checkpoint().save(self.checkpoint_path, CHECKPOINT_KIND, state)

    def load_checkpoint(
        self, check: Callable[[dict[str, Any]], None] | None = None, *, resuming: bool = False
    ) -> dict[str, Any] | None:
        """The newest checkpoint that is readable and (given `check`, see `rig.checkpoint_validation`) fits
        the learner; None if the session has none yet. `resuming`: a newest file that was skipped is set
        aside (checkpoint.refused.bin), so the next save keeps the good one it fell back to as `.prev`.

        Raises CheckpointError when checkpoints exist but none can be used.
        """
        checkpoint = _checkpoint()
        try:
            found = checkpoint.load_latest(self.checkpoint_path, CHECKPOINT_KIND, check=check)
        except checkpoint.CheckpointError as e:
            log.error("refusing the checkpoints of %s: %s", self.name, e)
            raise
        if found is None:
            return None
        state, skipped = found
        if skipped is not None:
            log.warning(
                "%s: resuming from the previous checkpoint %s (one trial older): %s",
                self.name,
                self.previous_checkpoint_path.name,
                skipped,
            )
            if resuming:
                moved = checkpoint.set_aside(self.checkpoint_path)
                if moved is not None:
                    log.warning("%s: the skipped checkpoint is kept as %s", self.name, moved.name)
        return state
