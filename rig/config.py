"""The rig's one configuration: a TOML file with one section per process, embedded defaults, CLI overrides.

Each section is a frozen msgspec Struct: types, ranges (`Annotated[..., Meta(ge=, le=)]`) and unknown keys
are checked by msgspec when the config is built, the few checks across keys in `__post_init__`. A bad
value fails at start with a `ConfigError` naming the key (`agent.pace_seconds`), what is allowed, and where
the value came from. Lookup order for the file: `--config PATH`, then `$EARL_CONFIG` (read here only), then
`./earl.toml`, then `~/.config/earl/earl.toml`, then the embedded defaults alone. Overrides are
`section.key=value` strings with TOML values (`agent.setting="a"`).
"""

from __future__ import annotations

import os
import tomllib
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import tomli_w
from msgspec import Meta, field


class ConfigError(ValueError):
    """A configuration value that is missing, of the wrong type, or out of range.

    `problems` lists every problem found (one line each); the message is them joined by newlines."""

    def __init__(self, message: str, problems: list[str] | None = None) -> None:
        super().__init__(message)
        self.problems = problems or [message]


def require(condition: bool, key: str, allowed: str, value: Any) -> None:
    """Fail with a message naming `key`, the `allowed` values and what was given (checks across keys)."""
    if not condition:
        raise ConfigError(f"config key {key}: {value!r} is not allowed; expected {allowed}")


def endpoint_port(endpoint: str) -> int | None:
    """The port of a tcp/udp/tls/quic endpoint (None for other kinds); -1 when it has none or a bad one."""
    protocol, _, address = endpoint.partition("/")
    if protocol not in ("tcp", "udp", "tls", "quic"):
        return None
    _, colon, port = address.rpartition(":")
    return int(port) if colon and port.isdigit() and 1 <= int(port) <= 65535 else -1


def require_port(key: str, endpoint: str | None) -> None:
    if endpoint is not None:
        require(
            endpoint_port(endpoint) != -1, key, "an endpoint with a port in 1..65535, like tcp/127.0.0.1:7447", endpoint
        )


# Constrained types shared by several keys. msgspec checks them when a config is built from TOML (not when
# a section is constructed in code); `allowed()` turns each into the words of an error message.
Fraction = Annotated[float, Meta(ge=0, le=1)]
Seconds60 = Annotated[float, Meta(gt=0, le=60)]
Hue = Annotated[int, Meta(ge=0, le=179)]
Byte = Annotated[int, Meta(ge=0, le=255)]
Spread = Annotated[float, Meta(gt=0, le=1, description="a number in (0, 1] (brow spans)")]
Names = Annotated[list[Annotated[str, Meta(pattern=r"^[^:]+$")]], Meta(description="a list of user names without ':'")]
Endpoint = Annotated[str, Meta(pattern="/", description="a Zenoh endpoint like tcp/127.0.0.1:7447")]


class Section(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A config section: frozen, and an unknown key is an error rather than silently ignored."""


# --- sections ---------------------------------------------------------------------------------------
# Each owner edits only its own section. Keys are `section.field`.


class RigSection(Section):
    # names this rig on the bus: every key is earl/<rig_id>/...
    rig_id: Annotated[str, Meta(pattern=r"^[A-Za-z0-9_-]+$", description="letters, digits, '-' or '_'")] = "rig0"
    # Where processes reach the router (client mode). Local processes use loopback only.
    connect: Endpoint = "tcp/127.0.0.1:7447"
    session_dir: str = "sessions"  # per-run session directories (config snapshot, trials, checkpoints)
    # Below this much free space (MB) on session_dir's disk the agent and the recorder hold (state
    # "disk-full", an error on the bus) until space is freed; checked at start and every second. 0: hold
    # only on a failed write (ENOSPC); a hold ends with at least 1 MB free.
    min_free_mb: Annotated[int, Meta(ge=0)] = 200
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"  # stderr; journald under systemd
    # usrpwd login of this rig's own processes; needed only when router.remote_listen is set or
    # router.require_credentials is true (then the router asks every client, local ones included, to
    # authenticate). None: no authentication.
    user: str | None = None
    credentials_file: str | None = None  # a usrpwd file ("user:password" lines) holding rig.user's password
    # false (a study participant who did not consent to keeping their face video): camera/preview is never
    # recorded nor fed to the Foxglove bridge, and the router sends it to no remote link (docs/study.md)
    keep_face_video: bool = True

    def __post_init__(self) -> None:
        require_port("rig.connect", self.connect)
        if self.user is not None:
            require(
                self.credentials_file is not None,
                "rig.credentials_file",
                "a usrpwd file with rig.user's password whenever rig.user is set",
                self.credentials_file,
            )


class RouterSection(Section):
    # the loopback endpoint of the rig's own processes
    listen: Annotated[
        str,
        Meta(
            pattern=r"^tcp/(127\.|\[::1\]|localhost)",
            description="a loopback endpoint (use router.remote_listen for others)",
        ),
    ] = "tcp/127.0.0.1:7447"
    # Optional endpoint for analysis machines; requires usrpwd authentication (see docs/security.md).
    remote_listen: (
        Annotated[
            str, Meta(pattern=r"^(tcp|tls)/", description="a Zenoh endpoint like tls/0.0.0.0:7448 or tcp/0.0.0.0:7448")
        ]
        | None
    ) = None
    credentials_file: str | None = None  # "user:password" lines for usrpwd
    readonly_users: Names = field(default_factory=lambda: ["analyst"])  # may subscribe, never put
    # Users with full access (the rig's own processes log in as one of these, see rig.user), and only
    # through router.listen (a loopback interface). Users of the credentials file in neither list can
    # connect but are denied everything.
    local_users: Names = field(default_factory=lambda: ["rig"])
    # Network interfaces through which local users are let in: the loopback interface ("lo0" on macOS).
    loopback_interfaces: Annotated[
        list[Annotated[str, Meta(min_length=1)]],
        Meta(min_length=1, description='a non-empty list of interface names such as ["lo"]'),
    ] = field(default_factory=lambda: ["lo"])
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
    remote_max_rate_hz: Annotated[float, Meta(ge=0, le=10_000)] = 20.0

    def __post_init__(self) -> None:
        require_port("router.listen", self.listen)
        require_port("router.remote_listen", self.remote_listen)
        if self.remote_listen is not None:
            require(
                self.credentials_file is not None,
                "router.credentials_file",
                "a usrpwd file whenever router.remote_listen is set",
                self.credentials_file,
            )
        if self.require_credentials:
            require(
                self.credentials_file is not None,
                "router.credentials_file",
                "a usrpwd file whenever router.require_credentials is true",
                self.credentials_file,
            )
        tls = self.remote_listen is not None and self.remote_listen.startswith("tls/")
        for key in ("tls_certificate", "tls_private_key"):
            if tls:
                require(
                    getattr(self, key) is not None,
                    f"router.{key}",
                    "a PEM file whenever router.remote_listen is a tls/ endpoint",
                    getattr(self, key),
                )
        for key in ("tls_certificate", "tls_private_key", "tls_client_ca"):
            if getattr(self, key) is not None:
                require(
                    tls, f"router.{key}", "unset unless router.remote_listen is a tls/ endpoint", getattr(self, key)
                )
        if self.readonly_common_names:
            require(
                self.tls_client_ca is not None,
                "router.readonly_common_names",
                "empty unless router.tls_client_ca is set (common names come from client certificates)",
                self.readonly_common_names,
            )
        both = set(self.readonly_users) & set(self.local_users)
        require(not both, "router.readonly_users", "names that are not also in router.local_users", sorted(both))


class AgentSection(Section):
    setting: str = "non-social"  # the setting of the run started at launch (agent.settings_file names them)
    maze: str = "reference"  # a name under rig/world/mazes or a path
    variant: str = "default"  # learner variant (rig.agent.variants; docs/learner.md)
    trials: Annotated[int, Meta(ge=1)] = 200  # trials in a run
    cap: Annotated[int, Meta(ge=1)] = 5000  # steps after which a trial is ended and recorded as capped
    seed: int = 0  # base seed: run k of a setting in session_dir gets seed * 1000003 + k, as in earl reproduce
    # one action per this many seconds in `e` during a critical window
    pace_seconds: Annotated[float, Meta(ge=0, le=60)] = 1.0
    # How a paced step gets its reaction (docs/design.md, the causal live loop). "realtime": wait
    # pace_seconds, then use the newest reading whose frame was captured at least min_reaction_seconds
    # after the move was published, waiting up to reading_grace_seconds more for one. "frame_per_move"
    # (simulated participants): the camera renders one frame for each paced move and the agent waits for
    # the reading of exactly that frame; no wall-clock pacing, so a live run is reproducible.
    pacing: Literal["realtime", "frame_per_move"] = "realtime"
    expression_stale_seconds: Seconds60 = 0.5  # an older face reading counts as neutral (stale)
    # a person's shortest reaction: a frame captured sooner after the move cannot judge it (0: any frame
    # captured after the move counts; a human study may want 0.2-0.3)
    min_reaction_seconds: Annotated[float, Meta(ge=0, le=10)] = 0.0
    # realtime: after the pace, wait at most this long for a frame captured after the move
    reading_grace_seconds: Annotated[float, Meta(ge=0, le=10)] = 0.5
    # frame_per_move: give up on a move's frame after this long (outcome no_fresh_reading, logged)
    frame_timeout_seconds: Annotated[float, Meta(gt=0, le=300)] = 10.0
    # warn on log/agent when more than this share of a trial's paced steps had no usable reading
    reaction_warn_share: Annotated[float, Meta(ge=0, le=1)] = 0.2
    # checkpoint after every N-th finished trial (and always on SIGTERM)
    checkpoint_every_trials: Annotated[int, Meta(ge=1)] = 1
    autostart: bool = True  # start (or resume) a run at launch; False: wait for cmd/experiment start
    settings_file: str | None = None  # a settings TOML of your own; None: rig/settings.toml
    # torch device of the learner
    device: Annotated[str, Meta(pattern=r"^(cpu|cuda.*)$", description="cpu or cuda[:N]")] = "cpu"
    status_every_seconds: Seconds60 = 1.0  # agent/status is also published on every state change
    # agent/step messages kept in the publisher's cache, from which the recorder refills what it missed
    # (a restart, a burst); sized for a recorder restart at full step rate (docs/recording.md)
    step_cache: Annotated[int, Meta(ge=0, le=1_000_000)] = 20000


class CameraSection(Section):
    # "head": a camera filming the robot head's measured pose (head/state, rig/recognition/head_render.py): the child of
    # the teaching loop (docs/teaching.md) looking at its parent
    source: Literal["synthetic", "webcam", "file", "head"] = "synthetic"
    # What finds the face: "stickers" (9 blue stickers) or "landmarks" (no markers: dlib's 68 facial
    # landmarks, the nine sticker positions read off them; docs/recognition.md).
    tracker: Literal["stickers", "landmarks"] = "stickers"
    # landmarks tracker: run the face detector every N frames, track in between
    landmark_detect_every: Annotated[int, Meta(ge=1, le=300)] = 10
    device: str = "0"  # webcam index or path
    file: str | None = None  # the video of camera.source = "file"
    loop: bool = True
    # Video file pace: "file" (the file's own frame rate), "fps" (camera.fps), "every_frame" (as fast as
    # recognition goes, no frame dropped: a recorded session processed deterministically).
    file_pace: Literal["file", "fps", "every_frame"] = "file"
    width: Annotated[int, Meta(gt=0)] = 640
    height: Annotated[int, Meta(gt=0)] = 480
    fps: Annotated[float, Meta(gt=0, le=240)] = 30.0
    user: str = "default"
    calibration_dir: str = "~/.local/share/earl/calibration"
    preview_hz: Annotated[float, Meta(gt=0, le=30)] = 4.0
    # Recognition (docs/recognition.md). Weights follow rig.recognition.face_geometry.POINT_NAMES: nose, 4
    # brows, mouth corners, upper and lower lip (the nose is every constellation's origin: its weight never
    # matters). The sum must be positive.
    point_weights: Annotated[list[Annotated[float, Meta(ge=0)]], Meta(min_length=9, max_length=9)] = field(
        default_factory=lambda: [0.0, 1.0, 1.0, 1.0, 1.0, 1.5, 1.5, 1.0, 1.0]
    )
    # softmax temperature over prototype distances (normalised units)
    temperature: Annotated[float, Meta(gt=0, le=10)] = 0.03
    sticker_hue: Hue = 110  # OpenCV hue 0..179 the tracker looks for (blue)
    hue_tolerance: Annotated[int, Meta(ge=1, le=60)] = 15
    min_saturation: Byte = 100
    min_value: Byte = 60
    min_blob_area: Annotated[int, Meta(ge=1)] = 6  # pixels at camera.width x camera.height; smaller specks are noise
    # pixels; larger blue regions are not stickers (a shirt, a mug)
    max_blob_area: Annotated[int, Meta(ge=2)] = 2500
    calibration_frames: Annotated[int, Meta(ge=1, le=300)] = 10  # frames averaged into each prototype
    # A capture is refused (never saved) when fewer than calibration_min_tracked of its frames were fully
    # tracked, its frames spread more than calibration_max_spread around their mean, its two halves differ
    # by more than calibration_max_drift (it straddles two expressions), or two prototypes lie closer
    # than calibration_min_separation (brow spans; rig/recognition/capture_quality.py).
    calibration_min_tracked: Fraction = 0.5
    calibration_max_spread: Spread = 0.06
    calibration_max_drift: Spread = 0.05
    calibration_min_separation: Spread = 0.04
    # Synthetic face: "observer" follows agent/step through the scripted observer (end-to-end mode),
    # "script" plays camera.synthetic_script ("expression:seconds,..." looped; blends as happy=0.5+fear=0.5).
    synthetic_driver: Literal["observer", "script"] = "observer"
    synthetic_script: str = "neutral:3,happy:3,fear:3"
    synthetic_hue: Hue = 110  # the rendered stickers' hue (differs from sticker_hue to test a mismatch)
    # 0 clean .. 1 the accuracy benchmark's noise, blur and lighting range
    synthetic_noise: Annotated[float, Meta(ge=0, le=2)] = 0.5
    # 0 still head .. 1 the accuracy benchmark's head-motion range
    synthetic_motion: Annotated[float, Meta(ge=0, le=2)] = 0.5
    # 0 = the average face (the built-in prototypes); N > 0 = simulated user N's face
    synthetic_face: Annotated[int, Meta(ge=0)] = 0
    # "stickers": the rendered face with 9 blue stickers; "photo": a real photograph warped to the expression
    # (for camera.tracker = "landmarks"; needs scikit-image, in the [test] extra; docs/recognition.md)
    synthetic_look: Literal["stickers", "photo"] = "stickers"
    # Synthetic observer face: "" = the ideal scripted observer itself; else a virtual participant
    # population (ideal, typical, tired, inattentive, or a population file; rig/participants): run k is
    # watched by participant k drawn with agent.seed, reacting at agent.pace_seconds per paced step, as in
    # `earl reproduce --population`
    participant_population: str = ""
    # longest wait between attempts to reopen a lost source
    retry_max_seconds: Annotated[float, Meta(ge=0.1, le=300)] = 10.0

    def __post_init__(self) -> None:
        require(
            sum(self.point_weights) > 0,
            "camera.point_weights",
            "9 numbers >= 0 (nose, 4 brows, mouth corners, upper and lower lip) with a positive sum",
            self.point_weights,
        )
        require(
            self.min_blob_area < self.max_blob_area,
            "camera.min_blob_area/max_blob_area",
            "1 <= min_blob_area < max_blob_area",
            (self.min_blob_area, self.max_blob_area),
        )
        if self.source == "file":
            require(self.file is not None, "camera.file", "a video path when camera.source = 'file'", self.file)


class EmotionSection(Section):
    model: str = "tdrl"
    as_expression: bool = True  # drives the head
    as_intrinsic_reward: bool = False
    intrinsic_reward_scale: Annotated[float, Meta(ge=0, le=10)] = 0.1
    as_meta_parameter: Literal["none", "beta", "learning_rate"] = "none"
    meta_parameter_scale: Fraction = 0.5
    # The chosen model's parameters, e.g. {decay = 0.8}; names and ranges are checked by the model
    # when the emotion process starts (rig.emotion.create_model), since each model has its own.
    params: dict[str, float] = field(default_factory=dict)


class HeadSection(Section):
    # 'emulator' starts the firmware emulator; else a serial device path
    port: Annotated[str, Meta(min_length=1, description="'emulator' or a serial device path")] = "emulator"
    baudrate: Literal[9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600] = 115200
    move_seconds: Annotated[float, Meta(gt=0, le=10)] = 0.3
    watchdog_seconds: Annotated[float, Meta(ge=0.1, le=10)] = 1.0
    # per try; a request is tried `tries` times
    reply_timeout_seconds: Annotated[float, Meta(ge=0.005, le=5)] = 0.1
    tries: Annotated[int, Meta(ge=1, le=20)] = 3
    # between attempts to open a missing or vanished port
    reconnect_seconds: Annotated[float, Meta(ge=0.05, le=60)] = 1.0
    # head/state publications (each reads the head, which feeds its watchdog)
    state_hz: Annotated[float, Meta(ge=0.5, le=50)] = 5.0
    # at most this many pose commands a second; the newest emotion wins
    command_hz: Annotated[float, Meta(ge=1, le=100)] = 20.0

    def __post_init__(self) -> None:
        # Each head/state read is a keep-alive: at least two per watchdog period, or a single lost
        # frame makes the firmware go neutral while the host is fine.
        require(
            self.state_hz * self.watchdog_seconds >= 2,
            "head.state_hz",
            "at least 2/head.watchdog_seconds",
            self.state_hz,
        )


class RecorderSection(Section):
    # A chunk is closed, written and fsync'd at least this often: a `kill -9` loses at most this much.
    chunk_seconds: Annotated[float, Meta(ge=0.05, le=60)] = 1.0
    compression: Literal["zstd", "lz4", "none"] = "zstd"  # per chunk
    # camera/preview frames recorded per second at most; 0 records none
    preview_hz: Annotated[float, Meta(ge=0, le=30)] = 1.0
    # kept in memory while no session is known, written into the next one
    preroll_messages: Annotated[int, Meta(ge=0, le=1_000_000)] = 20000
    # received messages waiting for the writer; what does not fit is counted and marked as a recorder/gap
    queue_messages: Annotated[int, Meta(ge=1000, le=10_000_000)] = 200_000
    foxglove: bool = False  # also serve the bus live to the Foxglove app (WebSocket on loopback)
    foxglove_port: Annotated[int, Meta(ge=1, le=65535)] = 8765  # the bridge's loopback port (ws://127.0.0.1:PORT)
    # agent pose updates sent to the bridge's 3D scene per second at most
    foxglove_pose_hz: Annotated[float, Meta(gt=0, le=1000)] = 30.0


class TeacherSection(Section):
    # The parent of the teaching loop (docs/teaching.md): a finished run's checkpoint on agent.maze (a
    # session directory, its checkpoint.bin, or a LiveRun file). "" = no teacher: `earl up` runs the
    # child's own emotion process instead.
    checkpoint: str = ""
    # How the parent's emotion reaches the child: "face" (emotion/state -> head -> camera.source = "head"
    # -> the child's recogniser) or "wire" (the valence it means, as a reading on face/expression: no head,
    # no camera). Its TDRL model takes emotion.params.
    channel: Literal["face", "wire"] = "face"


class DashboardSection(Section):
    reference_results: str | None = None  # a finished `earl reproduce --out DIR`, for the reference curve
    refresh_hz: Annotated[float, Meta(gt=0, le=60)] = 10.0
    stale_seconds: Annotated[float, Meta(gt=0, le=3600)] = 3.0  # a panel whose last message is older is greyed
    # listed even if absent
    expected_processes: tuple[Annotated[str, Meta(min_length=1)], ...] = ("agent", "camera", "emotion", "head")
    credentials_file: str | None = None  # default for `earl dashboard --credentials` (docs/security.md)
    # set by `earl study run` (docs/study.md): the participant, condition and plan line; a break reminder
    # from this Unix time on (0: none)
    study_line: str = ""
    study_break_at: Annotated[float, Meta(ge=0)] = 0.0


class RigConfig(msgspec.Struct, frozen=True, kw_only=True):
    rig: RigSection = field(default_factory=RigSection)
    router: RouterSection = field(default_factory=RouterSection)
    agent: AgentSection = field(default_factory=AgentSection)
    camera: CameraSection = field(default_factory=CameraSection)
    emotion: EmotionSection = field(default_factory=EmotionSection)
    head: HeadSection = field(default_factory=HeadSection)
    recorder: RecorderSection = field(default_factory=RecorderSection)
    teacher: TeacherSection = field(default_factory=TeacherSection)
    dashboard: DashboardSection = field(default_factory=DashboardSection)
    source: str = "embedded defaults"  # where it was loaded from, for logs and snapshots

    def to_toml_dict(self) -> dict[str, dict[str, Any]]:
        """Plain dict of every section, suitable for a config snapshot."""
        return {name: msgspec.to_builtins(getattr(self, name)) for name in SECTIONS}

    def to_toml(self) -> str:
        """The config snapshot as TOML (tomli-w). A key that is None has no TOML form and is left out,
        which reads back as the same None."""
        return tomli_w.dumps(
            {
                section: {k: v for k, v in table.items() if v is not None}
                for section, table in self.to_toml_dict().items()
            }
        )


SECTIONS: dict[str, type[Section]] = {f.name: f.type for f in msgspec.structs.fields(RigConfig) if f.name != "source"}
# The embedded defaults: library classes (the sticker tracker, the recognizer, ...) take theirs from here,
# so that each default has one definition.
DEFAULTS = RigConfig()


# --- what is allowed, in words ----------------------------------------------------------------------


def allowed(hint: Any) -> str:
    """A type of this module in words, e.g. `Annotated[float, Meta(gt=0, le=60)]` -> "a number in (0, 60]":
    the "expected ..." of an error message, and the type column of docs/config.md."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is Annotated:
        meta = next((m for m in args[1:] if isinstance(m, Meta)), Meta())
        return meta.description or _bounded(allowed(args[0]), meta)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(allowed(a) for a in args if a is not type(None)) + (
            " or unset" if type(None) in args else ""
        )
    if origin is Literal:
        words = [str(a) for a in args]
        return ", ".join(words[:-1]) + " or " + words[-1]
    if origin in (list, tuple):
        return f"a list of {_plural(allowed(args[0]))}"
    if origin is dict:
        return f"a table of {_plural(allowed(args[1]))}"
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false"}.get(hint, str(hint))


def _plural(words: str) -> str:
    for one, many in (("an integer", "integers"), ("a number", "numbers"), ("a string", "strings")):
        if words.startswith(one):
            return many + words[len(one) :]
    return words


def _bounded(base: str, meta: Meta) -> str:
    low = ("[", meta.ge) if meta.ge is not None else ("(", meta.gt) if meta.gt is not None else None
    high = (meta.le, "]") if meta.le is not None else (meta.lt, ")") if meta.lt is not None else None
    if low and high:
        return f"{base} in {low[0]}{low[1]}, {high[0]}{high[1]}"
    if low or high:
        sign, bound = ({"[": ">=", "(": ">"}[low[0]], low[1]) if low else ({"]": "<=", ")": "<"}[high[1]], high[0])
        return f"{base} {sign} {bound}"
    if meta.min_length is not None and meta.min_length == meta.max_length:
        return f"{base}, exactly {meta.min_length}"
    return f"{base}, not empty" if meta.min_length == 1 else base


# --- building ---------------------------------------------------------------------------------------


def build_config(data: dict[str, Any], source: str = "dict") -> RigConfig:
    """Validate `data` (section -> table); ConfigError listing every problem of every section."""
    config, problems = _build(data, source, frozenset())
    if problems:
        raise ConfigError("\n".join(problems), problems)
    return config


def _build(data: dict[str, Any], source: str, overridden: frozenset[str]) -> tuple[RigConfig, list[str]]:
    """The config, with every bad key left at its default (every bad section at its defaults), and the problems."""
    problems = []
    unknown, set_sections = sorted(set(data) - set(SECTIONS)), {k.split(".")[0] for k in overridden}
    if unknown:
        problems.append(
            f"unknown config section(s) {unknown}; allowed: {sorted(SECTIONS)}"
            + _where(source, bool(set(unknown) & set_sections), bool(set(unknown) - set_sections))
        )
    built = {}
    for name, kind in SECTIONS.items():
        built[name], more = _build_section(name, kind, data.get(name, {}), source, overridden)
        problems += more
    return RigConfig(**built, source=source), problems


def _build_section(
    name: str, kind: type[Section], values: Any, source: str, overridden: frozenset[str]
) -> tuple[Section, list[str]]:
    """msgspec stops at the first bad key: report it, drop it and try again, so one run names every one."""
    if not isinstance(values, dict):
        return kind(), [f"config section [{name}] must be a table, got {values!r}" + _where(source, False)]
    values = dict(values)
    problems: list[str] = []
    while True:
        try:
            return msgspec.convert(values, kind), problems
        except msgspec.ValidationError as e:  # ConfigError from __post_init__ arrives as one too
            text, _, path = str(e).partition(" - at `$.")
            key = path.split("`")[0].split("[")[0].split(".")[0] or None
            if text.startswith("Object contains unknown field `"):
                key = text.split("`")[1]
                problem = f"unknown config key {name}.{key}; allowed keys: {sorted(kind.__struct_fields__)}"
            elif key is not None:
                hint = typing.get_type_hints(kind, include_extras=True)[key]
                problem = f"config key {name}.{key}: {values[key]!r} is not allowed; expected {allowed(hint)}"
            else:
                problem = text  # a check across keys (__post_init__) names its own key
            from_set = (
                f"{name}.{key}" in overridden if key is not None else any(k.startswith(f"{name}.") for k in overridden)
            )  # a check across keys: any of them
            problems.append(problem + _where(source, from_set, from_file=key is None or not from_set))
            if key not in values:
                return kind(), problems
            del values[key]


def _where(source: str, from_set: bool, from_file: bool = True) -> str:
    """Where a bad value came from: the config file, --set, or both for a check across keys."""
    places = [source] if from_file and source not in ("dict", "embedded defaults") else []
    places += ["--set"] if from_set else []
    return f" (from {' and '.join(places)})" if places else ""


# --- loading ----------------------------------------------------------------------------------------


def default_paths() -> list[Path]:
    return [Path("earl.toml"), Path.home() / ".config" / "earl" / "earl.toml"]


def load_config(path: str | os.PathLike | None = None, overrides: list[str] | None = None) -> RigConfig:
    """Load, merge and validate. `path=None` searches `$EARL_CONFIG` and `default_paths()`."""
    config, problems = _load(path, overrides)
    if problems:
        raise ConfigError("\n".join(problems), problems)
    return config


def load_config_problems(
    path: str | os.PathLike | None = None, overrides: list[str] | None = None
) -> tuple[RigConfig | None, list[str]]:
    """Every problem of the config, and a config to check further with (each bad key at its default; None
    if the file itself cannot be read): `earl check`."""
    try:
        return _load(path, overrides)
    except ConfigError as e:
        return None, list(e.problems)


def _load(path: str | os.PathLike | None, overrides: list[str] | None) -> tuple[RigConfig, list[str]]:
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
        except UnicodeDecodeError as e:
            raise ConfigError(f"config file {p} is not a TOML text file (not UTF-8 at byte {e.start})") from e
        except OSError as e:
            raise ConfigError(f"config file {p} cannot be read: {e.strerror}") from e
        source = str(p)
    overridden = frozenset(_apply_override(data, item) for item in overrides or [])
    return _build(data, source, overridden)


def _apply_override(data: dict[str, Any], item: str) -> str:
    """Set one `section.key=value` in `data`; returns `section.key`."""
    key, sep, raw = item.partition("=")
    if not sep or "." not in key:
        raise ConfigError(f"override {item!r} must look like section.key=value")
    section, _, name = key.strip().partition(".")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # bare words are strings: agent.setting=a
    table = data.setdefault(section, {})
    if not isinstance(table, dict):
        raise ConfigError(f"override {item!r}: config section [{section}] is not a table")
    table[name] = value
    return f"{section}.{name}"


def add_config_arguments(parser) -> None:
    """The `--config` and `--set` flags every process shares."""
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="TOML config file (default: $EARL_CONFIG, else ./earl.toml, else "
        "~/.config/earl/earl.toml, else the embedded defaults)",
    )
    parser.add_argument(
        "--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override one config value (repeatable)"
    )
