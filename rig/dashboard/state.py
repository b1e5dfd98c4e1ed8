"""What the dashboard knows about the rig: the latest value of every key, kept thread-safe.

Bus callbacks run on Zenoh threads and may fire thousands of times a second (`agent/step` at full
speed). They only store the newest value under a lock ("latest wins"); the UI reads a `Snapshot` on its
own timer. Nothing is queued per message, so a burst cannot flood the UI loop.

Ordering: within one agent session a step is kept only if it is not older (run, trial, step) than the
one shown, so a late packet from a previous trial cannot move the agent backwards. A step from another
session replaces the current one only if it is not older in wall-clock time (a new agent started).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from rig.messages import (
    AgentReaction,
    AgentStatus,
    AgentStep,
    AgentTrial,
    CommandAck,
    EmotionState,
    FaceCalibration,
    FaceExpression,
    HeadState,
    LogRecord,
)

LOG_LINES = 50  # warnings/errors kept for the log panel
RESTART_GRACE_S = 2.0  # a step this much newer in wall-clock time wins even if its counters went back


@dataclass(frozen=True)
class Stamped:
    """A value and the local monotonic-clock time it arrived, for "age" and stale display."""

    value: object
    received: float


@dataclass(frozen=True)
class Snapshot:
    """An immutable copy of the state, handed to the UI thread."""

    step: Stamped | None = None
    status: Stamped | None = None
    expression: Stamped | None = None
    calibration: Stamped | None = None
    emotion: Stamped | None = None
    head: Stamped | None = None
    preview: Stamped | None = None  # JPEG bytes
    ack: Stamped | None = None  # the newest CommandAck from any process
    curve: tuple[tuple[int, int], ...] = ()  # (trial, steps) of the current run, sorted by trial
    curve_key: tuple[str, int] | None = None  # (session, run) the curve belongs to
    capped: frozenset[int] = frozenset()  # trials of the current run that hit the step cap
    alive: frozenset[str] = frozenset()
    gone: frozenset[str] = frozenset()  # processes seen before that have left
    logs: tuple[LogRecord, ...] = ()
    steps_received: int = 0
    steps_ignored: int = 0  # out-of-order steps dropped
    # the paced outcomes (AgentReaction.outcome) of the newest trial with a paced step: ((session, run,
    # trial), {outcome: count}); None before the first paced step
    reactions: tuple[tuple[str, int, int], dict[str, int]] | None = None
    versions: dict[str, int] = field(default_factory=dict)  # per topic, bumps on every accepted change


class LiveState:
    """Latest value per topic. Every `on_*` method is safe to call from any thread."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._latest: dict[str, Stamped] = {}
        self._trials: dict[tuple[str, int], dict[int, AgentTrial]] = {}
        self._alive: set[str] = set()
        self._gone: set[str] = set()
        self._logs: deque[LogRecord] = deque(maxlen=LOG_LINES)
        self._versions: dict[str, int] = {}
        self._steps_received = 0
        self._steps_ignored = 0
        self._reactions: tuple[tuple[str, int, int], dict[str, int]] | None = None

    def _store(self, topic: str, value: object) -> None:
        # caller holds the lock
        self._latest[topic] = Stamped(value, self._clock())
        self._versions[topic] = self._versions.get(topic, 0) + 1

    # --- bus handlers -------------------------------------------------------------------------------

    def on_step(self, step: AgentStep) -> None:
        with self._lock:
            self._steps_received += 1
            current = self._latest.get("step")
            if current is not None and not _step_is_newer(step, current.value):
                self._steps_ignored += 1
                return
            self._store("step", step)

    def on_trial(self, trial: AgentTrial) -> None:
        with self._lock:
            self._trials.setdefault((trial.session, trial.run), {})[trial.trial] = trial
            self._versions["trial"] = self._versions.get("trial", 0) + 1

    def on_reaction(self, reaction: AgentReaction) -> None:
        if not reaction.paced:
            return
        key = (reaction.session, reaction.run, reaction.trial)
        with self._lock:
            if self._reactions is None or self._reactions[0] != key:
                if self._reactions is not None and key[0] == self._reactions[0][0] and key < self._reactions[0]:
                    return  # a late reaction of an earlier trial of this session
                self._reactions = (key, {})
            counts = self._reactions[1]
            counts[reaction.outcome] = counts.get(reaction.outcome, 0) + 1
            self._versions["reaction"] = self._versions.get("reaction", 0) + 1

    def on_status(self, status: AgentStatus) -> None:
        with self._lock:
            current = self._latest.get("status")
            if current is not None and status.time and status.time < current.value.time:
                return  # an older status (e.g. a cached one delivered after a live one)
            self._store("status", status)

    def on_expression(self, expression: FaceExpression) -> None:
        with self._lock:
            current = self._latest.get("expression")
            if current is not None and expression.capture_time < current.value.capture_time:
                return
            self._store("expression", expression)

    def on_calibration(self, calibration: FaceCalibration) -> None:
        with self._lock:
            self._store("calibration", calibration)

    def on_emotion(self, emotion: EmotionState) -> None:
        with self._lock:
            self._store("emotion", emotion)

    def on_head(self, head: HeadState) -> None:
        with self._lock:
            self._store("head", head)

    def on_preview(self, jpeg: bytes) -> None:
        with self._lock:
            self._store("preview", jpeg)

    def on_ack(self, ack: CommandAck) -> None:
        with self._lock:
            self._store("ack", ack)

    def on_log(self, record: LogRecord) -> None:
        with self._lock:
            self._logs.append(record)
            self._versions["log"] = self._versions.get("log", 0) + 1

    def on_alive(self, process: str, alive: bool) -> None:
        with self._lock:
            if alive:
                self._alive.add(process)
                self._gone.discard(process)
            else:
                self._alive.discard(process)
                self._gone.add(process)
            self._versions["alive"] = self._versions.get("alive", 0) + 1

    # --- reading ------------------------------------------------------------------------------------

    def now(self) -> float:
        return self._clock()

    def snapshot(self) -> Snapshot:
        with self._lock:
            key = self._current_run()
            trials = self._trials.get(key, {}) if key else {}
            return Snapshot(
                step=self._latest.get("step"),
                status=self._latest.get("status"),
                expression=self._latest.get("expression"),
                calibration=self._latest.get("calibration"),
                emotion=self._latest.get("emotion"),
                head=self._latest.get("head"),
                preview=self._latest.get("preview"),
                ack=self._latest.get("ack"),
                curve=tuple((n, trials[n].steps) for n in sorted(trials)),
                curve_key=key,
                capped=frozenset(n for n, t in trials.items() if t.capped),
                alive=frozenset(self._alive),
                gone=frozenset(self._gone),
                logs=tuple(self._logs),
                steps_received=self._steps_received,
                steps_ignored=self._steps_ignored,
                reactions=(self._reactions[0], dict(self._reactions[1])) if self._reactions else None,
                versions=dict(self._versions),
            )

    def _current_run(self) -> tuple[str, int] | None:
        """The run the curve shows: the agent's announced one, else the one with the newest trial."""
        for topic in ("status", "step"):
            stamped = self._latest.get(topic)
            if stamped is not None:
                return (stamped.value.session, stamped.value.run)
        if not self._trials:
            return None
        return max(self._trials, key=lambda k: max(t.time for t in self._trials[k].values()))


def _step_is_newer(step: AgentStep, current: AgentStep) -> bool:
    if step.session != current.session:
        return step.time >= current.time
    if (step.run, step.trial, step.step) >= (current.run, current.trial, current.step):
        return True
    return step.time - current.time > RESTART_GRACE_S  # the agent restarted its counters (stop, start)


class StateLogHandler(logging.Handler):
    """The dashboard's own warnings, shown in its log panel (Textual owns the terminal, not stderr)."""

    def __init__(self, state: LiveState, process: str = "dashboard") -> None:
        super().__init__(level=logging.WARNING)
        self._state = state
        self._process = process

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self._state.on_log(
                LogRecord(
                    process=self._process,
                    level=record.levelname,
                    message=record.getMessage(),
                    logger=record.name,
                    time=record.created,
                )
            )
        except Exception:  # logging must never raise into the caller
            self.handleError(record)
