"""The TDRL view of emotion (Broekens, Jacobs & Jonker 2015; Moerland, Broekens & Jonker 2018):
joy and distress are the positive and negative temporal-difference error (what just happened was
better or worse than expected), hope and fear the positive and negative value of the state the agent
is now in (anticipated gain or loss). Equations in docs/emotion.md.
"""

from __future__ import annotations

from rig.emotion.dynamics import GEBHARD_PAD, accumulate, follow, squash
from rig.emotion.model import Emotion, IntensityModel, check_decay, check_positive
from rig.emotion.registry import register
from rig.emotion.transition import Transition


@register("tdrl")
class TDRLModel(IntensityModel):
    """Joy/distress from the TD error, hope/fear from V(s').

    `decay`: fraction of joy and distress kept per step (they are events, felt and fading).
    `anticipation_decay`: smoothing of hope and fear toward the current value (they are states, so
    they follow V rather than accumulate). `td_scale` and `value_scale`: sizes that give 0.63.
    """

    VECTORS = {
        "joy": GEBHARD_PAD["joy"],
        "distress": GEBHARD_PAD["distress"],
        "hope": GEBHARD_PAD["hope"],
        "fear": GEBHARD_PAD["fear"],
    }

    def __init__(
        self,
        decay: float = 0.9,
        anticipation_decay: float = 0.5,
        td_scale: float = 1.0,
        value_scale: float = 5.0,
        pad_gain: float = 2.0,
    ) -> None:
        check_decay("decay", decay)
        check_decay("anticipation_decay", anticipation_decay)
        check_positive("td_scale", td_scale)
        check_positive("value_scale", value_scale)
        self.decay = float(decay)
        self.anticipation_decay = float(anticipation_decay)
        self.td_scale = float(td_scale)
        self.value_scale = float(value_scale)
        super().__init__(pad_gain)

    def step(self, t: Transition) -> Emotion:
        i = self.intensities
        i["joy"] = accumulate(i["joy"], squash(t.td_error, self.td_scale), self.decay)
        i["distress"] = accumulate(i["distress"], squash(-t.td_error, self.td_scale), self.decay)
        # After the step the agent stands in s'; at a trial's end there is nothing left to anticipate.
        v = t.bootstrap
        i["hope"] = follow(i["hope"], squash(v, self.value_scale), self.anticipation_decay)
        i["fear"] = follow(i["fear"], squash(-v, self.value_scale), self.anticipation_decay)
        return self.emotion()


def pure_emotion(name: str, params: dict | None = None) -> tuple[float, float, float]:
    """The PAD of the TDRL model holding only `name` (joy, distress, hope, fear) at full intensity."""
    model = TDRLModel(**(params or {}))
    model.intensities[name] = 1.0
    return model.emotion().pad


def calibration_pads(params: dict | None = None) -> dict[str, tuple[float, float, float]]:
    """The head's poses the child calibrates on, per recognised expression: its neutral, joy and fear."""
    return {"neutral": (0.0, 0.0, 0.0), "happy": pure_emotion("joy", params), "fear": pure_emotion("fear", params)}
