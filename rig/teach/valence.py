"""What the parent means and shows: its emotion on the child's moves, the valence it means and the wire
control's reading (docs/teaching.md); the head poses the child calibrates on are
`rig.emotion.tdrl.calibration_pads`.

The parent's emotion is the TDRL model (rig/emotion/tdrl.py) fed with the parent's own judgement of each
of the child's moves: joy/distress from the parent's TD error on the move, hope/fear from its V of the
child's new state. The valence it means is the nearest of the three poses the child calibrated on
(neutral, joy, fear) in PAD space: the three readings the child's recogniser can give.
"""

from __future__ import annotations

from rig.emotion.model import Emotion
from rig.emotion.tdrl import TDRLModel
from rig.emotion.transition import Transition
from rig.messages import EXPRESSIONS, FaceExpression, now
from rig.teach.parent import Judgement, Parent

Pose = tuple[float, float, int]


def meant(pad: tuple[float, float, float], pads: dict[str, tuple[float, float, float]]) -> str:
    """The expression the parent means: the calibration pose (`rig.emotion.tdrl.calibration_pads`) nearest its PAD state,
    as the child's recogniser picks the nearest prototype. The wire sends this, the face should show it."""
    return min(pads, key=lambda e: sum((a - b) ** 2 for a, b in zip(pad, pads[e])))


class ParentEmotion:
    """The parent watching one child: its TDRL model over the child's moves, judged by its own V."""

    def __init__(self, parent: Parent, params: dict | None = None) -> None:
        self.parent = parent
        self.model = TDRLModel(**(params or {}))
        self.emotion = Emotion()

    def reset(self) -> None:
        self.model.reset()
        self.emotion = Emotion()

    def feel(self, judgement: Judgement, env_reward: float, done: bool, trial: int = 0, step: int = 0) -> Emotion:
        self.emotion = self.model.step(
            Transition(
                env_reward=env_reward,
                value=judgement.value,
                next_value=judgement.next_value,
                td_error=judgement.td_error,
                done=done,
                trial=trial,
                step=step,
            )
        )
        return self.emotion

    def watch(self, before: Pose, after: Pose, env_reward: float, done: bool, trial: int = 0, step: int = 0) -> Emotion:
        return self.feel(self.parent.judge(before, after, env_reward, done), env_reward, done, trial, step)


def wire_reading(
    pad: tuple[float, float, float],
    pads: dict[str, tuple[float, float, float]],
    move: tuple[str, int, int] | None,
    frame: int,
) -> FaceExpression:
    """The wire control: the parent's valence as a reading the child's agent already consumes (no head, no
    camera). The intensities carry the number itself: happy = max(P, 0), fear = max(-P, 0)."""
    pleasure = pad[0]
    happy, fear = min(1.0, max(pleasure, 0.0)), min(1.0, max(-pleasure, 0.0))
    intensities = {"neutral": max(0.0, 1.0 - happy - fear), "happy": happy, "fear": fear}
    t = now()
    return FaceExpression(
        frame=frame,
        capture_time=t,
        latency_ms=0.0,
        face_found=True,
        intensities={e: intensities[e] for e in EXPRESSIONS},
        dominant=meant(pad, pads),
        confidence=1.0,
        user="wire",
        source="wire",
        move=move,
    )
