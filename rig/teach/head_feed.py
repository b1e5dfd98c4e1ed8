"""The child's camera looking at the parent's head: `head/state` into a `HeadFilmSource`, and, frame per
move, the wait until the head shows the parent's reaction to a move (docs/teaching.md).

Frame per move (`agent.pacing = "frame_per_move"`) films one frame per paced move. The frame must show the
head after the parent reacted to that move: the parent publishes `emotion/state` for the move (its trial
and step), the head process commands that pose and reports it on `head/state`; the feed waits until a
head/state commands the pose of the move's emotion and its measured joints are within SETTLED of it (or
until the timeout: then the frame shows the head where it got to, and `unsettled` counts it).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict

from rig.bus import Bus
from rig.head.pad import HeadPose, pad_to_pose
from rig.recognition.head_render import measured_joints
from rig.messages import AgentStep, EmotionState, HeadCommand, HeadState
from rig.recognition.sources import HeadFilmSource

SETTLED = 0.02  # normalised joint units: the measured pose is the commanded one
COMMANDED = 1e-3  # a head/state commands the move's pose (rounding in the message)
EMOTIONS_KEPT = 64


def _matches(a: dict[str, float], b: dict[str, float], tolerance: float) -> bool:
    return all(abs(a.get(name, 0.0) - value) <= tolerance for name, value in b.items())


class HeadFeed:
    def __init__(self, source: HeadFilmSource, params: dict | None = None) -> None:
        self.source = source
        self.params = params
        self._condition = threading.Condition()
        self._state: HeadState | None = None
        self._emotions: OrderedDict[tuple[int, int, int], HeadPose] = OrderedDict()
        self.unsettled = 0  # moves filmed before the head reached the reaction's pose

    def start(self, bus: Bus) -> None:
        bus.subscribe("head/state", self.on_state, history=True)
        bus.subscribe("emotion/state", self.on_emotion)

    def on_state(self, state: HeadState) -> None:
        self.source.show(measured_joints(state.measured, state.commanded), state.eye_rgb)
        with self._condition:
            self._state = state
            self._condition.notify_all()

    def on_emotion(self, emotion: EmotionState) -> None:
        with self._condition:
            self._emotions[(emotion.run, emotion.trial, emotion.step)] = pad_to_pose(
                emotion.pleasure, emotion.arousal, emotion.dominance
            )
            while len(self._emotions) > EMOTIONS_KEPT:
                self._emotions.popitem(last=False)
            self._condition.notify_all()

    def _shows(self, move: tuple[int, int, int]) -> bool:
        pose, state = self._emotions.get(move), self._state
        if pose is None or state is None:
            return False
        return _matches(state.commanded, pose.joints, COMMANDED) and _matches(
            measured_joints(state.measured, state.commanded), pose.joints, SETTLED
        )

    def wait_for(self, step: AgentStep, timeout: float, stop: threading.Event | None = None) -> bool:
        """Wait until the head shows the parent's reaction to `step` (True) or `timeout` s passed (False)."""
        move = (step.run, step.trial, step.step)
        deadline = time.monotonic() + timeout
        with self._condition:
            while not self._shows(move):
                left = deadline - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    self.unsettled += 1
                    return False
                self._condition.wait(min(left, 0.2))
        return True

    def prompt(self, bus: Bus, pad: tuple[float, float, float] | None) -> None:
        """Calibration: hold the head in `pad` (the prompted expression's pose) or release it (None)."""
        if pad is None:
            bus.publish("cmd/head", HeadCommand(action="release"))
        else:
            bus.publish("cmd/head", HeadCommand(action="override", pleasure=pad[0], arousal=pad[1], dominance=pad[2]))
