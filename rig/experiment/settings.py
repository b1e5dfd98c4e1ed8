"""Experimental settings as data: `settings.toml` beside this file (or a researcher's own file)."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from rig.config import ConfigError

DEFAULT_FILE = Path(__file__).with_name("settings.toml")


@dataclass(frozen=True)
class Setting:
    name: str
    magnitude: float = 0.0
    window: tuple[int, int] | None = None  # first and last trial (from 1, inclusive) of the critical window
    learns_social_model: bool = False

    @property
    def social(self) -> bool:
        return self.window is not None and self.magnitude != 0.0

    def in_window(self, trial: int) -> bool:
        """Whether `trial` (numbered from 1) lies inside the critical window."""
        return self.window is not None and self.window[0] <= trial <= self.window[1]

    def after_window(self, trial: int) -> bool:
        return self.window is not None and trial > self.window[1]


def load_settings(path: str | Path | None = None) -> dict[str, Setting]:
    p = Path(path) if path is not None else DEFAULT_FILE
    try:
        table = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"settings file {p}: {e}") from e
    settings = {}
    for name, values in table.items():
        unknown = set(values) - {"magnitude", "window", "learns_social_model"}
        if unknown:
            raise ConfigError(f"settings file {p}: setting {name!r} has unknown keys {sorted(unknown)}; "
                              "allowed: magnitude, window, learns_social_model")
        window = values.get("window")
        if window is not None:
            if not (isinstance(window, list) and len(window) == 2 and all(isinstance(t, int) for t in window)
                    and 1 <= window[0] <= window[1]):
                raise ConfigError(f"settings file {p}: {name}.window must be [first, last] trials, "
                                  f"1 <= first <= last; got {window!r}")
            window = (window[0], window[1])
        magnitude = values.get("magnitude", 0.0)
        if not isinstance(magnitude, (int, float)) or magnitude < 0:
            raise ConfigError(f"settings file {p}: {name}.magnitude must be a number >= 0; got {magnitude!r}")
        settings[name] = Setting(name, float(magnitude), window, bool(values.get("learns_social_model", False)))
    return settings


def get_setting(name: str, path: str | Path | None = None) -> Setting:
    settings = load_settings(path)
    if name not in settings:
        raise ConfigError(f"unknown setting {name!r}; allowed: {', '.join(settings)}")
    return settings[name]
