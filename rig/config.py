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

import tomli_w


class ConfigError(ValueError):
    """A configuration value that is missing, of the wrong type, or out of range.

    `problems` lists every problem found (one line each); the message is them joined by newlines."""

    def __init__(self, message: str, problems: list[str] | None = None) -> None:
        super().__init__(message)
        self.problems = problems or [message]


def require(condition: bool, key: str, allowed: str, value: Any) -> None:
    """Fail with a message naming `key`, the `allowed` values and what was given."""
    if not condition:
        raise ConfigError(f"config key {key}: {value!r} is not allowed; expected {allowed}")


# --- sections ---------------------------------------------------------------------------------------
# Each owner edits only its own section. Validation lives in __post_init__, keys are `section.field`.


@dataclass(frozen=True)
class RigSection:
    rig_id: str = "rig0"  # names this rig on the bus: every key is earl/<rig_id>/...
    # Where processes reach the router (client mode). Local processes use loopback only.
    connect: str = "tcp/127.0.0.1:7447"
    session_dir: str = "sessions"  # per-run session directories (config snapshot, trials, checkpoints)
    # Below this much free space (MB) on session_dir's disk the agent holds its run (state "disk-full",
    # an error on the bus) until space is freed; checked at start and every second. 0 turns it off.
    min_free_mb: int = 200
    log_level: str = "INFO"  # DEBUG, INFO, WARNING or ERROR (stderr; journald under systemd)
    # usrpwd login of this rig's own processes; needed only when router.remote_listen is set or
    # router.require_credentials is true (then the router asks every client, local ones included, to
    # authenticate). None: no authentication.
    user: str | None = None
    credentials_file: str | None = None  # a usrpwd file ("user:password" lines) holding rig.user's password

    def __post_init__(self) -> None:
        require(bool(self.rig_id) and self.rig_id.replace("_", "").replace("-", "").isalnum(),
                "rig.rig_id", "letters, digits, '-' or '_'", self.rig_id)
        require("/" in self.connect, "rig.connect", "a Zenoh endpoint like tcp/127.0.0.1:7447", self.connect)
        require(self.min_free_mb >= 0, "rig.min_free_mb", "an integer >= 0 (MB)", self.min_free_mb)
        require(self.log_level in ("DEBUG", "INFO", "WARNING", "ERROR"), "rig.log_level",
                "DEBUG, INFO, WARNING or ERROR", self.log_level)
        if self.user is not None:
            require(self.credentials_file is not None, "rig.credentials_file",
                    "a usrpwd file with rig.user's password whenever rig.user is set", self.credentials_file)


@dataclass(frozen=True)
class RouterSection:
    listen: str = "tcp/127.0.0.1:7447"  # the loopback endpoint of the rig's own processes
    # Optional endpoint for analysis machines; requires usrpwd authentication (see docs/security.md).
    remote_listen: str | None = None
    credentials_file: str | None = None  # "user:password" lines for usrpwd
    readonly_users: list[str] = field(default_factory=lambda: ["analyst"])  # may subscribe, never put
    # Users with full access (the rig's own processes log in as one of these, see rig.user), and only
    # through router.listen (a loopback interface). Users of the credentials file in neither list can
    # connect but are denied everything.
    local_users: list[str] = field(default_factory=lambda: ["rig"])
    # Network interfaces through which local users are let in: the loopback interface ("lo0" on macOS).
    loopback_interfaces: list[str] = field(default_factory=lambda: ["lo"])
    # Ask for usrpwd credentials on the loopback endpoint even without a remote endpoint, so that other
    # OS users of the robot computer cannot command the rig (needs router.credentials_file and rig.user).
    require_credentials: bool = False
    # TLS for a `tls/` remote endpoint (docs/security.md): the router's certificate chain (PEM), with
    # router.tls_private_key. Both required when router.remote_listen starts with tls/.
    tls_certificate: str | None = None
    tls_private_key: str | None = None  # the private key of router.tls_certificate (PEM; keep it 0600)
    # mTLS: a CA certificate (PEM); when set, remote clients must present a certificate it signed.
    tls_client_ca: str | None = None
    # With mTLS, the certificate common names read-only users may connect with; empty: any the CA signed.
    readonly_common_names: list[str] = field(default_factory=list)
    # Per-session cap on the high-rate streams (agent/step, face/expression, emotion/state, head/state,
    # camera/preview) sent to remote clients, in messages per second per key; 0: no cap.
    remote_max_rate_hz: float = 20.0

    def __post_init__(self) -> None:
        require(self.listen.startswith("tcp/127.") or self.listen.startswith("tcp/[::1]")
                or self.listen.startswith("tcp/localhost"),
                "router.listen", "a loopback endpoint (use router.remote_listen for others)", self.listen)
        if self.remote_listen is not None:
            require(self.remote_listen.startswith(("tcp/", "tls/")), "router.remote_listen",
                    "a Zenoh endpoint like tls/0.0.0.0:7448 or tcp/0.0.0.0:7448", self.remote_listen)
            require(self.credentials_file is not None, "router.credentials_file",
                    "a usrpwd file whenever router.remote_listen is set", self.credentials_file)
        if self.require_credentials:
            require(self.credentials_file is not None, "router.credentials_file",
                    "a usrpwd file whenever router.require_credentials is true", self.credentials_file)
        tls = self.remote_listen is not None and self.remote_listen.startswith("tls/")
        for key in ("tls_certificate", "tls_private_key"):
            if tls:
                require(getattr(self, key) is not None, f"router.{key}",
                        "a PEM file whenever router.remote_listen is a tls/ endpoint", getattr(self, key))
        for key in ("tls_certificate", "tls_private_key", "tls_client_ca"):
            if getattr(self, key) is not None:
                require(tls, f"router.{key}", "unset unless router.remote_listen is a tls/ endpoint",
                        getattr(self, key))
        if self.readonly_common_names:
            require(self.tls_client_ca is not None, "router.readonly_common_names",
                    "empty unless router.tls_client_ca is set (common names come from client certificates)",
                    self.readonly_common_names)
        require(bool(self.loopback_interfaces) and all(isinstance(i, str) and i for i in self.loopback_interfaces),
                "router.loopback_interfaces", "a non-empty list of interface names such as [\"lo\"]",
                self.loopback_interfaces)
        require(0 <= self.remote_max_rate_hz <= 10_000, "router.remote_max_rate_hz", "a number in [0, 10000]",
                self.remote_max_rate_hz)
        both = set(self.readonly_users) & set(self.local_users)
        require(not both, "router.readonly_users", "names that are not also in router.local_users", sorted(both))
        for user in [*self.readonly_users, *self.local_users]:
            require(isinstance(user, str) and bool(user) and ":" not in user, "router.readonly_users/local_users",
                    "non-empty user names without ':'", user)


@dataclass(frozen=True)
class AgentSection:
    setting: str = "non-social"  # the setting of the run started at launch (agent.settings_file names them)
    maze: str = "reference"  # a name under rig/world/mazes or a path
    variant: str = "default"  # learner variant (rig.agent.variants; docs/learner.md)
    trials: int = 200  # trials in a run
    cap: int = 5000  # steps after which a trial is ended and recorded as capped
    seed: int = 0  # base seed: run k of a setting in session_dir gets seed * 1000003 + k, as in earl reproduce
    pace_seconds: float = 1.0  # one action per this many seconds in `e` during a critical window
    expression_stale_seconds: float = 0.5  # an older face reading counts as neutral
    checkpoint_every_trials: int = 1  # checkpoint after every N-th finished trial (and always on SIGTERM)
    autostart: bool = True  # start (or resume) a run at launch; False: wait for cmd/experiment start
    settings_file: str | None = None  # a settings TOML of your own; None: rig/settings.toml
    device: str = "cpu"  # torch device of the learner
    status_every_seconds: float = 1.0  # agent/status is also published on every state change

    def __post_init__(self) -> None:
        require(self.device == "cpu" or self.device.startswith("cuda"), "agent.device", "cpu or cuda[:N]",
                self.device)
        require(0 < self.status_every_seconds <= 60, "agent.status_every_seconds", "a number in (0, 60]",
                self.status_every_seconds)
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
    # What finds the face: "stickers" (9 blue stickers) or "landmarks" (no markers: dlib's 68 facial
    # landmarks, the nine sticker positions read off them; docs/recognition.md).
    tracker: str = "stickers"
    landmark_detect_every: int = 10  # landmarks tracker: run the face detector every N frames, track in between
    device: str = "0"  # webcam index or path
    file: str | None = None
    loop: bool = True
    # Video file pace: "file" (the file's own frame rate), "fps" (camera.fps), "every_frame" (as fast as
    # recognition goes, no frame dropped: a recorded session processed deterministically).
    file_pace: str = "file"
    width: int = 640
    height: int = 480
    fps: float = 30.0
    user: str = "default"
    calibration_dir: str = "~/.local/share/earl/calibration"
    preview_hz: float = 4.0
    # Recognition (docs/recognition.md). Weights follow rig.recognition.face_geometry.POINT_NAMES.
    point_weights: list[float] = field(default_factory=lambda: [0.0, 1.0, 1.0, 1.0, 1.0, 1.5, 1.5, 1.0, 1.0])
    temperature: float = 0.03  # softmax temperature over prototype distances (normalised units)
    sticker_hue: int = 110  # OpenCV hue 0..179 the tracker looks for (blue)
    hue_tolerance: int = 15
    min_saturation: int = 100
    min_value: int = 60
    min_blob_area: int = 6  # pixels at camera.width x camera.height
    max_blob_area: int = 2500
    calibration_frames: int = 10  # frames averaged into each prototype
    # A capture is refused (never saved) when fewer than calibration_min_tracked of its frames were fully
    # tracked, its frames spread more than calibration_max_spread around their mean, its two halves differ
    # by more than calibration_max_drift (it straddles two expressions), or two prototypes lie closer
    # than calibration_min_separation (brow spans; rig/recognition/capture_quality.py).
    calibration_min_tracked: float = 0.5
    calibration_max_spread: float = 0.06
    calibration_max_drift: float = 0.05
    calibration_min_separation: float = 0.04
    # Synthetic face: "observer" follows agent/step through the scripted observer (end-to-end mode),
    # "script" plays camera.synthetic_script ("expression:seconds,..." looped; blends as happy=0.5+fear=0.5).
    synthetic_driver: str = "observer"
    synthetic_script: str = "neutral:3,happy:3,fear:3"
    synthetic_hue: int = 110  # the rendered stickers' hue (differs from sticker_hue to test a mismatch)
    synthetic_noise: float = 0.5  # 0 clean .. 1 the accuracy benchmark's noise, blur and lighting range
    synthetic_motion: float = 0.5  # 0 still head .. 1 the accuracy benchmark's head-motion range
    synthetic_face: int = 0  # 0 = the average face (the built-in prototypes); N > 0 = simulated user N's face
    retry_max_seconds: float = 10.0  # longest wait between attempts to reopen a lost source

    def __post_init__(self) -> None:
        require(self.source in ("synthetic", "webcam", "file"), "camera.source",
                "synthetic, webcam or file", self.source)
        require(self.tracker in ("stickers", "landmarks"), "camera.tracker", "stickers or landmarks", self.tracker)
        require(1 <= self.landmark_detect_every <= 300, "camera.landmark_detect_every", "an integer in [1, 300]",
                self.landmark_detect_every)
        require(self.file_pace in ("file", "fps", "every_frame"), "camera.file_pace", "file, fps or every_frame",
                self.file_pace)
        require(0 <= self.calibration_min_tracked <= 1, "camera.calibration_min_tracked", "a fraction in [0, 1]",
                self.calibration_min_tracked)
        for key in ("calibration_max_spread", "calibration_max_drift", "calibration_min_separation"):
            require(0 < getattr(self, key) <= 1, f"camera.{key}", "a number in (0, 1] (brow spans)",
                    getattr(self, key))
        require(len(self.point_weights) == 9 and all(isinstance(w, (int, float)) and w >= 0
                                                      for w in self.point_weights)
                and sum(self.point_weights) > 0, "camera.point_weights",
                "9 numbers >= 0 (nose, 4 brows, mouth corners, upper and lower lip) with a positive sum",
                self.point_weights)
        require(0 < self.temperature <= 10, "camera.temperature", "a number in (0, 10]", self.temperature)
        for key in ("sticker_hue", "synthetic_hue"):
            require(0 <= getattr(self, key) <= 179, f"camera.{key}", "an OpenCV hue in [0, 179]",
                    getattr(self, key))
        require(1 <= self.hue_tolerance <= 60, "camera.hue_tolerance", "an integer in [1, 60]", self.hue_tolerance)
        for key in ("min_saturation", "min_value"):
            require(0 <= getattr(self, key) <= 255, f"camera.{key}", "an integer in [0, 255]", getattr(self, key))
        require(1 <= self.min_blob_area < self.max_blob_area, "camera.min_blob_area/max_blob_area",
                "1 <= min_blob_area < max_blob_area", (self.min_blob_area, self.max_blob_area))
        require(1 <= self.calibration_frames <= 300, "camera.calibration_frames", "an integer in [1, 300]",
                self.calibration_frames)
        require(self.synthetic_driver in ("observer", "script"), "camera.synthetic_driver",
                "observer or script", self.synthetic_driver)
        for key in ("synthetic_noise", "synthetic_motion"):
            require(0 <= getattr(self, key) <= 2, f"camera.{key}", "a number in [0, 2]", getattr(self, key))
        require(self.synthetic_face >= 0, "camera.synthetic_face", "an integer >= 0", self.synthetic_face)
        require(0.1 <= self.retry_max_seconds <= 300, "camera.retry_max_seconds", "a number in [0.1, 300]",
                self.retry_max_seconds)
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
    # The chosen model's parameters, e.g. {decay = 0.8}; names and ranges are checked by the model
    # when the emotion process starts (rig.emotion.create_model), since each model has its own.
    params: dict[str, float] = field(default_factory=dict)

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
    reply_timeout_seconds: float = 0.1  # per try; a request is tried `tries` times
    tries: int = 3
    reconnect_seconds: float = 1.0  # between attempts to open a missing or vanished port
    state_hz: float = 5.0  # head/state publications (each reads the head, which feeds its watchdog)
    command_hz: float = 20.0  # at most this many pose commands a second; the newest emotion wins

    def __post_init__(self) -> None:
        require(bool(self.port), "head.port", "'emulator' or a serial device path", self.port)
        require(0.005 <= self.reply_timeout_seconds <= 5, "head.reply_timeout_seconds", "a number in [0.005, 5]",
                self.reply_timeout_seconds)
        require(1 <= self.tries <= 20, "head.tries", "an integer in [1, 20]", self.tries)
        require(0.05 <= self.reconnect_seconds <= 60, "head.reconnect_seconds", "a number in [0.05, 60]",
                self.reconnect_seconds)
        require(0.5 <= self.state_hz <= 50, "head.state_hz", "a number in [0.5, 50]", self.state_hz)
        require(1 <= self.command_hz <= 100, "head.command_hz", "a number in [1, 100]", self.command_hz)
        require(self.baudrate in (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600),
                "head.baudrate", "a standard baud rate (9600 ... 921600)", self.baudrate)
        require(0 < self.move_seconds <= 10, "head.move_seconds", "a number in (0, 10]", self.move_seconds)
        require(0.1 <= self.watchdog_seconds <= 10, "head.watchdog_seconds", "a number in [0.1, 10]",
                self.watchdog_seconds)
        # Each head/state read is a keep-alive: at least two per watchdog period, or a single lost
        # frame makes the firmware go neutral while the host is fine.
        require(self.state_hz * self.watchdog_seconds >= 2, "head.state_hz",
                "at least 2/head.watchdog_seconds", self.state_hz)


@dataclass(frozen=True)
class RecorderSection:
    # A chunk is closed, written and fsync'd at least this often: a `kill -9` loses at most this much.
    chunk_seconds: float = 1.0
    compression: str = "zstd"  # zstd, lz4 or none (per chunk)
    preview_hz: float = 1.0  # camera/preview frames recorded per second at most; 0 records none
    preroll_messages: int = 20000  # kept in memory while no session is known, written into the next one
    foxglove: bool = False  # also serve the bus live to the Foxglove app (WebSocket on loopback)
    foxglove_port: int = 8765  # the bridge's loopback port (ws://127.0.0.1:PORT)
    foxglove_pose_hz: float = 30.0  # agent pose updates sent to the bridge's 3D scene per second at most

    def __post_init__(self) -> None:
        require(0.05 <= self.chunk_seconds <= 60, "recorder.chunk_seconds", "a number in [0.05, 60]",
                self.chunk_seconds)
        require(self.compression in ("zstd", "lz4", "none"), "recorder.compression", "zstd, lz4 or none",
                self.compression)
        require(0 <= self.preview_hz <= 30, "recorder.preview_hz", "a number in [0, 30]", self.preview_hz)
        require(0 <= self.preroll_messages <= 1_000_000, "recorder.preroll_messages",
                "an integer in [0, 1000000]", self.preroll_messages)
        require(1 <= self.foxglove_port <= 65535, "recorder.foxglove_port", "a TCP port in [1, 65535]",
                self.foxglove_port)
        require(0 < self.foxglove_pose_hz <= 1000, "recorder.foxglove_pose_hz", "a number in (0, 1000]",
                self.foxglove_pose_hz)


@dataclass(frozen=True)
class DashboardSection:
    reference_results: str | None = None  # a finished `earl reproduce --out DIR`, for the reference curve
    refresh_hz: float = 10.0
    stale_seconds: float = 3.0  # a panel whose last message is older is greyed
    expected_processes: tuple[str, ...] = ("agent", "camera", "emotion", "head")  # listed even if absent
    credentials_file: str | None = None  # "user:password" (first line) for a usrpwd router

    def __post_init__(self) -> None:
        require(0 < self.refresh_hz <= 60, "dashboard.refresh_hz", "a number in (0, 60]", self.refresh_hz)
        require(0 < self.stale_seconds <= 3600, "dashboard.stale_seconds", "a number in (0, 3600]",
                self.stale_seconds)
        require(all(isinstance(p, str) and p for p in self.expected_processes),
                "dashboard.expected_processes", "a list of process names", self.expected_processes)
        object.__setattr__(self, "expected_processes", tuple(self.expected_processes))  # TOML gives a list


@dataclass(frozen=True)
class RigConfig:
    rig: RigSection = field(default_factory=RigSection)
    router: RouterSection = field(default_factory=RouterSection)
    agent: AgentSection = field(default_factory=AgentSection)
    camera: CameraSection = field(default_factory=CameraSection)
    emotion: EmotionSection = field(default_factory=EmotionSection)
    head: HeadSection = field(default_factory=HeadSection)
    recorder: RecorderSection = field(default_factory=RecorderSection)
    dashboard: DashboardSection = field(default_factory=DashboardSection)
    source: str = "embedded defaults"  # where it was loaded from, for logs and snapshots

    def to_toml_dict(self) -> dict[str, dict[str, Any]]:
        """Plain dict of every section, suitable for a config snapshot."""
        return {f.name: dataclasses.asdict(getattr(self, f.name))
                for f in dataclasses.fields(self) if f.name != "source"}

    def to_toml(self) -> str:
        """The config snapshot as TOML (tomli-w). A key that is None has no TOML form and is left out,
        which reads back as the same None."""
        return tomli_w.dumps({section: {k: v for k, v in table.items() if v is not None}
                              for section, table in self.to_toml_dict().items()})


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


def load_config_problems(path: str | os.PathLike | None = None,
                         overrides: list[str] | None = None) -> tuple[RigConfig | None, list[str]]:
    """Every problem of the config, and a config to check further with (a section with a problem is
    replaced by its defaults there; None if the file itself cannot be read): `earl check`."""
    try:
        return load_config(path, overrides), []
    except ConfigError as e:
        problems = list(e.problems)
    try:  # again, keeping only the sections that build
        data = {}
        for item in overrides or []:
            _apply_override(data, item)
        base = load_config(path)
        merged = {**base.to_toml_dict()}
        for name, values in data.items():
            try:
                section_type = {f.name: f.default_factory for f in dataclasses.fields(RigConfig)}[name]
                build_section(section_type, {**merged.get(name, {}), **values}, name)
                merged[name] = {**merged.get(name, {}), **values}
            except (ConfigError, ValueError, KeyError):
                pass
        return build_config(merged, source=base.source), problems
    except (ConfigError, ValueError):
        return None, problems


def build_config(data: dict[str, Any], source: str = "dict") -> RigConfig:
    sections = {f.name: f for f in dataclasses.fields(RigConfig) if f.name != "source"}
    unknown = set(data) - set(sections)
    if unknown:
        raise ConfigError(f"unknown config section(s) {sorted(unknown)}; allowed: {sorted(sections)}")
    built, problems = {}, []
    for name, f in sections.items():
        section_type = f.default_factory  # the section class
        try:
            built[name] = build_section(section_type, data.get(name, {}), name)
        except ConfigError as e:
            problems += e.problems  # every section is checked, so one run shows every problem
    if problems:
        raise ConfigError("\n".join(problems), problems)
    return RigConfig(**built, source=source)


def build_section(section_type: type, values: dict[str, Any], name: str):
    if not isinstance(values, dict):
        raise ConfigError(f"config section [{name}] must be a table, got {values!r}")
    hints = typing.get_type_hints(section_type)
    allowed = {f.name for f in dataclasses.fields(section_type)}
    problems = []
    for key, value in values.items():
        try:
            if key not in allowed:
                raise ConfigError(f"unknown config key {name}.{key}; allowed keys: {sorted(allowed)}")
            _check_type(f"{name}.{key}", value, hints[key])
        except ConfigError as e:
            problems.append(str(e))
    if problems:
        raise ConfigError("\n".join(problems), problems)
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
    parser.add_argument("--config", metavar="FILE",
                        help="TOML config file (default: $EARL_CONFIG, else ./earl.toml, else "
                             "~/.config/earl/earl.toml, else the embedded defaults)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one config value (repeatable)")
