"""A participant's consent: asked (or given as flags) and written before anything of theirs is recorded.

consent.json holds the consent text's version, the answers (agreed; face_video: whether the video of
their face may be kept) and when. A study whose `consent.version` changed asks again. Without consent to
keep face video every run sets `rig.keep_face_video = false`: no camera frame is recorded or leaves the
machine (docs/study.md says what else carries face data).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import IO

from rig.files import atomic_write
from rig.study.schema import Study
from rig.study.store import StudyStore, utc_now

ANSWERS = {"yes": True, "y": True, "no": False, "n": False}


class ConsentError(RuntimeError):
    """No usable consent: declined, or no answer to a question (a non-interactive run without the flag)."""


@dataclass(frozen=True)
class ConsentRecord:
    version: str
    agreed: bool
    face_video: bool
    time: str


def load(store: StudyStore, pid: str) -> ConsentRecord | None:
    """Their consent for the study's current text version, or None (not asked yet, or an older version)."""
    path = store.consent_path(pid)
    if not path.exists():
        return None
    record = ConsentRecord(**json.loads(path.read_text()))
    return record if record.version == store.study.consent.version else None


def parse_answer(text: str | None, what: str) -> bool | None:
    if text is None:
        return None
    answer = ANSWERS.get(text.strip().lower())
    if answer is None:
        raise ConsentError(f"{what}: {text!r} is not an answer; expected yes or no")
    return answer


def ask(
    study: Study,
    pid: str,
    *,
    agree: str | None,
    face_video: str | None,
    stdin: IO[str],
    stdout: IO[str],
    interactive: bool,
) -> ConsentRecord:
    """The answers from the flags, else asked on the terminal after showing the consent text."""
    agreed = parse_answer(agree, "--consent")
    video = parse_answer(face_video, "--face-video")
    if not study.consent.ask_face_video:
        video = False
    if agreed is None or video is None:
        if not interactive:
            raise ConsentError(
                "consent not recorded for this participant and no terminal to ask on: give "
                "--consent yes|no and --face-video yes|no (the participant's own answers)"
            )
        print(f"\n--- consent (version {study.consent.version}), participant {pid} ---\n", file=stdout)
        print(study.consent.text_file.read_text(), file=stdout)
        if agreed is None:
            agreed = _prompt("Does the participant agree to take part? [yes/no] ", stdin, stdout)
        if agreed and video is None:
            video = _prompt("May the video of their face be kept? [yes/no] ", stdin, stdout)
    return ConsentRecord(study.consent.version, bool(agreed), bool(video) and bool(agreed), utc_now())


def _prompt(question: str, stdin: IO[str], stdout: IO[str]) -> bool:
    while True:
        print(question, end="", file=stdout, flush=True)
        line = stdin.readline()
        if not line:
            raise ConsentError("no answer (end of input); nothing was recorded")
        answer = ANSWERS.get(line.strip().lower())
        if answer is not None:
            return answer
        print("please answer yes or no", file=stdout)


def record(store: StudyStore, pid: str, consent: ConsentRecord) -> None:
    store.participant_dir(pid).mkdir(parents=True, exist_ok=True)
    atomic_write(store.consent_path(pid), (json.dumps(asdict(consent), indent=1) + "\n").encode())
    store.audit("consent", version=consent.version, agreed=consent.agreed)
