"""Bus message schemas: the single source of truth for every JSON payload on `earl/<rig_id>/...`.

Each payload is a msgspec Struct encoded as a JSON object with a `schema` field naming its version
(`"<name>/<major>"`). Remote scripts need only a JSON parser: field names here are the wire names.
`KEYS` maps each key expression suffix (after `earl/<rig_id>/`) to its struct; images
(`camera/preview`) are raw JPEG bytes and have no struct.

Decoding is strict about types: a payload that does not match its schema raises `MessageError`,
which the bus logs and drops (it never reaches a handler). Before the full decode a payload is refused
when it is over MAX_PAYLOAD_BYTES, nested deeper than MAX_DEPTH, or names another schema or another
major version than its key's (`cmd.experiment/2` is not `cmd.experiment/1`).
"""

from __future__ import annotations

import functools
import re
import time
from typing import Annotated, Any, Literal

import msgspec

EXPRESSIONS = ("neutral", "happy", "fear")
HUMAN_VALUE = {"neutral": 0, "happy": 1, "fear": -1}  # the learner's human input for each expression
MAX_PAYLOAD_BYTES = 64 * 1024  # the largest message of the rig is a few kB (a log line with a traceback)
MAX_DEPTH = 16  # the deepest message nests 3 levels (points: a list of pairs)
Expression = Literal["neutral", "happy", "fear"]
Count = Annotated[int, msgspec.Meta(ge=0)]


class MessageError(ValueError):
    """A payload that is not valid JSON or does not match its key's schema."""


def now() -> float:
    """Wall-clock timestamp (Unix seconds) used for every `*_time` field."""
    return time.time()


class Message(msgspec.Struct, kw_only=True, forbid_unknown_fields=False):
    """Base of every bus message. `schema` is set by each subclass's default."""


# --- face/* (camera process) ---------------------------------------------------------------------


class FaceExpression(Message, kw_only=True):
    schema: str = "face.expression/1"
    frame: Annotated[
        int,
        msgspec.Meta(
            description=(
                "Which camera frame this is: counts the frames the source delivered since the camera process "
                "started (1 = the first; a looping video file keeps counting; frames skipped as stale leave gaps); "
                "-1 when no frame came (the source is lost or ended) and face_found is false."
            )
        ),
    ]
    capture_time: Annotated[
        float,
        msgspec.Meta(
            description=(
                "Wall clock (Unix seconds, the camera computer's clock): the moment the frame's pixels show. A webcam "
                "frame: when it was grabbed; a video file's frame: when it was read; the synthetic face: when its "
                "expression was chosen and rendered (one stamp for both); a lost source: when that was reported. "
                "latency_ms is publication minus this. The agent applies a reading to a paced move only when this is "
                "after the move was published (docs/design.md, the causal live loop)."
            )
        ),
    ]
    latency_ms: float
    face_found: bool
    intensities: dict[str, float]  # keys: neutral, happy, fear; values sum to 1
    dominant: Expression
    confidence: float = 1.0  # fraction of the 9 stickers tracked
    points: list[tuple[float, float]] = []  # tracked stickers, nose-relative, scale-normalised
    point_names: list[str] = []  # which sticker each of `points` is (partial tracking leaves some out)
    missing: list[str] = []  # points not tracked in this frame while the face is (a covered sticker)
    user: str | None = None
    source: str = "synthetic"
    # agent.pacing = "frame_per_move": the paced move (session, trial, step) this frame was rendered for; the
    # agent waits for exactly this reading. None for every other frame.
    move: tuple[str, int, int] | None = None


class FaceCalibration(Message, kw_only=True):
    schema: str = "face.calibration/1"
    user: str | None
    file: str | None
    stored: list[Expression] = []  # prototypes available for this user
    active: bool = False  # a calibration wizard is running
    prompt: str | None = None  # what the user should do now
    expression: Expression | None = None  # the expression being captured
    progress: float = 0.0  # 0..1 of the current capture
    error: str | None = None


# --- agent/* --------------------------------------------------------------------------------------


class AgentStep(Message, kw_only=True):
    schema: str = "agent.step/1"
    session: str
    setting: str
    run: int
    trial: int  # from 1
    step: int  # from 1 within the trial
    x: float
    y: float
    heading: int  # 0..15, h=0 east, counter-clockwise
    cell: tuple[int, int]  # (i, j) = (column, row)
    action: int  # 0..4: forward, left, right, left+forward, right+forward
    env_reward: float
    social_reward: float
    social_source: Literal["none", "face", "manual", "scripted"] = "none"
    value: float  # V(s)
    next_value: float  # V(s')
    td_error: float
    preferences: list[float]  # P_a(s) for the 5 actions
    in_social_cell: bool
    paced: bool
    done: bool = False
    time: float = 0.0
    # A paced step is sent twice: first right after the action (provisional=true: the pose, V(s) and the
    # preferences are final, but social_reward, next_value and td_error are 0 because the human has not
    # reacted yet), so that the observer sees the move at once; then, after the reaction was read and the
    # learner trained, complete (provisional=false). Consumers of transitions skip provisional steps.
    provisional: bool = False


PACED_OUTCOMES = ("face", "manual", "no_face", "stale", "before_move", "no_fresh_reading", "no_reading")
"""What a paced step's reaction was (`AgentReaction.outcome`); only face and manual carry the human's
judgement, every other one is a neutral the learner got for want of a usable reading."""
REACTION_COUNT_FIELDS = tuple(f"n_{outcome}" for outcome in PACED_OUTCOMES)
"""Per-trial counts of each paced outcome: fields of `AgentTrial` and columns of a session's trials.csv."""


class TrialRecord(msgspec.Struct, kw_only=True, frozen=True):
    """One finished trial of one run, as every engine produces it: a row of `earl reproduce`'s trials.csv,
    and the core of `AgentTrial`. `trial` is numbered from 1. `social_reward` is the total social reward
    added to the learning reward (r_human in the window; R_social(s') after it in setting c);
    `social_events` counts the steps where a non-zero r_human was applied."""

    setting: str  # the setting's name (rig/settings.toml or agent.settings_file)
    run: int  # the run's index among runs of this setting (live: per session directory)
    trial: int  # numbered from 1
    steps: int  # steps the agent took to reach the food (the cap when capped)
    capped: bool  # the trial hit agent.cap before the food was reached
    env_reward: float  # the trial's total reward from the maze
    social_reward: float  # the trial's total social reward added to learning
    social_events: int  # steps at which a non-zero r_human was applied


class AgentTrial(TrialRecord, Message, kw_only=True, frozen=True):
    """A finished trial of a live run: the fields every engine records for a trial, and the session it
    belongs to. The session directory's trials.jsonl and trials.csv hold the same fields without `schema`."""

    schema: str = "agent.trial/1"
    session: str
    manual_events: int = 0  # of the social_events, those from the experimenter's feedback keys
    time: float = 0.0
    # How the trial's paced steps were judged (AgentReaction.outcome), one count per PACED_OUTCOMES entry:
    # their sum is the trial's paced steps; everything but n_face and n_manual was a neutral for want of a
    # usable reading.
    n_face: Count = 0
    n_manual: Count = 0
    n_no_face: Count = 0
    n_stale: Count = 0
    n_before_move: Count = 0
    n_no_fresh_reading: Count = 0
    n_no_reading: Count = 0

    @classmethod
    def of(
        cls,
        record: TrialRecord,
        *,
        session: str,
        manual_events: int = 0,
        time: float = 0.0,
        reactions: dict[str, int] | None = None,
    ) -> AgentTrial:
        counts = {f"n_{outcome}": n for outcome, n in (reactions or {}).items()}
        return cls(session=session, manual_events=manual_events, time=time, **counts, **msgspec.structs.asdict(record))

    def reactions(self) -> dict[str, int]:
        """{outcome: count} over PACED_OUTCOMES."""
        return {outcome: getattr(self, f"n_{outcome}") for outcome in PACED_OUTCOMES}

    def row(self) -> dict[str, Any]:
        """The session file's row (TRIAL_ROW_FIELDS); `AgentTrial(**row)` reads one back."""
        return {name: getattr(self, name) for name in TRIAL_ROW_FIELDS}


TRIAL_ROW_FIELDS_BEFORE_COUNTS = ("session", *TrialRecord.__struct_fields__, "manual_events", "time")
TRIAL_ROW_FIELDS = (*TRIAL_ROW_FIELDS_BEFORE_COUNTS, *REACTION_COUNT_FIELDS)
"""The columns of a session's trials.csv (and keys of its trials.jsonl lines), in file order. A session
written before the reaction counts keeps TRIAL_ROW_FIELDS_BEFORE_COUNTS (its rows lack the counts)."""


class AgentStatus(Message, kw_only=True):
    schema: str = "agent.status/1"
    session: str
    setting: str
    run: int
    trial: int
    # disk-full: held because rig.min_free_mb is not free; it goes on by itself once space is freed
    state: Literal["idle", "running", "paused", "stopped", "finished", "disk-full"]
    paced: bool
    variant: str = "default"
    trials_total: int = 200
    maze: str = "reference"
    time: float = 0.0
    # The running setting's definition and every setting the agent can start, each as the fields of
    # `rig.settings.Setting` (name, magnitude, window, ...): the dashboard draws from these,
    # not from a settings file of its own, so a rig with its own `agent.settings_file` is shown as it runs.
    definition: dict[str, Any] = {}
    settings: dict[str, dict[str, Any]] = {}
    next_setting: str = ""  # what `start` would begin now (the `cmd/experiment setting` choice)
    # True when `earl replay` publishes a recording: a past session shown as if live, never a live run
    replay: bool = False


ReactionOutcome = Literal[
    "face", "manual", "no_face", "stale", "before_move", "no_fresh_reading", "no_reading", "outside_window", "not_paced"
]


class AgentReaction(Message, kw_only=True):
    """For every step the agent takes in the social cell `e`: the human reaction it used and what came of
    it. Paced steps read the reaction (outcome face / manual, or why it counted as neutral: no_face, the
    reading's frame shows no face; stale, its frame shows the world after the move but is older than
    agent.expression_stale_seconds at the read; before_move, readings kept coming but every frame was
    captured before the move was published, so none could judge it; no_fresh_reading, no reading at all
    arrived after the move; no_reading, the agent never heard from a camera); steps in `e` that are not
    paced say why (outside_window: a social setting outside its critical window; not_paced: a non-social
    setting). Sent just before the complete `agent/step` of the same (session, trial, step)."""

    schema: str = "agent.reaction/1"
    session: str
    run: int
    trial: int
    step: int
    paced: bool
    outcome: ReactionOutcome
    human: float  # the reaction given to the learner: -1 fear, 0 neutral / none, +1 happy
    social_reward: float  # the social part of the learning reward that resulted
    face: FaceExpression | None = None  # the newest face reading at the read (also when rejected)
    face_age_s: float | None = None  # read time - face.capture_time
    face_latency_s: float | None = None  # when `face` reached the agent - face.capture_time (the camera path)
    manual: Expression | None = None  # the manual feedback key, when that was used
    move_time: float = 0.0  # when the move was published (the provisional agent/step's time)
    time: float = 0.0  # when the reaction was read


# --- emotion/*, head/* ----------------------------------------------------------------------------


class EmotionState(Message, kw_only=True):
    schema: str = "emotion.state/1"
    model: str
    pleasure: float  # PAD, each in [-1, 1]
    arousal: float
    dominance: float
    intensities: dict[str, float] = {}  # e.g. joy, distress, hope, fear, relief, frustration
    run: int = 0
    trial: int = 0
    step: int = 0
    time: float = 0.0


class HeadState(Message, kw_only=True):
    schema: str = "head.state/1"
    commanded: dict[str, float]  # joint name -> position, normalised [-1, 1]
    measured: dict[str, float]
    eye_rgb: tuple[int, int, int]
    link: Literal["up", "down", "connecting"]
    firmware: str | None = None
    faults: list[str] = []
    override: bool = False
    time: float = 0.0


# --- cmd/* (dashboard and scripts) ----------------------------------------------------------------


class ExperimentCommand(Message, kw_only=True):
    schema: str = "cmd.experiment/1"
    action: Literal["start", "pause", "resume", "stop", "setting"]
    setting: str | None = None  # for start / setting


class CalibrateCommand(Message, kw_only=True):
    schema: str = "cmd.calibrate/1"
    action: Literal["start", "capture", "cancel"]
    user: str | None = None


class FeedbackCommand(Message, kw_only=True):
    schema: str = "cmd.feedback/1"
    expression: Expression  # happy -> +m, fear -> -m, neutral -> 0 (manual, marked in the data)
    time: float = 0.0


class HeadCommand(Message, kw_only=True):
    schema: str = "cmd.head/1"
    action: Literal["override", "release"]
    pleasure: float = 0.0
    arousal: float = 0.0
    dominance: float = 0.0
    joints: dict[str, float] = {}  # optional direct joint targets, normalised [-1, 1]


class CommandAck(Message, kw_only=True):
    """On `ack/<process>`: the answer to one `cmd/*` message, so the sender sees what became of it."""

    schema: str = "cmd.ack/1"
    process: str  # who answers: agent, camera, head
    command: str  # the key suffix answered, e.g. "cmd/experiment"
    action: str  # start, stop, happy, override, ...
    outcome: Literal["applied", "refused"]
    detail: str = ""  # what it did, or why it refused (a sentence for the experimenter)
    time: float = 0.0


class RecorderGap(Message, kw_only=True):
    """On `recorder/gap`, and written into the recording where it happened: messages the recorder knows it
    did not record (docs/recording.md)."""

    schema: str = "recorder.gap/1"
    # missed: samples a publisher's cache could no longer refill; overflow: the recorder's queue was full;
    # disk-full: dropped while the disk was full; restart: the previous part of the session ends torn (its
    # recorder was killed) and what was published from `start` to `end` is here only where a cache held it
    reason: Literal["missed", "overflow", "disk-full", "restart"]
    count: int  # messages not recorded (0 for restart: not known)
    key: str = ""  # the key they were on, when known (missed)
    source: str = ""  # the publisher (Zenoh id/entity id), for missed
    start: float = 0.0  # Unix seconds: the first loss (or when a miss was reported)
    end: float = 0.0  # the last
    time: float = 0.0


# --- log/<process> --------------------------------------------------------------------------------


class LogRecord(Message, kw_only=True):
    schema: str = "log/1"
    process: str
    level: Literal["DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"]
    message: str
    logger: str = ""
    time: float = 0.0


KEYS: dict[str, type[Message]] = {
    "face/expression": FaceExpression,
    "face/calibration": FaceCalibration,
    "agent/step": AgentStep,
    "agent/trial": AgentTrial,
    "agent/status": AgentStatus,
    "agent/reaction": AgentReaction,
    "emotion/state": EmotionState,
    "head/state": HeadState,
    "cmd/experiment": ExperimentCommand,
    "cmd/calibrate": CalibrateCommand,
    "cmd/feedback": FeedbackCommand,
    "cmd/head": HeadCommand,
    "recorder/gap": RecorderGap,
}
"""Key suffix -> schema. `log/<process>` uses LogRecord, `ack/<process>` CommandAck; `camera/preview` is
`image/jpeg`."""

PREFIX_KEYS: dict[str, type[Message]] = {"log/": LogRecord, "ack/": CommandAck}
"""Keys with a process name after the prefix: `log/agent`, `ack/camera`."""

IMAGE_KEYS = ("camera/preview",)

_encoder = msgspec.json.Encoder()
_decoders: dict[type, msgspec.json.Decoder] = {}


def encode(message: Message) -> bytes:
    return _encoder.encode(message)


class _Envelope(msgspec.Struct):
    schema: str


_envelope = msgspec.json.Decoder(_Envelope)
_JSON_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"', re.DOTALL)  # unrolled: no per-byte alternation
_NOT_A_BRACKET = bytes(b for b in range(256) if b not in b"[]{}")


def nesting_depth(payload: bytes) -> int:
    """How deeply JSON `payload` nests arrays and objects (brackets inside strings do not count), at C
    speed: strings out, everything but brackets out, then the running sum of +1 per opening bracket and
    -1 per closing one."""
    import numpy as np  # here, not at the top: only payloads with many brackets get this far

    brackets = np.frombuffer(_JSON_STRING.sub(b"", payload).translate(None, _NOT_A_BRACKET), dtype=np.uint8)
    if brackets.size == 0:
        return 0
    steps = np.where((brackets == ord("[")) | (brackets == ord("{")), 1, -1)
    return int(np.cumsum(steps).max())


def check_envelope(payload: bytes, kind: type[Message]) -> None:
    """Refuse, before decoding it, a payload too large, too deep, or of another schema or major version."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise MessageError(f"{kind.__name__}: {len(payload)} bytes, more than the limit of {MAX_PAYLOAD_BYTES}")
    # Counting brackets is cheap and bounds the depth from above; only a payload with many is scanned.
    if payload.count(b"[") + payload.count(b"{") > MAX_DEPTH and nesting_depth(payload) > MAX_DEPTH:
        raise MessageError(f"{kind.__name__}: nested deeper than the limit of {MAX_DEPTH}")
    try:
        schema = _envelope.decode(payload).schema
    except (msgspec.DecodeError, msgspec.ValidationError) as e:
        raise MessageError(f"{kind.__name__}: not a JSON object with a schema string: {e}") from e
    if schema != schema_of(kind) and _name_and_major(schema) != _name_and_major(schema_of(kind)):
        raise MessageError(f"{kind.__name__}: unknown schema {schema!r}, expected {schema_of(kind)!r}")


@functools.lru_cache(maxsize=256)
def _name_and_major(schema: str) -> tuple[str, str]:
    name, _, version = schema.partition("/")
    return name, version.split(".")[0]


def decode(payload: bytes, kind: type[Message]) -> Message:
    """Decode `payload` as `kind` after `check_envelope`; raise MessageError for anything else."""
    check_envelope(payload, kind)
    decoder = _decoders.get(kind)
    if decoder is None:
        decoder = _decoders[kind] = msgspec.json.Decoder(kind)
    try:
        return decoder.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as e:
        raise MessageError(f"{kind.__name__}: {e}") from e


@functools.cache
def schema_of(kind: type[Message]) -> str:
    """The `schema` value a struct writes by default, e.g. 'agent.step/1'."""
    for field in msgspec.structs.fields(kind):
        if field.name == "schema":
            return field.default
    raise TypeError(f"{kind.__name__} has no schema field")


def kind_for_key(suffix: str) -> type[Message]:
    """The schema for a key suffix such as 'agent/step' or 'log/camera'."""
    for prefix, kind in PREFIX_KEYS.items():
        if suffix.startswith(prefix):
            return kind
    try:
        return KEYS[suffix]
    except KeyError:
        raise KeyError(
            f"no schema for key {suffix!r}; known: {sorted(KEYS)}, log/<process> and ack/<process>"
        ) from None
