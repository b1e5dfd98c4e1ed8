"""Named learner variants: each departure from docs/design.md section 3 is one switch, off in "paper".

`Variant` is what every engine reads: the reference learner (`rig.agent.reference`), the torch engine
(`rig.agent.batched`) and the CPU engine and live agent (`rig.agent.cpu_engine`, `rig.agent.live`); `VARIANTS` names the combinations that were measured (docs/learner.md gives
each switch's evidence and the command that produced it). `get_variant(name)` looks one up.

Switches (docs/learner.md has the measurements behind each):
- `compensation`: the forward-propagation compensation step of the paper (train X on (s', X_old(s'))
  after training it on (s, target)). Successive percepts are nearly identical (a step is 3 units, a cell
  20), so this second step undoes most of each update.
- `preference_clip`: when > 0, each preference P_a = Q_a + N_a is clipped into [-c, c] before the
  Boltzmann choice, so a stale preference gap cannot make the policy deterministic for ever.
- `value_lr_scale`: multiplies the learning rate of V (the net whose targets everything else bootstraps on).
- `untrained_decay`: when > 0, the nets that a step does not train (N_a for the action taken, Q_b for the
  others) are trained toward 0 on s with this fraction of the learning rate, so stale preferences fade.
- `beta_gain`: multiplies the Boltzmann beta schedule (3 -> 6). The preferences are differences of
  values between neighbouring steps, so their gaps are small next to beta's scale.
- `actor_critic`: Q_a is trained toward Q_a(s) + delta and each N_b (b != a) toward N_b(s) - delta,
  delta = T - V(s), instead of toward T and -T: preferences accumulate the TD error.
- `value_trace`: when > 0, V learns by TD(lambda) with this lambda (accumulating eligibility trace, reset
  at each trial start) instead of one-step TD, so the reward at the food reaches the states of the whole
  approach within one trial. Needs compensation off.
- `centre_inputs`: the nets see 2 * percept - 1 (in [-1, 1]) instead of the percept in [0, 1].
- `preference_trace`: when > 0, the preference nets (Q_a, N_b) learn toward the lambda-return with this
  lambda instead of the one-step T: each keeps an accumulating trace of its gradients (added on the steps
  it is trained toward T or -T, reset at each trial start), and besides its one-step update every step
  moves it along that trace by +-V's TD error (the lambda-return minus T of a past step is the
  (gamma lambda)-discounted sum of the later TD errors of V). Needs compensation off, no actor_critic.
- `preference_trace_scale`: multiplies the learning rate of that trace part (the one-step part keeps the
  schedule's rate).
- `beta_end`: where the beta schedule heads (3 -> beta_end linearly, one step short of it at the last
  trial, `core.beta_at`; the paper's 6), so the policy can grow greedier late without changing the early
  trials much (unlike `beta_gain`).
- `lr_end`: where the learning-rate schedule heads (0.1 -> lr_end linearly, one step short of it at the
  last trial, `core.learning_rate_at`; the paper's 0.001), so late learning can still repair what an
  excursion did.

"default" is the best measured combination (compensation off, preferences clipped, TD(lambda) for V at a
reduced V learning rate); it does not reach the issue's learning target, it comes closest.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from rig.agent import core
from rig.config import ConfigError


@dataclass(frozen=True)
class Variant:
    name: str = "paper"
    compensation: bool = True
    preference_clip: float = 0.0
    value_lr_scale: float = 1.0
    untrained_decay: float = 0.0
    beta_gain: float = 1.0
    actor_critic: bool = False
    value_trace: float = 0.0
    centre_inputs: bool = False
    preference_trace: float = 0.0
    preference_trace_scale: float = 1.0
    beta_end: float = core.BETA_END
    lr_end: float = core.LR_END

    def __post_init__(self) -> None:
        if self.preference_clip < 0:
            raise ConfigError(
                f"variant {self.name}: preference_clip must be >= 0 (0 = off), got {self.preference_clip}"
            )
        if self.value_lr_scale <= 0:
            raise ConfigError(f"variant {self.name}: value_lr_scale must be > 0, got {self.value_lr_scale}")
        if not 0 <= self.value_trace < 1:
            raise ConfigError(f"variant {self.name}: value_trace (lambda) must be in [0, 1), got {self.value_trace}")
        if self.value_trace > 0 and self.compensation:
            raise ConfigError(f"variant {self.name}: value_trace needs compensation = False")
        if not 0 <= self.preference_trace < 1:
            raise ConfigError(
                f"variant {self.name}: preference_trace (lambda) must be in [0, 1), got {self.preference_trace}"
            )
        if self.preference_trace > 0 and (self.compensation or self.actor_critic):
            raise ConfigError(
                f"variant {self.name}: preference_trace needs compensation = False and actor_critic = False"
            )
        if self.preference_trace_scale <= 0:
            raise ConfigError(
                f"variant {self.name}: preference_trace_scale must be > 0, got {self.preference_trace_scale}"
            )
        if self.beta_gain <= 0:
            raise ConfigError(f"variant {self.name}: beta_gain must be > 0, got {self.beta_gain}")
        if self.beta_end <= 0:
            raise ConfigError(f"variant {self.name}: beta_end must be > 0, got {self.beta_end}")
        if not 0 < self.lr_end <= 1:
            raise ConfigError(f"variant {self.name}: lr_end must be in (0, 1], got {self.lr_end}")
        if not 0 <= self.untrained_decay <= 1:
            raise ConfigError(f"variant {self.name}: untrained_decay must be in [0, 1], got {self.untrained_decay}")

    def with_changes(self, **changes) -> Variant:
        return dataclasses.replace(self, **changes)

    def switches(self) -> dict[str, bool | float]:
        """Every switch by name (not the name: "default" is an alias whose switches can change), for the
        summaries and session files that name a variant."""
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "name"}


def stored_variant(d: dict) -> dict:
    """A stored `dataclasses.asdict(variant)` with the switches added since at their defaults (a checkpoint
    from before a switch existed ran without it)."""
    return dataclasses.asdict(Variant(**d))


PAPER = Variant("paper")
_NO_COMPENSATION = PAPER.with_changes(name="no-compensation", compensation=False)
_CLIPPED = _NO_COMPENSATION.with_changes(name="no-compensation+clip", preference_clip=0.5)
_TRACED = _CLIPPED.with_changes(name="no-compensation+clip+trace", value_trace=0.95, value_lr_scale=0.1)
VARIANTS: dict[str, Variant] = {v.name: v for v in (PAPER, _NO_COMPENSATION, _CLIPPED, _TRACED)}
# The best measured (docs/learner.md): it does not reach the learning target (mean <= 150 steps in
# trials 181-200), it gets closest; the tail search of issue 15 confirmed no better one.
VARIANTS["default"] = _TRACED.with_changes(name="default")


def get_variant(name: str | Variant) -> Variant:
    """The variant called `name` (a `Variant` passes through); `ConfigError` naming the allowed names."""
    if isinstance(name, Variant):
        return name
    if name not in VARIANTS:
        raise ConfigError(f"unknown learner variant {name!r}; allowed: {', '.join(VARIANTS)}")
    return VARIANTS[name]
