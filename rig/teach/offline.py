"""The teaching experiment offline: the same parent, head renderer, tracker and recogniser as the live loop,
one rendered frame per paced step, many children in lockstep (docs/teaching.md).

Per pair k three children start from the same seed (`core.run_seed(base_seed, k)`): one non-social, one
taught through the head and a camera (the parent's emotion -> PAD -> head pose -> rendered frame -> sticker
tracker -> the child's recogniser, calibrated on the head -> happy/neutral/fear), and one taught through a
wire (the valence the parent means, as a number, no head, no camera). The parent watches every step of its
child; a paced step (the child in `e` inside the window) gets the reading. Frame per move, as the live loop
in `agent.pacing = "frame_per_move"`: the head is filmed once it has reached the pose of the parent's
reaction (the emulator's slew is not modelled here; the live loop has it).
"""

from __future__ import annotations

import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import cast

import msgspec
import numpy as np
import torch

from rig.agent import core
from rig.agent.batched import BatchedLearner
from rig.config import CameraSection
from rig.head.pad import pad_to_pose
from rig.messages import EXPRESSIONS, HUMAN_VALUE
from rig.recognition.from_config import make_calibration, make_recognizer, make_source, tracker_settings
from rig.recognition.prototypes import CalibrationStore, Prototypes
from rig.recognition.recognizer import Recognizer
from rig.recognition.sources import HeadFilmSource
from rig.recognition.tracking import StickerTracker
from rig.settings import Setting
from rig.teach.parent import Parent, judgement
from rig.emotion.tdrl import calibration_pads
from rig.teach.valence import ParentEmotion, meant
from rig.world.gridworld import START_HEADING
from rig.world.maze import Maze

ARMS = ("non-social", "face", "wire")
FILM_PERIOD_S = 0.5  # scene time between two filmed paced steps of one child (the head's sway and light)


def head_source(camera: CameraSection, seed: int = 0) -> HeadFilmSource:
    """The child's camera on the head, as the camera process builds it for camera.source = "head"."""
    return cast(HeadFilmSource, make_source(msgspec.structs.replace(camera, source="head"), seed))


def calibrate_on_head(
    camera: CameraSection, store: CalibrationStore, user: str = "head", params: dict | None = None, seed: int = 0
) -> Prototypes:
    """The calibration wizard fed with frames of the head holding its neutral, joy and fear poses, as
    `earl calibrate --user head` does live; saved in `store`. RuntimeError when a capture is refused."""
    source = head_source(camera, seed)
    session = make_calibration(camera, user, store)
    session.settle_seconds = 0.0
    tracker = StickerTracker(tracker_settings(camera))
    pads, t, attempts = calibration_pads(params), 0.0, 0
    while session.active and attempts < 10 * len(EXPRESSIONS):
        attempts += 1
        pose = pad_to_pose(*pads[session.expression])
        session.capture()
        while session.capturing:
            t += 1.0 / camera.fps
            frame = source.film(pose.joints, pose.rgb, t, stamp=time.time() + 1.0)
            session.feed(tracker.track(frame.image), frame.capture_time, frame.image)
    if session.result is None:
        raise RuntimeError(f"calibration on the head failed: {session.error}")
    return session.result


@dataclass
class TeachResult:
    steps: dict[str, np.ndarray]  # arm -> (runs, trials) steps per trial
    confusion: Counter = field(default_factory=Counter)  # (meant, read) over the face arm's paced steps
    wire_meant: Counter = field(default_factory=Counter)  # meant valence over the wire arm's paced steps
    no_face: int = 0  # face-arm paced steps whose frame showed no face
    prototypes: Prototypes | None = None
    seconds: float = 0.0


def run_offline(
    maze: Maze,
    parent: Parent,
    setting: Setting,
    camera: CameraSection,
    *,
    runs: int = 20,
    trials: int = 100,
    base_seed: int = 1,
    cap: int = 5000,
    variant: str = "default",
    params: dict | None = None,
    prototypes: Prototypes | None = None,
    progress: Callable[[int, int], None] | None = None,
    on_trial: Callable | None = None,
) -> TeachResult:
    """Run `runs` pairs of the three arms for `trials` trials (see the module doc)."""
    started = time.monotonic()
    non_social = Setting(name="non-social", magnitude=0.0)
    if prototypes is None:
        with tempfile.TemporaryDirectory() as directory:
            prototypes = calibrate_on_head(camera, CalibrationStore(directory), params=params)
    recognizer: Recognizer = make_recognizer(camera, prototypes)
    settings = tracker_settings(camera, prototypes)
    engine = BatchedLearner(maze, len(ARMS) * runs, variant=variant, trials=trials, cap=cap)
    for k in range(runs):
        seed = core.run_seed(base_seed, k)
        for a, arm in enumerate(ARMS):
            engine.load_run(a * runs + k, seed, non_social if arm == "non-social" else setting)
    pads = calibration_pads(params)
    watched = torch.arange(runs, len(ARMS) * runs)  # the face and wire children
    emotions = [ParentEmotion(parent, params) for _ in watched]
    sources = [head_source(camera, seed=k) for k in range(runs)]
    trackers = [StickerTracker(settings) for _ in range(runs)]
    film_clock = np.zeros(runs)
    result = TeachResult({arm: np.full((runs, trials), np.nan) for arm in ARMS}, prototypes=prototypes)
    finished = 0
    start_value = float(parent.values(np.array([[*maze.start_pose(), START_HEADING]]))[0])
    before_values = np.full(len(watched), start_value)
    while finished < len(ARMS) * runs:
        pending = engine.act()
        # V_parent(s') from the child's own percept of s' (the engine just computed it; undo the child's
        # input centring, the parent applies its own)
        s_next = engine._pending_next[2][watched].double()
        raw = (s_next - engine.input_shift[watched, None]) / engine.input_scale[watched, None]
        after_values = parent.values_of_percepts(raw)
        n = len(watched)
        env, food = pending.env_reward[watched].tolist(), pending.food[watched].tolist()
        paced = (pending.in_social_cell & pending.in_window & engine.active)[watched].tolist()
        human = torch.zeros(engine.runs, dtype=engine.dtype)
        for i in range(n):
            j = judgement(float(before_values[i]), float(after_values[i]), env[i], food[i])
            emotion = emotions[i].feel(j, env[i], food[i])
            if not paced[i]:
                continue
            wanted = meant(emotion.pad, pads)
            slot = int(watched[i])
            if i >= runs:  # the wire
                result.wire_meant[wanted] += 1
                human[slot] = HUMAN_VALUE[wanted]
                continue
            pose = pad_to_pose(*emotion.pad)
            film_clock[i] += FILM_PERIOD_S
            frame = sources[i].film(pose.joints, pose.rgb, film_clock[i])
            reading = recognizer.recognise(trackers[i].track(frame.image))
            read = reading.dominant if reading.found else "no face"
            result.confusion[(wanted, read)] += 1
            result.no_face += not reading.found
            human[slot] = HUMAN_VALUE[reading.dominant] if reading.found else 0.0
        learned = engine.learn(human)
        before_values = np.where(learned.ended[watched].numpy(), start_value, after_values)
        for ended in learned.ended_trials:
            arm, k = ARMS[ended.slot // runs], ended.slot % runs
            result.steps[arm][k, ended.trial - 1] = ended.steps
            if on_trial is not None:
                on_trial(arm, k, ended)
            if ended.trial >= trials:
                engine.deactivate(ended.slot)
                finished += 1
                if progress is not None:
                    progress(finished, len(ARMS) * runs)
    result.seconds = time.monotonic() - started
    return result
