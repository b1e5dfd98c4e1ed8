"""A participant's visit on the real rig: consent, calibration, then their next scheduled condition(s).

Each condition runs `earl up` (the rig's own launcher: dashboard in the foreground, or `--headless`) with
a config written for this participant and condition: the study's [config] and the condition's, the
user's own rig config under them (ports, head port), and the keys the study sets itself
(`schema.STUDY_KEYS`): `rig.session_dir` = participants/<id>/sessions/<condition>, their calibration,
`agent.setting`, `agent.seed`, `rig.keep_face_video` from their consent, and the dashboard's study line.
When the agent marks the condition's session finished the rig is stopped. An interrupted condition
(Ctrl-C, a crash, a power cut) is resumed by running the participant again: the agent resumes the
`running` session in that directory from its checkpoint (rig.session's resume rule).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path
from typing import Any
from collections.abc import Callable

import tomli_w

from rig.config import ConfigError, default_paths, load_config
from rig.study import consent as consent_mod
from rig.study.consent import ConsentRecord
from rig.study.schema import Study, _merge
from rig.study.store import ConditionState, Participant, StudyStore

POLL_S = 0.5
STOP_TIMEOUT_S = 90.0


def _base_config(path: str | None) -> dict[str, Any]:
    """The user's own rig config (as `earl up` would find it), under the study's."""
    if path is None:
        env = os.environ.get("EARL_CONFIG")
        found = [Path(env)] if env else [p for p in default_paths() if p.is_file()]
        path = str(found[0]) if found else None
    if not path:
        return {}
    try:
        return tomllib.loads(Path(path).expanduser().read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"config file {path}: {e}") from e


def study_line(study: Study, p: Participant, condition: str, states: list[ConditionState], face_video: bool) -> str:
    steps = ["calibration"] if study.plan.calibrate else []
    for s in states:
        mark = " ✓" if s.state == "finished" else ""
        steps.append(f"[{s.condition}]" if s.condition == condition else s.condition + mark)
    position = p.order.index(condition) + 1
    video = "face video kept" if face_video else "no face video kept"
    return (
        f"study {study.name} · participant {p.id} · condition {position}/{len(p.order)}: {condition} "
        f"({study.condition(condition).setting}) · plan: {' → '.join(steps)} · {video}"
    )


def run_config(
    study: Study,
    store: StudyStore,
    p: Participant,
    condition: str,
    consent: ConsentRecord,
    base: dict[str, Any],
    break_at: float,
) -> dict[str, Any]:
    """The whole rig config of one participant's condition (what goes into its config file)."""
    merged = _merge(_merge(base, study.config), study.condition(condition).config)
    fixed = {
        "rig": {"session_dir": str(store.sessions_dir(p.id, condition)), "keep_face_video": consent.face_video},
        "camera": {"calibration_dir": str(store.calibration_dir(p.id)), "user": p.id},
        "agent": {"setting": study.condition(condition).setting, "seed": p.seed},
        "dashboard": {
            "study_line": study_line(study, p, condition, store.progress(p), consent.face_video),
            "study_break_at": break_at,
        },
    }
    return _merge(merged, fixed)


def write_run_config(store: StudyStore, p: Participant, condition: str, config: dict[str, Any]) -> Path:
    path = store.logs_dir(p.id, condition) / "earl.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(tomli_w.dumps(config))
    load_config(path)  # a bad combination fails here, naming the key, before anything starts
    return path


class Visit:
    """Runs one participant's calibration and conditions; `say` gets every line for the experimenter."""

    def __init__(
        self,
        study: Study,
        store: StudyStore,
        pid: str,
        *,
        config: str | None = None,
        headless: bool = False,
        only: str | None = None,
        sets: list[str] | None = None,
        stall_seconds: float = 0.0,
        say: Callable[[str], None] = print,
    ) -> None:
        self.study, self.store = study, store
        self.p = store.participant(pid)
        self.base = _base_config(config)
        self.headless, self.only, self.sets = headless, only, list(sets or [])
        self.stall_seconds = stall_seconds
        self.say = say
        self.stopping = threading.Event()
        self.proc: subprocess.Popen | None = None

    def ensure_consent(self, *, agree: str | None, face_video: str | None) -> ConsentRecord | None:
        """The recorded consent, else ask and record it; None (and their data deleted) when declined."""
        record = consent_mod.load(self.store, self.p.id)
        if record is not None:
            return record
        record = consent_mod.ask(
            self.study,
            self.p.id,
            agree=agree,
            face_video=face_video,
            stdin=sys.stdin,
            stdout=sys.stdout,
            interactive=sys.stdin.isatty(),
        )
        if not record.agreed:
            self.store.withdraw(self.p.id, reason="declined")
            self.say(f"{self.p.id} did not consent: nothing was recorded; their slot goes to the next participant")
            return None
        consent_mod.record(self.store, self.p.id, record)
        self.say(
            f"{self.p.id}: consent {record.version} recorded; face video "
            f"{'kept' if record.face_video else 'not kept (no camera frame is stored or sent off the machine)'}"
        )
        return record

    def remaining(self) -> list[str]:
        return [s.condition for s in self.store.progress(self.p) if s.state != "finished"]

    def calibrate(self, consent: ConsentRecord) -> bool:
        from rig.recognition.prototypes import CalibrationStore

        if (
            not self.study.plan.calibrate
            or CalibrationStore(self.store.calibration_dir(self.p.id)).path_for(self.p.id).exists()
        ):
            return True
        condition = self.remaining()[0]
        path = write_run_config(
            self.store,
            self.p,
            condition,
            run_config(self.study, self.store, self.p, condition, consent, self.base, 0.0),
        )
        synthetic = load_config(path).camera.source == "synthetic"
        self.say(
            f"{self.p.id}: calibration ({'the synthetic face, automatic' if synthetic else 'hold each expression when asked'})"
        )
        command = [
            sys.executable,
            "-m",
            "rig.cli",
            "calibrate",
            "--user",
            self.p.id,
            "--config",
            str(path),
            *(["--auto"] if synthetic else []),
            *[a for s in self.sets for a in ("--set", s)],
        ]
        done = subprocess.run(command, stdin=subprocess.DEVNULL if synthetic else None)
        if done.returncode != 0:
            self.say(f"{self.p.id}: calibration did not finish (exit {done.returncode}); run again to retry")
            return False
        return True

    def run_condition(self, condition: str, consent: ConsentRecord, visit_started: float) -> str:
        """'finished', 'interrupted' (run the participant again to resume) or 'failed'."""
        before = self.store.condition_state(self.p.id, condition)
        break_at = visit_started + 60 * self.study.plan.remind_after_minutes
        config = run_config(self.study, self.store, self.p, condition, consent, self.base, break_at)
        path = write_run_config(self.store, self.p, condition, config)
        total = load_config(path, self.sets).agent.trials
        what = "resuming" if before.state == "running" else "starting"
        self.say(
            f"{self.p.id}: {what} condition {condition} (setting {self.study.condition(condition).setting}"
            + (f", at trial {before.trials + 1} of {total}" if before.state == "running" else f", {total} trials")
            + ")"
        )
        command = [
            sys.executable,
            "-m",
            "rig.cli",
            "up",
            "--config",
            str(path),
            "--log-dir",
            str(self.store.logs_dir(self.p.id, condition)),
            *(["--headless"] if self.headless else []),
            *(["--only", self.only] if self.only else []),
            *[a for s in self.sets for a in ("--set", s)],
        ]
        self.proc = subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL if self.headless else None,
            stdout=subprocess.DEVNULL if self.headless else None,
            start_new_session=self.headless,
        )
        last, last_change, outcome = before.trials, time.monotonic(), "interrupted"
        try:
            while True:
                if self.stopping.wait(POLL_S):
                    break
                state = self.store.condition_state(self.p.id, condition)
                if state.trials != last:
                    last, last_change = state.trials, time.monotonic()
                    if self.headless:
                        self.say(f"{self.p.id} {condition}: trial {state.trials}/{total}")
                if state.state == "finished":
                    outcome = "finished"
                    break
                if self.proc.poll() is not None:
                    self.say(
                        f"{self.p.id}: the rig stopped (exit {self.proc.returncode}) before {condition} "
                        f"finished; logs in {self.store.logs_dir(self.p.id, condition)}"
                    )
                    outcome = "interrupted" if state.state in ("running", "not started") else "failed"
                    break
                if self.stall_seconds and time.monotonic() - last_change > self.stall_seconds:
                    self.say(f"{self.p.id}: no trial finished for {self.stall_seconds:.0f} s; stopping the rig")
                    break
        finally:
            self.stop_rig()
        return outcome

    def stop_rig(self) -> None:
        proc, self.proc = self.proc, None
        if proc is None or proc.poll() is not None:
            return
        # headless, earl up leads its own process group; under the dashboard it shares this terminal's
        signal_rig = (lambda sig: os.killpg(proc.pid, sig)) if self.headless else proc.send_signal
        try:
            signal_rig(signal.SIGTERM)
            proc.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            signal_rig(signal.SIGKILL)
            proc.wait()
        except ProcessLookupError:
            pass

    def run(self, *, agree: str | None = None, face_video: str | None = None, all_conditions: bool = False) -> int:
        consent = self.ensure_consent(agree=agree, face_video=face_video)
        if consent is None:
            return 1
        if not self.remaining():
            self.say(f"{self.p.id} has finished every condition ({', '.join(self.p.order)})")
            return 0
        if not self.calibrate(consent):
            return 1
        started = time.time()
        while self.remaining() and not self.stopping.is_set():
            condition = self.remaining()[0]
            outcome = self.run_condition(condition, consent, started)
            if outcome != "finished":
                self.say(
                    f"{self.p.id}: {condition} {outcome}; `earl study run {self.study.path} {self.p.id}` resumes it"
                )
                return 1
            left = self.remaining()
            self.say(f"{self.p.id}: {condition} finished" + (f"; next: {left[0]}" if left else "; all conditions done"))
            if not left:
                return 0
            elapsed = (time.time() - started) / 60
            if elapsed > self.study.plan.max_visit_minutes:
                self.say(
                    f"{self.p.id}: this visit has taken {elapsed:.0f} min, over plan.max_visit_minutes "
                    f"({self.study.plan.max_visit_minutes:.0f}); consider another day for {left[0]}"
                )
            self.say(
                f"BREAK: {self.study.plan.break_minutes:g} minutes before {left[0]} "
                f"(plan.break_minutes); then `earl study run {self.study.path} {self.p.id}`"
            )
            if not all_conditions:
                return 0
        return 0 if not self.remaining() else 1
