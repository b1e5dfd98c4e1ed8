"""The live agent's run control as one table: (command, run state) -> refusal or effect (docs/design.md
section 1, "Run control").

`decide` is pure: it reads the command, the state and the facts a refusal names (the current setting, the
trial) and says what to do; `processes/agent.py` only carries the effect out. Every (action, state) pair is
in the tests' table, so a state added here without a row there fails the suite.
"""

from __future__ import annotations

import dataclasses
import enum

from rig.ratelimit import cut


class RunState(enum.StrEnum):
    """What `agent/status.state` says (the values of `AgentStatus.state`)."""

    IDLE = "idle"  # no run yet (autostart off)
    RUNNING = "running"
    PAUSED = "paused"  # checkpointed, waiting for resume or start
    STOPPED = "stopped"  # ended by the experimenter; never resumed, start begins a new run
    FINISHED = "finished"  # every trial done
    DISK_FULL = "disk-full"  # held below rig.min_free_mb; goes on by itself once space is freed

    @property
    def active(self) -> bool:
        """A run is on (it has a learner and a session that a stop would end)."""
        return self in (RunState.RUNNING, RunState.PAUSED)


class Effect(enum.Enum):
    """What the service does for an applied command."""

    CHOOSE_SETTING = "choose the setting of the next start"
    BEGIN = "start or resume the newest unfinished run of the setting"
    UNPAUSE = "go on with the paused run"
    PAUSE = "checkpoint, then hold the run"
    STOP = "end the run: checkpoint, mark its session stopped"


ACTIONS = ("start", "pause", "resume", "stop", "setting")


@dataclasses.dataclass(frozen=True)
class Decision:
    refused: str | None = None  # why not (the ack's detail), or None when applied
    effect: Effect | None = None  # what to do when applied
    state: RunState | None = None  # the state after the effect (None: the effect decides, as BEGIN does)


DISK_FULL_REFUSAL = "the disk is full (rig.min_free_mb); the run goes on by itself once space is freed"


def decide(
    action: str,
    state: RunState,
    *,
    setting: str,
    wanted: str | None = None,
    unusable: str | None = None,
    trial: int = 0,
) -> Decision:
    """The answer to `cmd/experiment {action} [wanted]` in `state`, with `setting` the current one and
    `trial` the run's trial. `unusable` is why the named setting cannot run (unknown, or its engine refuses
    it), None when it can or none was named."""
    if state is RunState.DISK_FULL:
        return Decision(refused=DISK_FULL_REFUSAL)
    if unusable is not None:
        return Decision(refused=unusable)
    current = f"a run of {setting} is {state} at trial {trial}" if state.active else f"the agent is {state}"
    other = wanted is not None and wanted != setting
    if action == "setting":
        if wanted is None:
            return Decision(refused="no setting given")
        if state.active and other:
            return Decision(refused=f"{current}; stop it first (a new setting never ends a run by itself)")
        return Decision(effect=Effect.CHOOSE_SETTING, state=state)
    if action == "start":
        if state.active and other:
            return Decision(refused=f"{current}; stop it first")
        if state is RunState.PAUSED:
            return Decision(effect=Effect.UNPAUSE, state=RunState.RUNNING)
        if state is RunState.RUNNING:
            return Decision(refused=f"already running: {current}")
        return Decision(effect=Effect.BEGIN)
    if action == "pause":
        if state is not RunState.RUNNING:
            return Decision(refused=f"nothing to pause: {current}")
        return Decision(effect=Effect.PAUSE, state=RunState.PAUSED)
    if action == "resume":
        if state is not RunState.PAUSED:
            extra = "; a stopped run is never resumed, start begins a new one" if state is RunState.STOPPED else ""
            return Decision(refused=f"nothing to resume: {current}{extra}")
        return Decision(effect=Effect.UNPAUSE, state=RunState.RUNNING)
    if action == "stop":
        if not state.active:
            return Decision(refused=f"no run to stop: {current}")
        return Decision(effect=Effect.STOP, state=RunState.STOPPED)
    return Decision(refused=f"unknown action {cut(action, 20)}; allowed: {', '.join(ACTIONS)}")
