"""`earl recording check FILE|SESSION`: what a recording holds and whether it lost anything it can know of.

Reads every part (as `read_recording` does, repeats of a refill left out) and reports the messages per
key, each part (messages, refilled from caches, repeats left out, torn tail or complete), the gaps the
recorder wrote (`recorder/gap`) and those of a full disk (part metadata), log times that go backwards in
a part, and, for a session directory, whether every trial of its `trials.jsonl` is in the recording.
Exit status 1 when a trial is missing or a log time goes backwards, else 0.
"""

from __future__ import annotations

import collections
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from rig import messages
from rig.messages import MessageError, RecorderGap
from rig.recording.reader import read_metadata, read_part, read_recording, recording_parts, subscribed_ns
from rig.session import Session

GAP_KEY = "recorder/gap"


@dataclass
class PartCheck:
    path: Path
    messages: int = 0
    refilled: int = 0  # published before this part's recorder subscribed: from the publishers' caches
    repeats: int = 0  # of those, already in an earlier part (left out by read_recording)
    torn: str = ""  # why it ends before its footer (a killed recorder), "" if complete
    disk_gap: dict[str, str] = field(default_factory=dict)  # gap_* metadata of a part after a full disk


@dataclass
class RecordingCheck:
    parts: list[PartCheck]
    counts: collections.Counter  # key -> messages, repeats left out
    gaps: list[RecorderGap]
    backwards: int  # log times lower than the one before, within a part
    trials_expected: list[tuple[int, int]] | None  # (run, trial) of trials.jsonl; None without a session
    trials_missing: list[tuple[int, int]]

    @property
    def ok(self) -> bool:
        return not self.trials_missing and not self.backwards


def check_recording(path: str | os.PathLike, session_root: str | os.PathLike | None = None) -> RecordingCheck:
    parts = recording_parts(path, session_root)
    checks = []
    backwards = 0
    for part in parts:
        check = PartCheck(part)
        meta = read_metadata(part)
        subscribed = subscribed_ns(meta)
        check.disk_gap = {k: v for k, v in meta.items() if k.startswith("gap_")}
        ending: dict[str, str] = {}
        last_log = 0
        for message in read_part(part, ending):
            check.messages += 1
            check.refilled += subscribed is not None and message.publish_time_ns < subscribed
            backwards += message.log_time_ns < last_log
            last_log = message.log_time_ns
        check.torn = ending.get("torn", "")
        checks.append(check)
    counts: collections.Counter = collections.Counter()
    gaps, trials = [], set()
    left_out: dict[Path, int] = {}
    for message in read_recording(path, session_root, left_out=left_out):
        counts[message.key] += 1
        try:
            if message.key == GAP_KEY:
                gaps.append(messages.decode(message.payload, RecorderGap))
            elif message.key == "agent/trial":
                trial = messages.decode(message.payload, messages.AgentTrial)
                trials.add((trial.run, trial.trial))
        except MessageError:
            pass  # recorded as sent; not a trial or gap of this rig
    for check in checks:
        check.repeats = left_out.get(check.path, 0)
    expected = _trials_of(parts[0].parent) if Path(path).expanduser().suffix != ".mcap" else None
    missing = sorted(set(expected) - trials) if expected is not None else []
    return RecordingCheck(checks, counts, gaps, backwards, expected, missing)


def _trials_of(directory: Path) -> list[tuple[int, int]] | None:
    """(run, trial) of every row of the session's trials.jsonl; None when the directory is no session."""
    session = next((s for s in Session.all_in(directory.parent) if s.path == directory), None)
    if session is None:
        return None
    return [(int(row.get("run", 0)), int(row["trial"])) for row in session.read_trials() if "trial" in row]


def report(result: RecordingCheck) -> list[str]:
    """The check as lines of text for a person."""
    lines = []
    for part in result.parts:
        end = f"torn tail ({part.torn}): read to its last complete chunk" if part.torn else "complete"
        lines.append(
            f"{part.path.name}: {part.messages} messages, {part.refilled} refilled from caches "
            f"({part.repeats} repeats of an earlier part left out), {end}"
        )
        if part.disk_gap:
            lines.append(f"  after a full disk: {json.dumps(part.disk_gap)}")
    lines.append("messages per key:")
    lines += [f"  {key:<22} {n:>9}" for key, n in sorted(result.counts.items())]
    if result.gaps:
        lines.append(f"gaps: {len(result.gaps)} (messages the recorder knows it did not record)")
        lines += [
            f"  {g.reason}: {g.count} on {g.key or '?'} ({g.source or 'recorder'}) at {g.start:.3f}"
            for g in result.gaps
        ]
    else:
        lines.append("gaps: none recorded")
    if result.backwards:
        lines.append(f"log times going backwards: {result.backwards}")
    if result.trials_expected is None:
        lines.append("trials: not checked (not a session directory with trials.jsonl)")
    elif result.trials_missing:
        shown = ", ".join(f"run {r} trial {t}" for r, t in result.trials_missing[:20])
        lines.append(
            f"trials: {len(result.trials_missing)} of {len(result.trials_expected)} in trials.jsonl are "
            f"NOT in the recording: {shown}"
        )
    else:
        lines.append(f"trials: all {len(result.trials_expected)} of trials.jsonl are in the recording")
    return lines
