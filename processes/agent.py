"""`earl-agent`: one live run of one setting, paced for a human observer (docs/design.md sections 1 and 4).

The loop of a step: act; if the agent is now in the social cell `e` inside the setting's critical window,
publish the move at once (a provisional `agent/step`), wait for the human's reaction to that move, and read
it; learn; publish the complete `agent/step`. Elsewhere it runs as fast as it can.

The human's reaction is, in order: a manual feedback key (`cmd/feedback`, marked `social_source="manual"`)
given during this step's wait (a key at any other time is answered "refused" on `ack/agent`), else the
dominant expression of a face reading that can judge the move (`rig.agent.reactions`, docs/design.md: the
causal live loop). With `agent.pacing = "realtime"` the agent waits `agent.pace_seconds`, then takes the
newest reading whose frame was captured at least `agent.min_reaction_seconds` after the move was
published, waiting up to `agent.reading_grace_seconds` more for one; with "frame_per_move" the camera
renders one frame for the move and the agent waits for exactly that reading. A step with no usable reading
gets neutral and says why (no_face, stale, before_move, no_fresh_reading, no_reading); every trial counts
its outcomes (`AgentTrial.n_*`, trials.csv) and warns on `log/agent` when more than
`agent.reaction_warn_share` of its paced steps had no usable reading. The learner applies the social
reward only in `e` inside the window; outside it the reaction is not read at all.

`cmd/experiment` arrives on Zenoh threads and is queued; the loop handles it between steps:
`start [setting]` starts (or resumes) a run, or resumes a paused one; `pause` / `resume`; `stop` ends the
run (checkpointed, its session marked `stopped`, never resumed automatically); `setting X` chooses the
setting of the next start. Changing the setting while a run is on is refused: stop it first, so that a
stray command cannot end an experiment. Every command is answered on `ack/agent` (`CommandAck`: applied
with what was done, or refused with why), so the dashboard can show its outcome. `emotion/state` is mapped by `rig.emotion.feedback.feedback` into an extra
reward and beta / learning-rate scales (all neutral unless switched on in `[emotion]`).

Every run lives in a session directory (`rig.session`): trials are on disk before they are published,
checkpoints are written each trial and on SIGTERM/SIGINT, and a restart resumes the newest unfinished
session of the same setting and seed (`--new` starts a fresh one).

Every step in `e` also gets an `agent/reaction`: the face reading used (and its age), the reward that
resulted, or why there was none (no reading, no face, stale, outside the window, not paced), so that a
recorded session can be analysed step by step (docs/recording.md).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import queue
import sys
import threading
from importlib.metadata import version
from typing import Any

from rig.agent.core import run_seed
from rig.agent.live import LiveRun, live_for_session
from rig.agent.specs import torch_engine_refusal
from rig.agent.run_control import Effect, RunState, decide
from rig.agent.reactions import FaceReadings, Reaction, judge, judge_frame, totals, unusable_share
from rig.bus import Bus, BusError
from rig.config import ConfigError, RigConfig
from rig.service import Context, ServiceDefinition, run_service
from rig.agent.variants import VARIANTS, get_variant
from rig.recording.replay import replay_playing
from rig.emotion.feedback import NEUTRAL, Feedback, feedback
from rig.settings import Setting, load_settings
from rig.messages import (
    PACED_OUTCOMES,
    AgentReaction,
    AgentStatus,
    AgentStep,
    AgentTrial,
    EmotionState,
    ExperimentCommand,
    FaceExpression,
    FeedbackCommand,
    HUMAN_VALUE,
    TrialRecord,
)
from rig.checkpoint import CheckpointError
from rig.checkpoint_validation import check_session_state
from rig.files import free_mb
from rig.owner import DISK_FULL
from rig.ratelimit import RateLimitedLog, cut
from rig.session import Session, SessionInfo
from rig.world.maze import MazeError, load_maze

log = logging.getLogger("earl.agent")
notes = RateLimitedLog(log)  # lines a command can cause: a local client must not be able to flood the log

DISK_CHECK_SECONDS = 1.0


def resolve_setting(name: str, settings: dict[str, Setting], key: str = "agent.setting") -> Setting:
    if name not in settings:
        raise ConfigError(f"config key {key}: {name!r} is not allowed; expected one of {', '.join(settings)}")
    why = torch_engine_refusal(settings[name])
    if why is not None:
        raise ConfigError(f"config key {key}: {why}")
    return settings[name]


class AgentService:
    """The live agent: session handling, the paced step loop, commands and bus traffic."""

    def __init__(
        self, cfg: RigConfig, bus: Bus, *, new_session: bool = False, stop: threading.Event | None = None
    ) -> None:
        self.cfg = cfg
        self.bus = bus
        self.clock = bus.clock  # time stamps, intervals and the paced waits (a test may own it)
        self.maze = load_maze(cfg.agent.maze)
        self.settings = load_settings(cfg.agent.settings_file)
        self.setting = resolve_setting(cfg.agent.setting, self.settings)
        self.state = RunState.IDLE
        self.live: LiveRun | None = None
        self.session: Session | None = None
        self.records: list[dict[str, Any]] = []
        self.manual_events = 0  # in the current trial
        self.reactions: collections.Counter[str] = collections.Counter()  # paced outcomes, current trial
        self._allow_resume = not new_session
        self._stop = stop if stop is not None else threading.Event()
        self._commands: queue.Queue[ExperimentCommand] = queue.Queue()
        self._lock = threading.Lock()
        self.faces = FaceReadings(self.clock)
        self._manual: FeedbackCommand | None = None  # given during the current paced wait
        self._pacing: tuple[int, int] | None = None  # (trial, step) while a paced step waits for the human
        self._emotion: EmotionState | None = None
        self._meta = (1.0, 1.0)
        self._last_status = 0.0
        # frame per move: a dropped provisional step would leave the camera without a move to render and
        # the agent waiting for its frame, so steps wait for a full send queue instead of being dropped
        self._frame_per_move = cfg.agent.pacing == "frame_per_move"
        # steps are cached for a restarted recorder to refill (docs/recording.md); reactions, trials and
        # status are kept keys (rig.bus.KEPT): sent with blocking congestion control, cached
        bus.publisher("agent/step", history=cfg.agent.step_cache, block=self._frame_per_move)
        bus.publisher("agent/reaction", history=cfg.agent.step_cache)
        # late joiners (dashboard, remote analysis) get every finished trial of the run; trials finished
        # before a restart go into a cache of their own that no plain subscriber hears (docs/bus.md)
        bus.publisher("agent/trial", history=max(cfg.agent.trials, 1))
        bus.history_publisher("agent/trial", history=max(cfg.agent.trials, 1))
        self._held_from: RunState | None = None  # the state before disk-full
        self._last_disk_check = 0.0
        bus.publisher("agent/status", history=1)
        bus.subscribe("cmd/experiment", self._on_command)
        bus.subscribe("cmd/feedback", self._on_feedback)
        bus.subscribe("face/expression", self._on_face)
        bus.subscribe("emotion/state", self._on_emotion)

    # --- bus callbacks (Zenoh threads: store and return) ---------------------------------------------

    def _on_command(self, command: ExperimentCommand) -> None:
        self._commands.put(command)

    def _on_feedback(self, command: FeedbackCommand) -> None:
        with self._lock:
            pacing = self._pacing
            if pacing is not None:
                self._manual = command
        if pacing is None:
            self.bus.acknowledge("cmd/feedback", command.expression, refused=self._not_paced_reason())
        else:
            self.bus.acknowledge(
                "cmd/feedback", command.expression, detail=f"counts for the paced step {pacing[1]} of trial {pacing[0]}"
            )

    def _not_paced_reason(self) -> str:
        setting = self.setting
        if not setting.social:
            return f"not in a paced step: setting {setting.name} has no social reward"
        first, last = setting.window
        return (
            f"not in a paced step: manual feedback counts only while the agent waits in e during trials {first}-{last}"
        )

    def _on_face(self, reading: FaceExpression) -> None:
        self.faces.put(reading)

    def _on_emotion(self, state: EmotionState) -> None:
        with self._lock:
            self._emotion = state

    # --- the human's reaction -----------------------------------------------------------------------

    def await_reaction(self, move: tuple[str, int, int], move_time: float) -> Reaction:
        """The human's reaction to the move published at `move_time`: the manual key given during the wait,
        else the face reading that can judge it (see the module docstring), else why there is none."""
        a = self.cfg.agent
        heard_before = self.faces.arrivals
        if self._frame_per_move:
            got = self.faces.wait_for_move(move, a.frame_timeout_seconds, self._stop)
            if got is None and not self._stop.is_set():
                log.warning(
                    "no camera frame for paced move %s within agent.frame_timeout_seconds = %s s; the "
                    "step counts as no_fresh_reading",
                    move,
                    a.frame_timeout_seconds,
                )
        else:
            if a.pace_seconds > 0:
                self.clock.wait(self._stop, move_time + a.pace_seconds - self.clock.time())
            fresh_from = move_time + a.min_reaction_seconds
            got = self.faces.wait(
                lambda r: r.capture_time >= fresh_from,
                a.reading_grace_seconds if not self._manual_given() else 0.0,
                self._stop,
            )
            got = got or self.faces.latest
        with self._lock:
            manual, self._manual, self._pacing = self._manual, None, None  # later keys are answered "refused"
        read_time = self.clock.time()
        if self._frame_per_move:
            reaction = judge_frame(got, read_time=read_time)
        else:
            reaction = judge(
                got,
                move_time=move_time,
                read_time=read_time,
                min_lag=a.min_reaction_seconds,
                stale_s=a.expression_stale_seconds,
                heard_since_move=self.faces.arrivals > heard_before,
            )
        if manual is not None:
            return dataclasses.replace(
                reaction,
                human=float(HUMAN_VALUE[manual.expression]),
                source="manual",
                outcome="manual",
                manual=manual.expression,
            )
        return reaction

    def _manual_given(self) -> bool:
        with self._lock:
            return self._manual is not None

    def emotion_feedback(self) -> Feedback:
        with self._lock:
            state = self._emotion
        return feedback(state, self.cfg.emotion) if state is not None else NEUTRAL

    # --- sessions -----------------------------------------------------------------------------------

    def _wanted(self, setting: Setting) -> SessionInfo:
        a = self.cfg.agent
        return SessionInfo(
            setting=setting.name,
            base_seed=a.seed,
            variant=a.variant,
            maze=a.maze,
            trials=a.trials,
            cap=a.cap,
            variant_switches=get_variant(a.variant).switches(),
        )

    def begin(self, setting: Setting, *, by_command: bool = False) -> str:
        """Resume the newest unfinished session of `setting` (unless --new), else start a new one; says which."""
        a = self.cfg.agent
        root = self.cfg.rig.session_dir
        want = self._wanted(setting)
        session = Session.find_resumable(root, want) if self._allow_resume else None
        self._allow_resume = True  # --new applies to the first run only
        state, live = None, None
        if session is not None:
            try:
                live = self._learner(setting, session.info)
                state = session.load_checkpoint(self._fits(setting, session.info), resuming=True)
                if state is not None:
                    self._restore(live, state, session)
            except CheckpointError as e:
                log.error(
                    "cannot resume session %s (%s); it is kept as it is, marked 'refused', and a new session starts",
                    session.path,
                    e,
                )
                session.mark("refused", reason=str(e))
                session, state = None, None
        if session is None:
            run = Session.next_run_index(root, want)
            info = dataclasses.replace(want, run=run, seed=run_seed(a.seed, run))
            session = Session.create(root, info, self.cfg.to_toml())
            live = self._learner(setting, info)
            log.info("new session %s (setting %s, run %d, seed %d)", session.path, setting.name, run, info.seed)
        self.session, self.setting, self.live = session, setting, live
        self.records = list(state["records"]) if state is not None else []
        self.manual_events = int(state.get("manual_events", 0)) if state is not None else 0
        saved = state.get("reactions") if state is not None else None
        self.reactions = collections.Counter(
            {o: n for o, n in saved.items() if o in PACED_OUTCOMES and isinstance(n, int) and n >= 0}
            if isinstance(saved, dict)
            else {}
        )
        problems = session.verify(self.records)  # what `earl sessions check` reports
        if problems:
            log.warning("session %s: %s; repairing it", session.path, "; ".join(problems))
        restored = session.reconcile_trials(self.records)
        if state is not None:
            log.info("resumed session %s at trial %d (%d trials done)", session.path, live.trial, len(self.records))
        # A run begun by `start` (a setting with an unfinished run): its listeners fetched this process's
        # caches when they found them, before, and never heard these trials from it, so they go out live
        # (docs/bus.md). At a (re)start of the process its new caches are found after they are filled.
        for row in self.records:
            if row["trial"] in restored or by_command:  # never on disk, so never published: out live once
                self.bus.publish("agent/trial", AgentTrial(**row))
            else:  # refill the history cache for late joiners; live subscribers had it already
                self.bus.publish_to_history("agent/trial", AgentTrial(**row))
        self.state = RunState.FINISHED if self.live.finished else RunState.RUNNING
        self.publish_status()
        if state is not None:
            return f"resumed run {session.info.run} of {setting.name} at trial {live.trial} (session {session.name})"
        return f"started run {session.info.run} of {setting.name} (session {session.name})"

    def _learner(self, setting: Setting, info: SessionInfo) -> LiveRun:
        return live_for_session(self.cfg, info, self.maze, setting)

    def _fits(self, setting: Setting, info: SessionInfo):
        """The check a checkpoint of this session must pass before anything of it is applied."""
        return lambda state: check_session_state(state, lambda: self._learner(setting, info))

    @staticmethod
    def _restore(live: LiveRun, state: dict[str, Any], session: Session) -> None:
        """Load a checkpoint into `live`; anything that does not fit is a CheckpointError, not a crash."""
        try:
            live.load_state_dict(state["live"])
            records = state["records"]
            if [r["trial"] for r in records] != list(range(1, len(records) + 1)):
                raise ValueError("its trial records are not 1..n")
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError) as e:
            raise CheckpointError(f"{session.path}: the checkpoint does not fit this learner: {e!r}") from e

    def checkpoint(self) -> None:
        if self.live is None or self.session is None:
            return
        self.session.save_checkpoint(
            {
                "live": self.live.state_dict(),
                "records": self.records,
                "manual_events": self.manual_events,
                "reactions": dict(self.reactions),
                "time": self.clock.time(),
            }
        )

    def end_session(self, state: str) -> None:
        if self.session is not None:
            self.checkpoint()
            self.session.mark(state, reactions=totals(self.records))
        self.live = None

    # --- the step loop ------------------------------------------------------------------------------

    def step(self) -> None:
        live = self.live
        pending = live.act()
        paced = bool(pending.in_social_cell) and self.setting.paced(pending.trial)
        human, source = 0.0, "none"
        reaction = None
        move_time = 0.0
        if paced:
            with self._lock:
                self._pacing = (pending.trial, pending.step)
            move_time = self._publish_step(pending, None, paced=True, source="none", provisional=True)
            reaction = self.await_reaction((self.session.name, pending.trial, pending.step), move_time)
            self.reactions[reaction.outcome] += 1
            human, source = reaction.human, reaction.source
        elif pending.in_social_cell:
            reaction = Reaction(0.0, "none", "outside_window" if self.setting.social else "not_paced")
        fb = self.emotion_feedback()
        if (fb.beta_scale, fb.lr_scale) != self._meta:
            live.set_meta(beta_scale=fb.beta_scale, lr_scale=fb.lr_scale)
            self._meta = (fb.beta_scale, fb.lr_scale)
        result = live.learn(human, extra_reward=fb.extra_reward)
        if source == "manual" and result.social_reward != 0.0:
            self.manual_events += 1
        if reaction is not None:
            self._publish_reaction(pending, reaction, result, paced=paced, move_time=move_time)
        self._publish_step(pending, result, paced=paced, source=source if paced else "none")
        if result.trial_record is not None:
            self.finish_trial(result.trial_record)
        if live.finished:
            log.info("run finished: %d trials (session %s)", len(self.records), self.session.path)
            self.end_session("finished")
            self.state = RunState.FINISHED
            self.publish_status()

    def finish_trial(self, record: TrialRecord) -> None:
        counts = {outcome: self.reactions[outcome] for outcome in PACED_OUTCOMES}
        trial = AgentTrial.of(
            record,
            session=self.session.name,
            manual_events=self.manual_events,
            time=self.clock.time(),
            reactions=counts,
        )
        row = trial.row()
        self.records.append(row)
        self.manual_events = 0
        self.reactions.clear()
        self._warn_unusable(record.trial, counts)
        # checkpoint first, then the row: a crash between them leaves a checkpoint that holds the row,
        # and resuming restores it (Session.reconcile_trials); the other order could lose the trial
        try:
            if len(self.records) % self.cfg.agent.checkpoint_every_trials == 0:
                self.checkpoint()
            self.session.append_trial(row)
        except OSError as e:  # ENOSPC and friends: hold the run, keep what is written, no crash loop
            self.hold_for_disk(f"writing trial {record.trial} failed: {e}")
            return
        self.bus.publish("agent/trial", trial)

    def _warn_unusable(self, trial: int, counts: dict[str, int]) -> None:
        unusable, paced = unusable_share(counts)
        if paced and unusable / paced > self.cfg.agent.reaction_warn_share:
            why = ", ".join(
                f"{outcome} {n}" for outcome, n in counts.items() if n and outcome not in ("face", "manual")
            )
            log.warning(
                "trial %d: %d of %d paced steps had no usable face reading (%s), more than "
                "agent.reaction_warn_share = %s; they counted as neutral. Check the camera (frame rate, "
                "lighting, calibration) or agent.pace_seconds (docs/design.md, the causal live loop)",
                trial,
                unusable,
                paced,
                why,
                self.cfg.agent.reaction_warn_share,
            )

    def _publish_step(self, pending, result, *, paced: bool, source: str, provisional: bool = False) -> float:
        """Publish one agent/step; returns its time (for a provisional step: when the move was published)."""
        message = AgentStep(
            session=self.session.name,
            setting=self.setting.name,
            run=self.session.info.run,
            trial=pending.trial,
            step=pending.step,
            x=pending.x,
            y=pending.y,
            heading=pending.heading,
            cell=pending.cell,
            action=pending.action,
            env_reward=pending.env_reward,
            social_reward=result.social_reward if result else 0.0,
            social_source=source,
            value=pending.value,
            next_value=result.next_value if result else 0.0,
            td_error=result.td_error if result else 0.0,
            preferences=list(pending.preferences),
            in_social_cell=pending.in_social_cell,
            paced=paced,
            done=pending.done,
            time=self.clock.time(),
            provisional=provisional,
        )
        if provisional:  # the camera's face and the person react to this one: never dropped under load
            self.bus.publish_reliably("agent/step", message)
        else:
            self.bus.publish("agent/step", message)
        return message.time

    def _publish_reaction(self, pending, reaction: Reaction, result, *, paced: bool, move_time: float) -> None:
        self.bus.publish(
            "agent/reaction",
            AgentReaction(
                session=self.session.name,
                run=self.session.info.run,
                trial=pending.trial,
                step=pending.step,
                paced=paced,
                outcome=reaction.outcome,
                human=reaction.human,
                social_reward=result.social_reward,
                face=reaction.face,
                face_age_s=reaction.face_age_s,
                face_latency_s=reaction.face_latency_s,
                manual=reaction.manual,
                move_time=move_time,
                time=self.clock.time(),
            ),
        )

    # --- disk space -------------------------------------------------------------------------------

    def disk_ok(self) -> bool:
        """False while less than rig.min_free_mb is free under the session directory (the run is held). A
        floor of 0 holds only on a failed write (ENOSPC); any hold ends with at least 1 MB free and a
        checkpoint that could be written."""
        self._last_disk_check = self.clock.monotonic()
        floor = self.cfg.rig.min_free_mb
        free = free_mb(self.cfg.rig.session_dir)
        if free >= floor and (self.state is not RunState.DISK_FULL or free >= max(floor, 1)):
            if self.state is RunState.DISK_FULL:
                try:
                    self.release_disk_hold(free)
                except OSError as e:
                    if e.errno not in DISK_FULL:
                        raise
                    self.state = RunState.DISK_FULL  # still full after all: hold on, try again in a second
                    log.warning("disk still full (%s); the run stays held", e)
                    return False
            return True
        self.hold_for_disk(f"{free:.0f} MB free under {self.cfg.rig.session_dir}, below rig.min_free_mb = {floor}")
        return False

    def hold_for_disk(self, why: str) -> None:
        if self.state is RunState.DISK_FULL:
            return
        log.error(
            "disk full: %s; the run is held (everything written so far is intact) and goes on by itself "
            "once space is freed",
            why,
        )
        self._held_from = self.state
        self.state = RunState.DISK_FULL
        self.publish_status()

    def release_disk_hold(self, free: float) -> None:
        """Write what the hold kept out (rows, a checkpoint), then go on; an OSError leaves the hold on."""
        if self.session is not None and self.live is not None:
            restored = self.session.reconcile_trials(self.records)  # rows a full disk kept out
            self.checkpoint()
            for row in self.records:
                if row["trial"] in restored:
                    self.bus.publish("agent/trial", AgentTrial(**row))
            if self.live.finished and self._held_from is RunState.RUNNING:  # the run's last write was what failed
                self.end_session("finished")
                self._held_from = RunState.FINISHED
        log.warning("disk space is back (%.0f MB free); the run goes on", free)
        self.state = self._held_from or RunState.IDLE
        self._held_from = None
        self.publish_status()

    # --- commands and status ------------------------------------------------------------------------

    def handle(self, command: ExperimentCommand) -> None:
        """Apply one `cmd/experiment` and answer it on `ack/agent`: what was done, or why not."""
        refused, detail = self._apply(command)
        if refused is not None:  # logged at info: the sender sees the reason in the ack
            notes.info(
                "cmd/experiment refused",
                "cmd/experiment %s%s refused: %s",
                cut(command.action, 20),
                f" {cut(command.setting)}" if command.setting else "",
                refused,
            )
        self.bus.acknowledge("cmd/experiment", command.action, refused=refused, detail=detail)
        self.publish_status()

    def _apply(self, command: ExperimentCommand) -> tuple[str | None, str]:
        """(why it was refused, or None; what was done): `run_control.decide` says, this carries it out."""
        wanted, unusable = None, None
        if command.setting is not None:
            if command.setting not in self.settings:
                unusable = f"unknown setting {cut(command.setting)}; allowed: {', '.join(self.settings)}"
            else:
                wanted = self.settings[command.setting]
                unusable = torch_engine_refusal(wanted)
        trial = self.live.trial if self.live is not None else 0
        decision = decide(
            command.action,
            self.state,
            setting=self.setting.name,
            wanted=wanted.name if wanted is not None else None,
            unusable=unusable,
            trial=trial,
        )
        if decision.refused is not None:
            return decision.refused, ""
        effect = decision.effect
        if effect is Effect.BEGIN:
            return None, self.begin(wanted or self.setting, by_command=True)
        if effect is Effect.CHOOSE_SETTING:
            self.setting = wanted
            notes.info("setting", "setting for the next run: %s", wanted.name)
            detail = f"the next start runs setting {wanted.name}"
        elif effect is Effect.UNPAUSE:
            detail = (
                f"resumed the run of {self.setting.name} at trial {trial}"
                if command.action == "start"
                else f"resumed at trial {trial}"
            )
        elif effect is Effect.PAUSE:
            self.checkpoint()
            detail = f"paused at trial {trial} (checkpointed)"
        else:  # Effect.STOP
            session = self.session.name
            log.info("run stopped by the experimenter at trial %d", trial)
            self.end_session("stopped")
            detail = f"run ended at trial {trial}; session {session} is marked stopped"
        self.state = decision.state
        return None, detail

    def publish_status(self) -> None:
        self._last_status = self.clock.monotonic()
        live, session = self.live, self.session
        trial = live.trial if live is not None else (self.records[-1]["trial"] if self.records else 0)
        paced = live is not None and self.setting.paced(trial)
        self.bus.publish(
            "agent/status",
            AgentStatus(
                session=session.name if session else "",
                setting=self.setting.name,
                run=session.info.run if session else 0,
                trial=trial,
                state=self.state,
                paced=paced,
                variant=self.cfg.agent.variant,
                trials_total=self.cfg.agent.trials,
                maze=self.cfg.agent.maze,
                time=self.clock.time(),
                definition=self.setting.as_dict(),
                next_setting=self.setting.name,
                settings={name: s.as_dict() for name, s in self.settings.items()},
            ),
        )

    def serve(self, max_steps: int | None = None) -> int:
        """Run until stop() (or `max_steps` steps, for benchmarks); returns the number of steps taken."""
        starting = self.cfg.agent.autostart and self.state is RunState.IDLE
        if not starting:
            self.publish_status()
        steps = 0
        while not self._stop.is_set() and (max_steps is None or steps < max_steps):
            ran = False
            try:  # a full disk anywhere (a pause's checkpoint, a new session's files): hold, never crash
                if starting:
                    starting = False
                    if self.disk_ok():
                        self.begin(self.setting)
                if self.clock.monotonic() - self._last_disk_check >= DISK_CHECK_SECONDS:
                    was_held = self.state is RunState.DISK_FULL
                    if self.disk_ok() and was_held and self.state is RunState.IDLE and self.cfg.agent.autostart:
                        self.begin(self.setting)
                while True:
                    try:
                        self.handle(self._commands.get_nowait())
                    except queue.Empty:
                        break
                if self.state is RunState.RUNNING:
                    ran = True
                    self.step()
                    steps += 1
            except OSError as e:
                if e.errno not in DISK_FULL:
                    raise
                self.hold_for_disk(f"writing the session failed: {e}")
            if not ran:
                try:  # idle or held: sleep until a command arrives
                    self._commands.put(self._commands.get(timeout=0.2))
                except queue.Empty:
                    pass
            if self.clock.monotonic() - self._last_status >= self.cfg.agent.status_every_seconds:
                self.publish_status()
        return steps

    def stop(self) -> None:
        self._stop.set()

    def run(self, stop: threading.Event) -> None:
        self._stop = stop
        self.serve()

    def close(self) -> None:
        """Flush: a running or paused run is checkpointed (still resumable) on the way out."""
        if self.state in (RunState.RUNNING, RunState.PAUSED, RunState.DISK_FULL) and self.live is not None:
            try:
                self.checkpoint()
            except OSError as e:
                log.error(
                    "cannot checkpoint session %s on the way out: %s; the previous checkpoint stands",
                    self.session.path,
                    e,
                )
                return
            log.info("checkpointed session %s at trial %d", self.session.path, self.live.trial)


def cuda_available() -> bool:
    import torch  # only for agent.device = cuda...: the CPU agent runs without torch

    return torch.cuda.is_available()


def check(cfg: RigConfig) -> list[str]:
    """Every problem of the agent's configuration: settings file and setting, maze, variant, disk."""
    problems = []
    try:
        resolve_setting(cfg.agent.setting, load_settings(cfg.agent.settings_file))
    except ConfigError as e:
        problems.append(str(e) if "config key" in str(e) else f"config key agent.settings_file: {e}")
    try:
        load_maze(cfg.agent.maze)
    except MazeError as e:
        problems.append(f"config key agent.maze: {e}")
    try:
        get_variant(cfg.agent.variant)
    except ConfigError:
        problems.append(
            f"config key agent.variant: {cfg.agent.variant!r} is not allowed; expected one of {', '.join(VARIANTS)}"
        )
    if cfg.agent.device.startswith("cuda") and not cuda_available():
        problems.append(
            f"config key agent.device: {cfg.agent.device!r} is not allowed here: this torch "
            f"({version('torch')}) sees no CUDA GPU; expected 'cpu'"
        )
    return problems


def build(ctx: Context) -> AgentService:
    if replay_playing(ctx.bus):  # its steps and faces are the past: never learn from them as if live
        raise BusError(
            f"a replay (earl replay) is playing on rig {ctx.cfg.rig.rig_id}; stop it, or run the "
            "live rig under another rig.rig_id"
        )
    service = AgentService(ctx.cfg, ctx.bus, new_session=ctx.args.new, stop=ctx.stop)
    log.info(
        "agent up: setting %s, variant %s, sessions in %s",
        service.setting.name,
        ctx.cfg.agent.variant,
        ctx.cfg.rig.session_dir,
    )
    return service


SERVICE = ServiceDefinition(
    name="agent",
    description=__doc__.split("\n")[0],
    build=build,
    check=check,
    add_arguments=lambda p: p.add_argument(
        "--new", action="store_true", help="start a new session instead of resuming one"
    ),
    stop_bound_s=10.0,
    owns_session_dir=True,
)


def main(argv: list[str] | None = None) -> int:
    return run_service(SERVICE, argv)


if __name__ == "__main__":
    sys.exit(main())
