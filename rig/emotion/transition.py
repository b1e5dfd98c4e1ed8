"""What an emotion model sees of one learning step: a small, plain record built from `agent/step`.

Models are written against `Transition`, not against the bus message, so that a researcher can drive
them from a batch run, a log file or a test without any Zenoh in sight. Every number is made finite on
the way in (a diverged network can emit NaN or inf when the learner is called directly): a model never
has to guard against them itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.messages import AgentStep


def finite(x: float) -> float:
    """`x` as a float, with NaN read as 0 and +-inf as the largest float of that sign."""
    x = float(x)
    if math.isnan(x):
        return 0.0
    if math.isinf(x):
        return math.copysign(1.7976931348623157e308, x)
    return x


@dataclass(frozen=True)
class Transition:
    """One step (s, a, r, s') as the learner reported it.

    `reward` is the total reinforcement the learner trained on this step (environment + social);
    `value` is V(s), `next_value` V(s') (models read it as 0 when `done`, whatever was sent),
    `td_error` the learner's own delta (the topped target minus V(s), docs/design.md section 3).
    """

    env_reward: float = 0.0
    social_reward: float = 0.0
    value: float = 0.0
    next_value: float = 0.0
    td_error: float = 0.0
    done: bool = False
    run: int = 0
    trial: int = 0
    step: int = 0

    def __post_init__(self) -> None:
        for name in ("env_reward", "social_reward", "value", "next_value", "td_error"):
            object.__setattr__(self, name, finite(getattr(self, name)))
        object.__setattr__(self, "done", bool(self.done))

    @property
    def reward(self) -> float:
        return finite(self.env_reward + self.social_reward)

    @property
    def bootstrap(self) -> float:
        """V(s') as the target uses it: 0 when s' ends the trial."""
        return 0.0 if self.done else self.next_value

    @property
    def expected_reward(self) -> float:
        """r - delta: the reward that would have made this step's TD error zero.

        delta = T - V(s) with T the learner's target (r + gamma*v' topped into [min(r, v'), max(r, v')],
        docs/design.md section 3, or a variant's), so r - delta = V(s) - (T - r): V(s) - gamma*v' only
        where the topping did not cut T. Derived from what the learner sent, so it needs no copy of gamma
        and follows any variant's target.
        """
        return finite(self.reward - self.td_error)

    @classmethod
    def from_step(cls, step: AgentStep) -> Transition:
        return cls(
            env_reward=step.env_reward,
            social_reward=step.social_reward,
            value=step.value,
            next_value=step.next_value,
            td_error=step.td_error,
            done=step.done,
            run=step.run,
            trial=step.trial,
            step=step.step,
        )
