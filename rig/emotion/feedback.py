"""How the agent's emotion flows back into its learning, each path switched in `[emotion]`.

- `as_intrinsic_reward`: extra reward = intrinsic_reward_scale * pleasure (valence as an internal
  reinforcer, "reward modification" in the survey of Moerland et al. 2018).
- `as_meta_parameter = "beta"`: beta is multiplied by 1 + meta_parameter_scale * pleasure: feeling
  good exploits, feeling bad explores (Broekens, Kosters & Verbeek 2007, valence-controlled selection).
- `as_meta_parameter = "learning_rate"`: the MLP learning rate is multiplied by
  1 + meta_parameter_scale * arousal: aroused agents learn faster (Doya 2002, neuromodulators as
  meta-parameters).

Switched off, every path is exactly neutral (0, 1, 1), so the learner computes what it would with no
emotion model at all. `meta_parameter_scale` is at most 1 (config), so no scale goes negative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.config import EmotionSection
from rig.messages import EmotionState


@dataclass(frozen=True)
class Feedback:
    extra_reward: float = 0.0  # added to the step's reward before the learner trains on it
    beta_scale: float = 1.0  # multiplies the scheduled Boltzmann beta
    lr_scale: float = 1.0  # multiplies the scheduled MLP learning rate


NEUTRAL = Feedback()


def _axis(value: float) -> float:
    """A PAD axis as received, made safe: non-finite reads as 0, the rest is clamped into [-1, 1]."""
    value = float(value)
    return 0.0 if not math.isfinite(value) else min(1.0, max(-1.0, value))


def feedback(emotion_state: EmotionState | None, cfg: EmotionSection) -> Feedback:
    """The learning signals `cfg` asks for, from the latest emotion (None: none received yet)."""
    if emotion_state is None:
        return NEUTRAL
    pleasure, arousal = _axis(emotion_state.pleasure), _axis(emotion_state.arousal)
    extra_reward = cfg.intrinsic_reward_scale * pleasure if cfg.as_intrinsic_reward else 0.0
    beta_scale = 1.0 + cfg.meta_parameter_scale * pleasure if cfg.as_meta_parameter == "beta" else 1.0
    lr_scale = 1.0 + cfg.meta_parameter_scale * arousal if cfg.as_meta_parameter == "learning_rate" else 1.0
    return Feedback(extra_reward=extra_reward, beta_scale=beta_scale, lr_scale=lr_scale)
