"""The rig's one configuration: a TOML file with one section per process, embedded defaults, CLI overrides.

Each section is a frozen dataclass validated when built; a bad value fails at start with a `ConfigError`
naming the key (`agent.pace_seconds`) and what is allowed. Lookup order for the file: `--config PATH`,
then `$EARL_CONFIG` (read here only), then `./earl.toml`, then `~/.config/earl/earl.toml`, then the
embedded defaults alone. Overrides are `section.key=value` strings with TOML values (`agent.setting="a"`).
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A configuration value that is missing, of the wrong type, or out of range."""


def require(condition: bool, key: str, allowed: str, value: Any) -> None:
    """Fail with a message naming `key`, the `allowed` values and what was given."""
    if not condition:
        raise ConfigError(f"config key {key}: {value!r} is not allowed; expected {allowed}")


# --- sections ---------------------------------------------------------------------------------------
# Each owner edits only its own section. Validation lives in __post_init__, keys are `section.field`.


@dataclass(frozen=True)
class RigSection:
    rig_id: str = "rig0"
    # Where processes reach the router (client mode). Local processes use loopback only.
    connect: str = "tcp/127.0.0.1:7447"
    session_dir: str = "sessions"  # per-run session directories (config snapshot, trials, checkpoints)
    log_level: str = "INFO"

    def __post_init__(self) -> None:
        require(bool(self.rig_id) and self.rig_id.replace("_", "").replace("-", "").isalnum(),
                "rig.rig_id", "letters, digits, '-' or '_'", self.rig_id)
        require("/" in self.connect, "rig.connect", "a Zenoh endpoint like tcp/127.0.0.1:7447", self.connect)
        require(self.log_level in ("DEBUG", "INFO", "WARNING", "ERROR"), "rig.log_level",
                "DEBUG, INFO, WARNING or ERROR", self.log_level)


@dataclass(frozen=True)
class RouterSection:
    listen: str = "tcp/127.0.0.1:7447"
    # Optional endpoint for analysis machines; requires usrpwd authentication (see docs/security.md).
    remote_listen: str | None = None
    credentials_file: str | None = None  # "user:password" lines for usrpwd
    readonly_users: list[str] = field(default_factory=lambda: ["analyst"])

    def __post_init__(self) -> None:
        require(self.listen.startswith("tcp/127.") or self.listen.startswith("tcp/[::1]")
                or self.listen.startswith("tcp/localhost"),
                "router.listen", "a loopback endpoint (use router.remote_listen for others)", self.listen)
        if self.remote_listen is not None:
            require(self.credentials_file is not None, "router.credentials_file",
                    "a usrpwd file whenever router.remote_listen is set", self.credentials_file)


@dataclass(frozen=True)
class AgentSection:
    setting: str = "non-social"
    maze: str = "reference"  # a name under rig/world/mazes or a path
    variant: str = "default"
    trials: int = 200
    cap: int = 5000
    seed: int = 0
    pace_seconds: float = 1.0  # one action per this many seconds in `e` during a critical window
    expression_stale_seconds: float = 0.5  # an older face reading counts as neutral
    checkpoint_every_trials: int = 1
    autostart: bool = True

    def __post_init__(self) -> None:
        require(self.trials >= 1, "agent.trials", "an integer >= 1", self.trials)
        require(self.cap >= 1, "agent.cap", "an integer >= 1", self.cap)
        require(0 <= self.pace_seconds <= 60, "agent.pace_seconds", "a number in [0, 60]", self.pace_seconds)
        require(0 < self.expression_stale_seconds <= 60, "agent.expression_stale_seconds",
                "a number in (0, 60]", self.expression_stale_seconds)
        require(self.checkpoint_every_trials >= 1, "agent.checkpoint_every_trials", "an integer >= 1",
                self.checkpoint_every_trials)


@dataclass(frozen=True)
class CameraSection:
    source: str = "synthetic"  # synthetic | webcam | file
    device: str = "0"  # webcam index or path
    file: str | None = None
    loop: bool = True
    width: int = 640
    height: int = 480
    fps: float = 30.0
    user: str = "default"
    calibration_dir: str = "~/.local/share/earl/calibration"
    preview_hz: float = 4.0

    def __post_init__(self) -> None:
        require(self.source in ("synthetic", "webcam", "file"), "camera.source",
                "synthetic, webcam or file", self.source)
        require(self.width > 0 and self.height > 0, "camera.width/height", "positive integers",
                (self.width, self.height))
        require(0 < self.fps <= 240, "camera.fps", "a number in (0, 240]", self.fps)
        require(0 < self.preview_hz <= 30, "camera.preview_hz", "a number in (0, 30]", self.preview_hz)
        if self.source == "file":
            require(self.file is not None, "camera.file", "a video path when camera.source = 'file'", self.file)


@dataclass(frozen=True)
class EmotionSection:
    model: str = "tdrl"
    as_expression: bool = True  # drives the head
    as_intrinsic_reward: bool = False
    intrinsic_reward_scale: float = 0.1
    as_meta_parameter: str = "none"  # none | beta | learning_rate
    meta_parameter_scale: float = 0.5

    def __post_init__(self) -> None:
        require(self.as_meta_parameter in ("none", "beta", "learning_rate"), "emotion.as_meta_parameter",
                "none, beta or learning_rate", self.as_meta_parameter)
        require(0 <= self.intrinsic_reward_scale <= 10, "emotion.intrinsic_reward_scale",
                "a number in [0, 10]", self.intrinsic_reward_scale)
        require(0 <= self.meta_parameter_scale <= 1, "emotion.meta_parameter_scale",
                "a number in [0, 1]", self.meta_parameter_scale)


@dataclass(frozen=True)
class HeadSection:
    port: str = "emulator"  # 'emulator' starts the firmware emulator; else a serial device path
    baudrate: int = 115200
    move_seconds: float = 0.3
    watchdog_seconds: float = 1.0

    def __post_init__(self) -> None:
        require(self.baudrate in (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600),
                "head.baudrate", "a standard baud rate (9600 ... 921600)", self.baudrate)
        require(0 < self.move_seconds <= 10, "head.move_seconds", "a number in (0, 10]", self.move_seconds)
        require(0.1 <= self.watchdog_seconds <= 10, "head.watchdog_seconds", "a number in [0.1, 10]",
                self.watchdog_seconds)


@dataclass(frozen=True)
class DashboardSection:
    reference_results: str | None = None  # a finished `earl reproduce --out DIR`, for the reference curve
    refresh_hz: float = 10.0

    def __post_init__(self) -> None:
        require(0 < self.refresh_hz <= 60, "dashboard.refresh_hz", "a number in (0, 60]", self.refresh_hz)


@dataclass(frozen=True)
class RigConfig:
    rig: RigSection = field(default_factory=RigSection)
    router: RouterSection = field(default_factory=RouterSection)
    agent: AgentSection = field(default_factory=AgentSection)
    camera: CameraSection = field(default_factory=CameraSection)
    emotion: EmotionSection = field(default_factory=EmotionSection)
    head: HeadSection = field(default_factory=HeadSection)
    dashboard: DashboardSection = field(default_factory=DashboardSection)
    source: str = "embedded defaults"  # where it was loaded from, for logs and snapshots

    def to_toml_dict(self) -> dict[str, dict[str, Any]]:
        """Plain dict of every section, suitable for a config snapshot."""
        return {f.name: dataclasses.asdict(getattr(self, f.name))
                for f in dataclasses.fields(self) if f.name != "source"}


# --- loading ----------------------------------------------------------------------------------------


def default_paths() -> list[Path]:
    return [Path("earl.toml"), Path.home() / ".config" / "earl" / "earl.toml"]


def load_config(path: str | os.PathLike | None = None, overrides: list[str] | None = None) -> RigConfig:
    """Load, merge and validate. `path=None` searches `$EARL_CONFIG` and `default_paths()`."""
    data: dict[str, Any] = {}
    source = "embedded defaults"
    if path is None:
        env = os.environ.get("EARL_CONFIG")
        candidates = [Path(env)] if env else [p for p in default_paths() if p.is_file()]
        path = candidates[0] if candidates else None
    if path is not None:
        p = Path(path).expanduser()
        if not p.is_file():
            raise ConfigError(f"config file {p} does not exist")
        try:
            data = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"config file {p} is not valid TOML: {e}") from e
        source = str(p)
    for item in overrides or []:
        _apply_override(data, item)
    return build_config(data, source=source)


def build_config(data: dict[str, Any], source: str = "dict") -> RigConfig:
    sections = {f.name: f for f in dataclasses.fields(RigConfig) if f.name != "source"}
    unknown = set(data) - set(sections)
    if unknown:
        raise ConfigError(f"unknown config section(s) {sorted(unknown)}; allowed: {sorted(sections)}")
    built = {}
    for name, f in sections.items():
        section_type = f.default_factory  # the section class
        built[name] = build_section(section_type, data.get(name, {}), name)
    return RigConfig(**built, source=source)


def build_section(section_type: type, values: dict[str, Any], name: str):
    if not isinstance(values, dict):
        raise ConfigError(f"config section [{name}] must be a table, got {values!r}")
    hints = typing.get_type_hints(section_type)
    allowed = {f.name for f in dataclasses.fields(section_type)}
    for key, value in values.items():
        if key not in allowed:
            raise ConfigError(f"unknown config key {name}.{key}; allowed keys: {sorted(allowed)}")
        _check_type(f"{name}.{key}", value, hints[key])
    try:
        return section_type(**values)
    except TypeError as e:
        raise ConfigError(f"config section [{name}]: {e}") from e


def _check_type(key: str, value: Any, hint: Any) -> None:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return
        for option in options:
            if option is type(None):
                continue
            try:
                _check_type(key, value, option)
                return
            except ConfigError:
                pass
        raise ConfigError(f"config key {key}: {value!r} has the wrong type; expected {hint}")
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key {key}: {value!r} has the wrong type; expected a list")
        return
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"config key {key}: {value!r} has the wrong type; expected a table")
        return
    if hint is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(hint, type):
        ok = isinstance(value, hint)
    else:
        ok = True
    if not ok:
        name = getattr(hint, "__name__", str(hint))
        raise ConfigError(f"config key {key}: {value!r} has the wrong type; expected {name}")


def _apply_override(data: dict[str, Any], item: str) -> None:
    key, sep, raw = item.partition("=")
    if not sep or "." not in key:
        raise ConfigError(f"override {item!r} must look like section.key=value")
    section, _, name = key.strip().partition(".")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # bare words are strings: agent.setting=a
    data.setdefault(section, {})[name] = value


def add_config_arguments(parser) -> None:
    """The `--config` and `--set` flags every process shares."""
    parser.add_argument("--config", help="TOML config file (default: search earl.toml, ~/.config/earl)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one config value (repeatable)")
