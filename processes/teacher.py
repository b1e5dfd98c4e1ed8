"""earl-teacher: the parent of the teaching loop, a trained agent watching the child (docs/teaching.md).

Loads the parent from `teacher.checkpoint` (a finished run on `agent.maze`; anything else is refused at
start, exit 2, with the reason), subscribes the child's `agent/step` and judges each move with the parent's
own value function: its TD error on the child's move and its V of the child's new state feed a TDRL
emotion model (`emotion.params`), published on `emotion/state` (so the head shows the parent's emotion
through the normal PAD mapping; the child's own emotion process does not run in the loop). A paced move
is judged from its provisional step, at once, so the head can react before the child's camera films it;
the complete copy that follows is not judged again. With `teacher.channel = "wire"` the valence the parent
means also goes straight to the child as a reading on `face/expression` (source "wire"), tagged with the
move in frame-per-move pacing: the control arm with no head and no camera.
"""

from __future__ import annotations

import logging
import sys
import threading

from rig.bus import Bus
from rig.checkpoint import CheckpointError
from rig.config import ConfigError, RigConfig
from rig.messages import AgentStep, now
from rig.ratelimit import RateLimitedLog, cut
from rig.service import Context, ServiceDefinition, run_service
from rig.teach.parent import Parent, load_parent
from rig.emotion.tdrl import calibration_pads
from rig.teach.valence import ParentEmotion, wire_reading
from rig.world.gridworld import START_HEADING
from rig.world.maze import MazeError, load_maze

log = logging.getLogger("earl.teacher")

MODEL_NAME = "teacher-tdrl"


class TeacherService:
    def __init__(self, cfg: RigConfig, bus: Bus, parent: Parent) -> None:
        self.bus = bus
        self.parent = parent
        self.channel = cfg.teacher.channel
        self.frame_per_move = cfg.agent.pacing == "frame_per_move"
        params = dict(cfg.emotion.params)
        self.emotion = ParentEmotion(parent, params)
        self.pads = calibration_pads(params)
        self.start_pose = (*parent.maze.start_pose(), START_HEADING)
        self._run: tuple[str, str, int] | None = None
        self._pose: tuple[float, float, int] | None = None  # the child's pose after the last judged move
        self._judged: tuple[str, int, int] | None = None  # that move (session, trial, step)
        self._lock = threading.Lock()
        self._notes = RateLimitedLog(log)
        self.judged = 0
        self.wired = 0

    def start(self) -> None:
        self.bus.publisher("emotion/state", history=1)
        self.bus.publish("emotion/state", self.emotion.emotion.to_message(MODEL_NAME, time=now()))  # neutral
        if self.channel == "wire":  # the agent waits for each move's reading frame per move: never dropped
            self.bus.publisher("face/expression", block=self.frame_per_move)
        self.bus.subscribe("agent/step", self.on_step)

    def on_step(self, step: AgentStep) -> None:
        move = (step.session, step.trial, step.step)
        with self._lock:
            if move == self._judged:
                return  # the complete copy of a paced move judged from its provisional step
            run = (step.session, step.setting, step.run)
            if run != self._run:
                if self._run is not None:
                    self._notes.info("new run", "new run %s: the parent starts watching afresh", cut(run))
                self.emotion.reset()
                self._run, self._pose = run, None
            before = self.start_pose if step.step == 1 or self._pose is None else self._pose
            after = (step.x, step.y, step.heading)
            emotion = self.emotion.watch(before, after, step.env_reward, step.done, step.trial, step.step)
            self._pose, self._judged = (self.start_pose if step.done else after), move
            self.judged += 1
            self.bus.publish(
                "emotion/state",
                emotion.to_message(MODEL_NAME, run=step.run, trial=step.trial, step=step.step, time=now()),
            )
            if self.channel == "wire" and step.paced and step.in_social_cell:
                self.wired += 1
                self.bus.publish(
                    "face/expression",
                    wire_reading(emotion.pad, self.pads, move if self.frame_per_move else None, self.wired),
                )


def load(cfg: RigConfig) -> Parent:
    """The parent of `teacher.checkpoint`; ConfigError naming the key and the reason when unusable."""
    if not cfg.teacher.checkpoint:
        raise ConfigError(
            "config key teacher.checkpoint: empty; the teacher needs a finished run's checkpoint "
            "(`earl teach --teacher CHECKPOINT`, docs/teaching.md)"
        )
    try:
        return load_parent(cfg.teacher.checkpoint, load_maze(cfg.agent.maze))
    except MazeError as e:
        raise ConfigError(f"config key agent.maze: {e}") from e
    except CheckpointError as e:
        raise ConfigError(f"config key teacher.checkpoint: {e}") from e


def check(cfg: RigConfig) -> list[str]:
    if not cfg.teacher.checkpoint:
        return []  # no teacher in this rig (`earl up` does not start it)
    try:
        load(cfg)
    except ConfigError as e:
        return [str(e)]
    return []


class TeacherRun:
    def __init__(self, ctx: Context) -> None:
        parent = load(ctx.cfg)
        self.service = TeacherService(ctx.cfg, ctx.bus, parent)
        self.service.start()
        log.info(
            "teacher running: parent %s (%d trials) on maze %s, channel %s",
            parent.source,
            parent.trials_done,
            ctx.cfg.agent.maze,
            ctx.cfg.teacher.channel,
        )

    def run(self, stop: threading.Event) -> None:
        stop.wait()

    def close(self) -> None:
        log.info("stopping after judging %d moves (%d wire readings)", self.service.judged, self.service.wired)


SERVICE = ServiceDefinition(
    name="teacher", description=__doc__.split("\n\n")[0], build=TeacherRun, check=check, stop_bound_s=5.0
)


def main(argv: list[str] | None = None) -> int:
    return run_service(SERVICE, argv)


if __name__ == "__main__":
    sys.exit(main())
