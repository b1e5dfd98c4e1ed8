"""Text for the dashboard's panels, built from a `Snapshot` and the current time.

Pure functions (no Textual), so each panel's wording is testable on its own. A value older than
`stale_s` is drawn grey with its age, so a silent process is visible rather than frozen-looking.
"""

from __future__ import annotations

from dataclasses import dataclass

from rich.style import Style
from rich.text import Text

from rig.dashboard.state import Snapshot, Stamped
from rig.messages import (
    EXPRESSIONS,
    AgentStatus,
    AgentStep,
    CommandAck,
    EmotionState,
    FaceCalibration,
    FaceExpression,
    HeadState,
)

STALE = Style(color="grey42")
EXPRESSION_COLOURS = {"neutral": "steel_blue", "happy": "green3", "fear": "red3"}
LEVEL_COLOURS = {"WARNING": "yellow", "ERROR": "red", "CRITICAL": "bold red"}
BAR_WIDTH = 20


def age_text(stamped: Stamped | None, now: float) -> str:
    if stamped is None:
        return "never"
    age = max(0.0, now - stamped.received)
    # coarse on purpose: a text that changes only when the value does is not redrawn every tick
    if age < 1:
        return "<1s ago"
    return f"{age:.0f}s ago" if age < 60 else f"{age / 60:.0f}min ago"


def is_stale(stamped: Stamped | None, now: float, stale_s: float) -> bool:
    return stamped is None or now - stamped.received > stale_s


def bar(value: float, lo: float = 0.0, hi: float = 1.0, width: int = BAR_WIDTH) -> str:
    """A horizontal bar; for a signed range the bar grows from the middle."""
    value = min(hi, max(lo, value))
    if lo < 0 < hi:
        half = width // 2
        n = round(abs(value) / max(hi, -lo) * half)
        left = " " * (half - n) + "█" * n if value < 0 else " " * half
        right = "█" * n + " " * (half - n) if value > 0 else " " * half
        return left + "│" + right
    n = round((value - lo) / (hi - lo) * width)
    return "█" * n + "·" * (width - n)


def _header(title: str, stamped: Stamped | None, now: float) -> Text:
    return Text.assemble((title, "bold"), "  ", (age_text(stamped, now), "grey50"), "\n")


PACED_CUE = "◆ PACED: react now ◆"
# what the panels' letters and numbers mean, on screen (a first-time user cannot guess them)
PAD_LEGEND = "P pleasure A arousal D dominance"
HEAD_LEGEND = "commanded → measured, 0 = neutral"
MAZE_LEGEND = "b start e social F food"
REPLAY_BADGE = "▶ REPLAY: a recorded session, not live"


def fit(parts: list[tuple[int, Text]], width: int | None) -> Text:
    """The parts in their order, dropping the least important (highest number) whole until they fit
    `width` columns: a narrow terminal loses the variant, never the paced cue."""
    kept = list(parts)
    while width is not None and len(kept) > 1 and sum(t.cell_len for _, t in kept) > width:
        kept.remove(max(kept, key=lambda part: part[0]))
    text = Text(no_wrap=True, overflow="ellipsis")
    for _, part in kept:
        text.append_text(part)
    return text


def current_trial(snap: Snapshot) -> int:
    """The trial the agent is in, from the newest of agent/status and agent/step: the status is sent every few
    seconds, steps all the time, so the status's trial lags behind a trial that just began. One number for
    the status line and every question that names the trial, so they never disagree."""
    status: AgentStatus | None = snap.status.value if snap.status else None
    step: AgentStep | None = snap.step.value if snap.step else None
    if step is not None and (status is None or (step.session, step.run) == (status.session, status.run)):
        return max(step.trial, status.trial) if status is not None else step.trial
    return status.trial if status is not None else 0


def render_status(snap: Snapshot, now: float, stale_s: float, default_setting: str, width: int | None = None) -> Text:
    """One line: whether the agent is paced (first, so no width cuts it), the experiment's state, where the
    run is. Parts that do not fit `width` are left out whole, the least important first."""
    status: AgentStatus | None = snap.status.value if snap.status else None
    step: AgentStep | None = snap.step.value if snap.step else None
    parts: list[tuple[int, Text]] = []
    trial = current_trial(snap)
    replay = status is not None and status.replay
    paced = step is not None and step.paced and not is_stale(snap.step, now, stale_s)
    if replay:  # `earl replay`: a past session, nobody should react to it
        parts.append((0, Text(REPLAY_BADGE + " ", Style(color="white", bgcolor="dark_magenta", bold=True))))
    elif paced:
        parts.append((0, Text(PACED_CUE + " ", Style(color="black", bgcolor="bright_yellow", bold=True))))
    if status is None:
        parts.append((1, Text("agent: no status yet", STALE)))
    else:
        style = STALE if is_stale(snap.status, now, stale_s * 10) else Style(bold=True)
        parts += [
            (1, Text(f"{status.state.upper()}", style)),
            (2, Text(f"  setting {status.setting}")),
            (4, Text(f"  run {status.run}")),
            (2, Text(f"  trial {trial}/{status.trials_total}")),
            (6, Text(f"  variant {status.variant}")),
        ]
    if step is not None:
        parts.append(
            (
                3,
                Text(
                    f"  │ step {step.step}"
                    + ("" if status is not None else f" (trial {step.trial})")
                    + (" (paced)" if replay and paced else "")
                ),
            )
        )
    next_start = status.next_setting if status is not None and status.next_setting else default_setting
    parts.append((5, Text(f"  │ next start: {next_start}", "grey62")))
    return fit(parts, width)


@dataclass(frozen=True)
class Sent:
    """A command the dashboard sent, waiting for its `ack/<process>`."""

    what: str  # as the experimenter would say it: "stop", "feedback happy"
    process: str  # who answers it
    at: float  # local monotonic time


def render_ack(sent: Sent | None, stamped: Stamped | None, now: float, timeout_s: float) -> Text:
    """Under the status: the outcome of the last command, or that its answer is missing; it wraps (the main
    screen gives it up to 3 lines) so a narrow terminal shows the whole answer."""
    text = Text()
    ack: CommandAck | None = stamped.value if stamped is not None else None
    if sent is not None and (ack is None or stamped.received < sent.at):
        if now - sent.at > timeout_s:
            return text.append(
                f"✘ no answer from {sent.process} to {sent.what} after {timeout_s:.0f} s: "
                f"is it running? (see Processes)",
                "bold red",
            )
        return text.append(f"… sent {sent.what}, waiting for {sent.process}", "yellow")
    if ack is None:
        # every key is in the footer; this line only says what it will show, and the one rule of h/f/n
        return text.append("answers to commands show here · h/f/n count only in a paced step", STALE)
    what = f"{ack.action} ({ack.command})"
    if ack.outcome == "applied":
        text.append(f"✔ {ack.process}: {what} applied", "bold green")
    else:
        text.append(f"✘ {ack.process}: {what} refused", Style(color="black", bgcolor="yellow", bold=True))
    if ack.detail:
        text.append(f" — {ack.detail}")
    text.append(f"  ({age_text(stamped, now)})", "grey50")
    return text


def render_face(snap: Snapshot, now: float, stale_s: float) -> Text:
    expr: FaceExpression | None = snap.expression.value if snap.expression else None
    stale = is_stale(snap.expression, now, stale_s)
    text = _header("Observer's face", snap.expression, now)
    if expr is None:
        text.append("no face reading yet\n", STALE)
    else:
        for name in EXPRESSIONS:
            value = float(expr.intensities.get(name, 0.0))
            style = STALE if stale else Style(color=EXPRESSION_COLOURS[name], bold=name == expr.dominant)
            text.append(f"{name:<8}", style)
            text.append(bar(value), style)
            text.append(f" {value:4.2f}\n", style)
        found = "face found" if expr.face_found else "NO FACE"
        text.append(
            f"dominant {expr.dominant}  {found}  latency {expr.latency_ms:.0f} ms  stickers {expr.confidence:.0%}\n",
            STALE if stale else Style(),
        )
    text.append_text(render_reactions_line(snap.reactions))
    text.append_text(render_calibration_line(snap.calibration.value if snap.calibration else None))
    return text


REACTION_LABELS = {
    "face": "face",
    "manual": "key",
    "no_face": "no face",
    "stale": "stale",
    "before_move": "before move",
    "no_fresh_reading": "no fresh",
    "no_reading": "no camera",
}


def render_reactions_line(reactions: tuple[tuple[str, int, int], dict[str, int]] | None) -> Text:
    """How this trial's paced steps were judged: the face (or a key) judged them, or why not (red)."""
    if reactions is None:
        return Text("paced reactions: none yet\n", STALE)
    (_, _, trial), counts = reactions
    line = Text(f"trial {trial} paced: ")
    parts = [(label, counts[o]) for o, label in REACTION_LABELS.items() if counts.get(o)]
    for i, (label, n) in enumerate(parts):
        line.append(" · " if i else "")
        line.append(f"{label} {n}", "green3" if label in ("face", "key") else "bold red")
    return line.append("\n")


def render_calibration_line(cal: FaceCalibration | None) -> Text:
    if cal is None:
        return Text("calibration: unknown", STALE)
    stored = ", ".join(cal.stored) or "none"
    line = Text(f"calibration: user {cal.user or '-'}  stored {stored}")
    if cal.active:
        line.append("  WIZARD RUNNING", "bold yellow")
    if cal.error:
        line.append(f"  error: {cal.error}", "red")
    return line


def render_emotion(snap: Snapshot, now: float, stale_s: float) -> Text:
    emo: EmotionState | None = snap.emotion.value if snap.emotion else None
    text = _header("Agent's emotion", snap.emotion, now)
    if emo is None:
        return text.append("no emotion state yet", STALE)
    style = STALE if is_stale(snap.emotion, now, stale_s) else Style()
    text.append(f"model {emo.model}\n", style)
    for name, value in (("P", emo.pleasure), ("A", emo.arousal), ("D", emo.dominance)):
        text.append(f"{name} {bar(value, -1.0, 1.0, 16)} {value:+.2f}\n", style)
    text.append(PAD_LEGEND + "\n", "grey50")
    for name, value in sorted(emo.intensities.items(), key=lambda kv: -kv[1])[:6]:
        text.append(f"{name:<11}{bar(value, 0.0, 1.0, 10)} {value:4.2f}\n", style)
    text.rstrip()
    return text


def render_head(snap: Snapshot, now: float, stale_s: float) -> Text:
    head: HeadState | None = snap.head.value if snap.head else None
    text = _header("Head", snap.head, now)
    if head is None:
        return text.append("no head state yet", STALE)
    style = STALE if is_stale(snap.head, now, stale_s) else Style()
    link_style = {"up": "green", "connecting": "yellow", "down": "bold red"}[head.link]
    text.append("link ")
    text.append(head.link, STALE if style == STALE else link_style)
    if head.override:
        text.append("  OVERRIDE", "bold magenta")
    text.append(f"  fw {head.firmware or '?'}\n")
    r, g, b = (max(0, min(255, int(c))) for c in head.eye_rgb)
    text.append("eyes ")
    text.append("████", Style(color=f"#{r:02x}{g:02x}{b:02x}"))  # a swatch of the eyes' colour
    text.append(f" ({r},{g},{b})\n")
    text.append(HEAD_LEGEND + "\n", "grey50")
    for name in sorted(set(head.commanded) | set(head.measured)):
        cmd, meas = head.commanded.get(name), head.measured.get(name)
        cmd_s = f"{cmd:+.2f}" if cmd is not None else "  -  "
        meas_s = f"{meas:+.2f}" if meas is not None else "  -  "
        text.append(f"{name:<14}{cmd_s} → {meas_s}\n", style)
    if head.faults:
        text.append("faults: " + ", ".join(head.faults), "bold red")
    text.rstrip()
    return text


def render_health(snap: Snapshot, expected: tuple[str, ...]) -> Text:
    text = Text.assemble(("Processes", "bold"), "\n")
    for name in sorted(set(expected) | snap.alive | snap.gone):
        if name in snap.alive:
            text.append("● ", "green")
            text.append(f"{name}\n")
        else:
            text.append("○ ", "red")
            text.append(f"{name} {'gone' if name in snap.gone else 'not seen'}\n", STALE)
    text.rstrip()
    return text


def render_logs(snap: Snapshot, lines: int) -> Text:
    text = Text.assemble(("Warnings and errors", "bold"), "\n", no_wrap=True, overflow="ellipsis")
    if not snap.logs:
        return text.append("none", STALE)
    for record in snap.logs[-lines:]:
        text.append(f"{record.level[:4]} ", LEVEL_COLOURS.get(record.level, ""))
        text.append(f"{record.process}: {record.message}\n")
    text.rstrip()
    return text
