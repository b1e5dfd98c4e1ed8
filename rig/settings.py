"""Experimental settings as data: `settings.toml` beside this file (or a researcher's own file), and their
critical windows, worked out here only. Below the agent and the experiment (both import it; it imports
neither); the agent process is this file's one reader on a rig, and tells the others (`agent/status`, and
`paced` on every `agent/step`).

A setting says how much social signal there is (magnitude, window) and which channel carries it; the
channels' equations are in `rig.agent.reference` and docs/experiments.md:

- `feedback`: how r_human = m * human (only in `e`, only inside the window) enters learning.
  "reward" (the paper's): added to r before the topped target.
  "policy": added to the taken action's Q target only (Q_a <- T + r_human), not to r and not to V.
  "credit": the policy channel with TAMER-style credit assignment for late feedback: a reading at a paced
  step is shared equally by it and the `credit_window` - 1 paced steps before it (each taken action's Q
  moves by r_human / W), so a reaction that lands a step late still reaches the move it judged.
- `learns_social_model`: train R_social(s') toward r_human during the window.
- `model_use`: how R_social is used after the window (only with a model).
  "reward" (the paper's): r = r_env + R_social(s') before topping.
  "shaping": potential-based, after topping: T <- T + gamma * Phi(s') - Phi(s), Phi = R_social, Phi = 0 at
  the food.
  "bias": action bias from a one-step look-ahead: logits_a += beta * bias_gain * R_social(s'_a).
  "none": the model is trained but not used.
- `model_training`: which window steps train R_social: "window" (the paper's: every step of the window)
  or "social-cell" (only the steps whose s' lies in `e`, where r_human can be non-zero).
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from rig.config import ConfigError

DEFAULT_FILE = Path(__file__).with_name("settings.toml")
FEEDBACK = ("reward", "policy", "credit")
CREDIT_WINDOW = (1, 8)  # paced steps a reading is credited to (feedback "credit"), inclusive bounds
MODEL_USE = ("reward", "shaping", "bias", "none")
MODEL_TRAINING = ("window", "social-cell")
KEYS = (
    "magnitude",
    "window",
    "learns_social_model",
    "feedback",
    "model_use",
    "bias_gain",
    "model_training",
    "credit_window",
)


@dataclass(frozen=True)
class Setting:
    name: str
    magnitude: float = 0.0
    window: tuple[int, int] | None = None  # first and last trial (from 1, inclusive) of the critical window
    learns_social_model: bool = False
    feedback: str = "reward"
    model_use: str = "reward"
    bias_gain: float = 0.25
    model_training: str = "window"
    credit_window: int = 2  # feedback "credit" only: paced steps each reading is credited to

    def __post_init__(self) -> None:
        for key, allowed in (("feedback", FEEDBACK), ("model_use", MODEL_USE), ("model_training", MODEL_TRAINING)):
            if getattr(self, key) not in allowed:
                raise ConfigError(
                    f"setting {self.name!r}: {key} must be one of {', '.join(allowed)}; got {getattr(self, key)!r}"
                )
        _check_credit_window(f"setting {self.name!r}", self.credit_window)

    @property
    def social(self) -> bool:
        return self.window is not None and self.magnitude != 0.0

    def in_window(self, trial: int) -> bool:
        """Whether `trial` (numbered from 1) lies inside the critical window."""
        return self.window is not None and self.window[0] <= trial <= self.window[1]

    @property
    def paced_window(self) -> tuple[int, int] | None:
        """The window as the human sees it: the trials whose steps in `e` wait for a reaction (None for a
        setting without social reward, whatever its `window`)."""
        return self.window if self.social else None

    def paced(self, trial: int) -> bool:
        """Whether a step of `trial` in the social cell waits for the human: the reaction counts."""
        return self.social and self.in_window(trial)

    def after_window(self, trial: int) -> bool:
        return self.window is not None and trial > self.window[1]

    def uses_model(self, use: str, trial: int) -> bool:
        """Whether R_social is used as `use` ("reward", "shaping", "bias") in `trial`."""
        return self.learns_social_model and self.model_use == use and self.after_window(trial)

    def as_dict(self) -> dict:
        d = {
            "name": self.name,
            "magnitude": self.magnitude,
            "window": list(self.window) if self.window else None,
            "learns_social_model": self.learns_social_model,
            "feedback": self.feedback,
            "model_use": self.model_use,
            "bias_gain": self.bias_gain,
            "model_training": self.model_training,
        }
        if self.feedback == "credit":  # only where it acts: every other setting's dict stays as it was
            d["credit_window"] = self.credit_window
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Setting:
        """The inverse of `as_dict`: keys added later default to the paper's behaviour, and keys this
        version does not know (from a newer agent's `agent/status`) are left out."""
        known = {f.name for f in dataclasses.fields(cls)}
        d = {k: v for k, v in d.items() if k in known}
        d["window"] = tuple(d["window"]) if d.get("window") else None
        return cls(**d)


def _check_credit_window(where: str, value) -> None:
    low, high = CREDIT_WINDOW
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ConfigError(
            f"{where}: credit_window must be an integer from {low} to {high} (paced steps); got {value!r}"
        )


SETTING_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,39}$")


def load_settings(path: str | Path | None = None) -> dict[str, Setting]:
    p = Path(path) if path is not None else DEFAULT_FILE
    try:
        table = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"settings file {p}: {e}") from e
    except UnicodeDecodeError as e:
        raise ConfigError(f"settings file {p} is not a TOML text file (not UTF-8 at byte {e.start})") from e
    settings = {}
    for name, values in table.items():
        if not SETTING_NAME.match(name):  # it becomes part of session directory names
            raise ConfigError(
                f"settings file {p}: setting name {name[:60]!r} is not allowed; expected letters, "
                "digits, '-', '_', '.' or '+', starting with a letter or digit, at most 40"
            )
        if not isinstance(values, dict):
            raise ConfigError(f"settings file {p}: {name} must be a table ([{name}]), not {type(values).__name__}")
        unknown = set(values) - set(KEYS)
        if unknown:
            raise ConfigError(
                f"settings file {p}: setting {name!r} has unknown keys {sorted(unknown)}; allowed: {', '.join(KEYS)}"
            )
        window = values.get("window")
        if window is not None:
            if not (
                isinstance(window, list)
                and len(window) == 2
                and all(isinstance(t, int) for t in window)
                and 1 <= window[0] <= window[1]
            ):
                raise ConfigError(
                    f"settings file {p}: {name}.window must be [first, last] trials, 1 <= first <= last; got {window!r}"
                )
            window = (window[0], window[1])
        magnitude = values.get("magnitude", 0.0)
        if not isinstance(magnitude, (int, float)) or magnitude < 0:
            raise ConfigError(f"settings file {p}: {name}.magnitude must be a number >= 0; got {magnitude!r}")
        gain = values.get("bias_gain", 0.25)
        if not isinstance(gain, (int, float)) or gain < 0:
            raise ConfigError(f"settings file {p}: {name}.bias_gain must be a number >= 0; got {gain!r}")
        choices = {}
        for key, allowed, default in (
            ("feedback", FEEDBACK, "reward"),
            ("model_use", MODEL_USE, "reward"),
            ("model_training", MODEL_TRAINING, "window"),
        ):
            value = values.get(key, default)
            if value not in allowed:
                raise ConfigError(f"settings file {p}: {name}.{key} must be one of {', '.join(allowed)}; got {value!r}")
            choices[key] = value
        credit_window = values.get("credit_window", 2)
        _check_credit_window(f"settings file {p}: {name}", credit_window)
        settings[name] = Setting(
            name,
            float(magnitude),
            window,
            bool(values.get("learns_social_model", False)),
            bias_gain=float(gain),
            credit_window=credit_window,
            **choices,
        )
    return settings


def get_setting(name: str, path: str | Path | None = None) -> Setting:
    settings = load_settings(path)
    if name not in settings:
        raise ConfigError(f"unknown setting {name!r}; allowed: {', '.join(settings)}")
    return settings[name]
