"""The emotion-model slot: what a model is (`EmotionModel`), what it returns (`Emotion`), and a base
class for models that keep named intensities and blend them into PAD (`IntensityModel`).

A model is anything with `reset()` and `step(transition) -> Emotion`; it does not have to inherit from
anything here. See docs/emotion.md for the shipped models and how to add one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from rig.config import ConfigError
from rig.emotion.dynamics import PAD, pad_from_intensities
from rig.emotion.transition import Transition
from rig.messages import EmotionState


@dataclass(frozen=True)
class Emotion:
    """The agent's emotion after one step: PAD in [-1, 1]^3 and named intensities in [0, 1]."""

    pleasure: float = 0.0
    arousal: float = 0.0
    dominance: float = 0.0
    intensities: Mapping[str, float] = field(default_factory=dict)

    @property
    def pad(self) -> PAD:
        return (self.pleasure, self.arousal, self.dominance)

    def to_message(self, model: str, *, run: int = 0, trial: int = 0, step: int = 0, time: float = 0.0) -> EmotionState:
        return EmotionState(
            model=model,
            pleasure=self.pleasure,
            arousal=self.arousal,
            dominance=self.dominance,
            intensities=dict(self.intensities),
            run=run,
            trial=trial,
            step=step,
            time=time,
        )


@runtime_checkable
class EmotionModel(Protocol):
    """The plug-in interface. `reset()` forgets everything (a new run); `step` appraises one transition."""

    def reset(self) -> None: ...

    def step(self, transition: Transition) -> Emotion: ...


def check_param(name: str, ok: bool, allowed: str, value: float) -> None:
    """Validate a model parameter; the error names the config key a researcher would edit."""
    if not ok:
        raise ConfigError(f"config key emotion.params.{name}: {value!r} is not allowed; expected {allowed}")


def check_decay(name: str, value: float) -> None:
    check_param(name, 0.0 <= value < 1.0, "a number in [0, 1): the fraction kept per step", value)


def check_positive(name: str, value: float) -> None:
    check_param(name, math.isfinite(value) and value > 0.0, "a number > 0", value)


class IntensityModel:
    """Base for models whose state is one intensity in [0, 1] per named emotion.

    Subclasses set `VECTORS` (emotion name -> its PAD centre) and update `self.intensities` in
    `step`, then return `self.emotion()`. PAD is the tanh blend of `pad_from_intensities`.
    """

    VECTORS: Mapping[str, PAD] = {}

    def __init__(self, pad_gain: float = 2.0) -> None:
        check_positive("pad_gain", pad_gain)
        self.pad_gain = float(pad_gain)
        self.intensities: dict[str, float] = {}
        self.reset()

    def reset(self) -> None:
        self.intensities = {name: 0.0 for name in self.VECTORS}

    def emotion(self) -> Emotion:
        p, a, d = pad_from_intensities(self.intensities, self.VECTORS, self.pad_gain)
        return Emotion(p, a, d, dict(self.intensities))
