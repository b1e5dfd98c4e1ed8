"""A study's data directory: the registry of participants, their directories, the audit log, withdrawal.

The registry (registry.json, written atomically under a lock so two `earl study next` cannot hand out one
id twice) holds one entry per enrolled participant, in enrolment order; the k-th has the id
`<id_prefix><k>` (P01, P02, ...). An id is never given again. A withdrawn participant's entry keeps only
`{"state": "withdrawn"}` (no id, slot, seed or dates) so that the numbering goes on; everything else of
theirs is deleted (`withdraw`). Audit lines say what happened and when, never to whom.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from collections.abc import Iterator

from rig.files import atomic_write
from rig.session import Session
from rig.study import assignment
from rig.study.schema import Study

ENROLLED, WITHDRAWN = "enrolled", "withdrawn"
DERIVED = ("analysis", "exports")  # made from every participant's data: deleted on a withdrawal


class StudyStoreError(RuntimeError):
    """Something asked of the store that cannot be done (an unknown id, a full study), said plainly."""


@dataclass(frozen=True)
class Participant:
    id: str
    index: int  # enrolment order, from 0
    slot: int  # which slot of the schedule (rig.study.assignment)
    order: tuple[str, ...]  # the conditions, in the order they are run
    seed: int  # agent.seed of every run (virtual participants: also who watches)
    enrolled: str  # UTC time


@dataclass(frozen=True)
class ConditionState:
    condition: str
    state: str  # "not started", "running" (interrupted: resumes), "finished", "stopped"
    trials: int  # finished trials of the newest session
    session: Session | None  # the finished one, else the newest


def utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


class StudyStore:
    def __init__(self, study: Study) -> None:
        self.study = study
        self.root = study.data_dir

    # --- paths --------------------------------------------------------------------------------------

    def participant_dir(self, pid: str) -> Path:
        return self.root / "participants" / pid

    def sessions_dir(self, pid: str, condition: str) -> Path:
        return self.participant_dir(pid) / "sessions" / condition

    def calibration_dir(self, pid: str) -> Path:
        return self.participant_dir(pid) / "calibration"

    def logs_dir(self, pid: str, condition: str) -> Path:
        return self.participant_dir(pid) / "logs" / condition

    def consent_path(self, pid: str) -> Path:
        return self.participant_dir(pid) / "consent.json"

    # --- registry -----------------------------------------------------------------------------------

    @contextmanager
    def _locked(self) -> Iterator[None]:
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / ".lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            yield

    def _read(self) -> list[dict]:
        path = self.root / "registry.json"
        if not path.exists():
            return []
        try:
            data = json.loads(path.read_text())
            data["participants"][0:0]
        except (ValueError, KeyError, TypeError) as e:
            raise StudyStoreError(f"{path} cannot be read ({e!r}); restore it from your backup") from e
        if data.get("study") != self.study.name:
            raise StudyStoreError(
                f"{path} belongs to study {data.get('study')!r}, not {self.study.name!r}: "
                "give this study its own study.data_dir"
            )
        return data["participants"]

    def _write(self, entries: list[dict]) -> None:
        data = {"study": self.study.name, "participants": entries}
        atomic_write(self.root / "registry.json", (json.dumps(data, indent=1) + "\n").encode())

    def audit(self, event: str, **fields: object) -> None:
        """Append one line (what and when; never an id, a name or a seed)."""
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / "audit.jsonl", "a") as f:
            f.write(json.dumps({"time": utc_now(), "event": event, **fields}) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def pid_of(self, index: int) -> str:
        return f"{self.study.id_prefix}{index + 1:02d}"

    def participants(self) -> list[Participant]:
        """Every active (not withdrawn) participant, in enrolment order."""
        return [_participant(e) for e in self._read() if e.get("state") == ENROLLED]

    def withdrawn_count(self) -> int:
        return sum(1 for e in self._read() if e.get("state") == WITHDRAWN)

    def participant(self, pid: str) -> Participant:
        for p in self.participants():
            if p.id == pid:
                return p
        raise StudyStoreError(
            f"no active participant {pid!r} in study {self.study.name} (`earl study status` lists them)"
        )

    def enrol(self) -> Participant:
        """The next pseudonymous id and its slot's conditions (`earl study next`)."""
        with self._locked():
            entries = self._read()
            held = {e["slot"] for e in entries if e.get("state") == ENROLLED}
            active = len(held)
            if active >= self.study.participants:
                raise StudyStoreError(
                    f"study {self.study.name} has its {self.study.participants} participants "
                    "(study.participants); raise it to enrol more"
                )
            slot = assignment.next_slot(held)
            order = assignment.schedule(self.study.design, self.study.condition_names, self.study.seed, slot + 1)[slot]
            index = len(entries)
            p = Participant(
                id=self.pid_of(index),
                index=index,
                slot=slot,
                order=order,
                seed=self.study.seed + index,
                enrolled=utc_now(),
            )
            entries.append({"state": ENROLLED, **asdict(p), "order": list(order)})
            self._write(entries)
            self.participant_dir(p.id).mkdir(parents=True, exist_ok=True)
        self.audit("enrolled", slot=slot)
        return p

    # --- progress -----------------------------------------------------------------------------------

    def condition_state(self, pid: str, condition: str) -> ConditionState:
        sessions = Session.all_in(self.sessions_dir(pid, condition))
        if not sessions:
            return ConditionState(condition, "not started", 0, None)
        done = [s for s in sessions if s.state == "finished"]
        newest = done[-1] if done else sessions[-1]
        return ConditionState(condition, newest.state, len(newest.read_trials()), newest)

    def progress(self, p: Participant) -> list[ConditionState]:
        return [self.condition_state(p.id, c) for c in p.order]

    # --- withdrawal ---------------------------------------------------------------------------------

    def withdraw(self, pid: str, reason: str = "withdrew") -> dict[str, int]:
        """Delete everything of `pid`: their directory (consent, calibration, sessions and recordings, logs),
        every derived file (analysis, exports: they hold everyone's rows; rerun them), and their registry
        entry down to `{"state": "withdrawn"}`. Returns what was deleted (files, bytes)."""
        with self._locked():
            entries = self._read()
            index = next((k for k, e in enumerate(entries) if e.get("state") == ENROLLED and e.get("id") == pid), None)
            if index is None:
                raise StudyStoreError(f"no active participant {pid!r} in study {self.study.name}")
            files = size = 0
            targets = [self.participant_dir(pid)] + [self.root / d for d in DERIVED]
            for target in targets:
                if target.exists():
                    for f in target.rglob("*"):
                        if f.is_file():
                            files += 1
                            size += f.stat().st_size
                    shutil.rmtree(target)
            entries[index] = {"state": WITHDRAWN}
            self._write(entries)
        self.audit(
            reason,
            files_deleted=files,
            bytes_deleted=size,
            note="the participant's data and every analysis and export were deleted",
        )
        return {"files": files, "bytes": size}


def _participant(entry: dict) -> Participant:
    values = {k: v for k, v in entry.items() if k != "state"}
    values["order"] = tuple(values["order"])
    return Participant(**values)
