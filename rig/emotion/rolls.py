"""Rolls' theory: emotions are states elicited by instrumental reinforcers (rewards and punishers).

Rolls (1990, 2005 "Emotion Explained", ch. 2) places each emotion by the reinforcement contingency
that elicits it: a reward (S+) presented -> pleasure; a punisher (S-) presented, or a stimulus
associated with one -> fear; a reward omitted or terminated -> frustration/anger; a punisher omitted
or terminated -> relief. Intensity grows with the reinforcer's magnitude. Equations in docs/emotion.md.
"""

from __future__ import annotations

from rig.emotion.dynamics import GEBHARD_PAD, accumulate, squash
from rig.emotion.model import Emotion, IntensityModel, check_decay, check_positive
from rig.emotion.registry import register
from rig.emotion.transition import Transition


@register("rolls")
class RollsModel(IntensityModel):
    """Pleasure, fear, frustration and relief from the presentation, omission and termination of
    rewards and punishers.

    `decay`: fraction of each intensity kept per step. `reward_scale`: reinforcer size that gives
    intensity 0.63 (the social reward m = 2 by default). `pad_gain`: see `pad_from_intensities`.
    """

    VECTORS = {
        "pleasure": GEBHARD_PAD["joy"],
        "fear": GEBHARD_PAD["fear"],
        "frustration": GEBHARD_PAD["anger"],  # Rolls: frustration/anger when an active response is open
        "relief": GEBHARD_PAD["relief"],
    }

    def __init__(self, decay: float = 0.9, reward_scale: float = 2.0, pad_gain: float = 2.0) -> None:
        check_decay("decay", decay)
        check_positive("reward_scale", reward_scale)
        self.decay = float(decay)
        self.reward_scale = float(reward_scale)
        super().__init__(pad_gain)

    def reset(self) -> None:
        super().reset()
        # The reward and punisher being received on the previous step: their end is a termination.
        self.last_reward = 0.0
        self.last_punisher = 0.0

    def step(self, t: Transition) -> Emotion:
        reward, punisher = max(t.reward, 0.0), max(-t.reward, 0.0)
        expected = t.expected_reward
        # Omission: the value function predicted a reinforcer this step that did not come (r - delta).
        omitted_reward = min(max(expected, 0.0), max(-t.td_error, 0.0))
        omitted_punisher = min(max(-expected, 0.0), max(t.td_error, 0.0))
        terminated_reward = max(self.last_reward - reward, 0.0)
        terminated_punisher = max(self.last_punisher - punisher, 0.0)
        # A state whose value is negative is a secondary (learned) punisher: conditioned fear.
        secondary_punisher = max(-t.bootstrap, 0.0)
        impulses = {
            "pleasure": reward,
            "fear": punisher + secondary_punisher,
            "frustration": omitted_reward + terminated_reward,
            "relief": omitted_punisher + terminated_punisher,
        }
        for name, size in impulses.items():
            self.intensities[name] = accumulate(self.intensities[name], squash(size, self.reward_scale), self.decay)
        # A trial's end moves the agent back to the start: nothing it was receiving carries over.
        self.last_reward, self.last_punisher = (0.0, 0.0) if t.done else (reward, punisher)
        return self.emotion()
