"""Modal screens: choosing the setting, confirming what cannot be undone, the calibration wizard, the head
override.

Screens that show live data implement `update_from(snapshot, now)`; the app's refresh timer calls it on
whichever screen is on top, so they share the dashboard's one latest-wins state.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Label, OptionList, Static
from textual.widgets.option_list import Option

from rig.dashboard.link import RigLink
from rig.dashboard.panels import bar, render_ack
from rig.dashboard.state import Snapshot
from rig.settings import Setting
from rig.messages import FaceCalibration

MODAL_CSS = """
.modal { align: center middle; }
.modal > .dialog { width: 76; height: auto; max-height: 90%; border: thick $accent; padding: 1 2;
                   background: $surface; }
.modal .title { text-style: bold; margin-bottom: 1; }
.modal .help { color: $text-muted; margin-top: 1; }
/* the key hint is docked, so a long list scrolls inside the dialog instead of pushing it off a small screen */
.modal .dialog > .help { dock: bottom; }
"""


class Dialog(ModalScreen):
    """A centred box over the main screen."""

    DEFAULT_CSS = MODAL_CSS
    SCOPED_CSS = False  # the rules style the screen itself, not only what is inside it

    def __init__(self) -> None:
        super().__init__(classes="modal")


KNOWN_FIELDS = {"name", "magnitude", "window", "learns_social_model"}  # worded by describe_setting itself


def describe_setting(setting: Setting, fields: dict[str, Any] | None = None) -> str:
    """The setting's definition in one line. Fields beyond magnitude and window (a feedback channel, say)
    are listed by name when they differ from their default, so a new field shows without code here."""
    defaults = {f.name: f.default for f in dataclasses.fields(Setting)}
    values = {**dataclasses.asdict(setting), **(fields or {})}
    extra = "".join(
        f", {k.replace('_', ' ')} {v}"
        for k, v in values.items()
        if k not in KNOWN_FIELDS and v != defaults.get(k, dataclasses.MISSING)
    )
    if not setting.social:
        return f"{setting.name}: no social reward{extra}"
    first, last = setting.window
    model = ", then learned social model" if setting.learns_social_model else ""
    return f"{setting.name}: m = {setting.magnitude:g}, trials {first}-{last}{model}{extra}"


class ConfirmScreen(Dialog):
    """A yes/no question before something that cannot be undone; the result is True for yes.

    `question` may be a function of the latest snapshot: the run goes on while the question is open, so a
    question naming the trial is redrawn with the trial the answer will report."""

    BINDINGS = [Binding("y", "answer(True)", "yes"), Binding("n,escape", "answer(False)", "no")]

    def __init__(self, question: str | Callable[[Snapshot], str], snap: Snapshot | None = None) -> None:
        super().__init__()
        self.ask = question if callable(question) else (lambda _snap: question)
        self.question = self.ask(snap or Snapshot())

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Label("Confirm", classes="title")
            yield Static(self.question, id="question", markup=False)
            yield Static("y: yes · n or escape: no", classes="help", markup=False)

    def update_from(self, snap: Snapshot, now: float) -> None:
        question = self.ask(snap)
        if question != self.question:
            self.question = question
            self.query_one("#question", Static).update(question)

    def action_answer(self, yes: bool) -> None:
        self.dismiss(yes)


class SettingScreen(Dialog):
    """Pick the setting for the next start; the result is the setting's name or None."""

    BINDINGS = [Binding("escape", "dismiss_none", "back")]

    def __init__(
        self,
        settings: dict[str, Setting],
        current: str,
        title: str = "Setting for the next start",
        definitions: dict[str, dict[str, Any]] | None = None,
    ) -> None:
        super().__init__()
        self.settings = settings
        self.definitions = definitions or {}  # each setting's fields as agent/status carries them
        self.current = current
        self.heading = title

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Label(self.heading, classes="title")
            options = OptionList(
                *(
                    Option(describe_setting(s, self.definitions.get(name)), id=name)
                    for name, s in self.settings.items()
                ),
                id="settings",
            )
            yield options
            yield Static(
                "↑/↓ choose, enter select, escape back\nm: the social reward, +m for a happy face and "
                "-m for fear, while the agent is in e during the window's trials",
                classes="help",
                markup=False,
            )

    def on_mount(self) -> None:
        options = self.query_one(OptionList)
        names = list(self.settings)
        if self.current in names:
            options.highlighted = names.index(self.current)
        options.focus()

    def on_option_list_option_selected(self, event: OptionList.OptionSelected) -> None:
        self.dismiss(event.option.id)

    def action_dismiss_none(self) -> None:
        self.dismiss(None)


class CalibrationScreen(Dialog):
    """The calibration wizard: the camera prompts on `face/calibration`, space captures each expression."""

    BINDINGS = [Binding("space", "capture", "capture"), Binding("escape", "close", "cancel / close")]

    def __init__(self, link: RigLink | None, user: str) -> None:
        super().__init__()
        self.link = link
        self.user = user
        self.started = False
        self.captures = 0
        self._finished = False  # the camera reported the wizard over: escape closes without cancelling

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Label("Calibration wizard", classes="title")
            yield Input(value=self.user, placeholder="user name", id="user")
            yield Static("", id="calibration-state")
            yield Static("", id="dialog-ack")
            yield Static(
                "enter: start for this user · space: capture (hold the expression) · escape: cancel",
                classes="help",
                markup=False,
            )

    def on_mount(self) -> None:
        self.query_one(Input).focus()

    def on_input_submitted(self, event: Input.Submitted) -> None:
        self.user = event.value.strip() or "default"
        if self.link is not None:
            self.link.calibrate("start", self.user)
        self.started = True
        event.input.disabled = True  # so space reaches the screen's binding, not the text field
        self.set_focus(None)

    def action_capture(self) -> None:
        if self.started and self.link is not None:
            self.link.calibrate("capture", self.user)
            self.captures += 1

    def action_close(self) -> None:
        if self.started and self.link is not None and not self._finished:
            self.link.calibrate("cancel", self.user)
        self.dismiss(None)

    def update_from(self, snap: Snapshot, now: float) -> None:
        cal: FaceCalibration | None = snap.calibration.value if snap.calibration else None
        self._finished = self.started and cal is not None and not cal.active and cal.user == self.user
        for box in self.query("#calibration-state").results(Static):  # none while the screen closes
            box.update(render_wizard(cal, self.started, self.user))
        show_ack(self, snap, now)


def show_ack(screen: Dialog, snap: Snapshot, now: float) -> None:
    """The answer to the dialog's last command (`ack/camera`, `ack/head`), inside the dialog."""
    if snap.ack is not None:
        for box in screen.query("#dialog-ack").results(Static):
            box.update(render_ack(None, snap.ack, now, 0.0))


def render_wizard(cal: FaceCalibration | None, started: bool, user: str) -> Text:
    if not started:
        return Text("Type the observer's name and press enter.")
    if cal is None or cal.user != user:
        return Text(f"Waiting for the camera to start calibrating {user!r}…", "yellow")
    text = Text()
    if cal.error:
        text.append(f"error: {cal.error}\n", "bold red")
    if cal.active:
        text.append(f"{cal.prompt or 'hold the expression'}\n", "bold")
        if cal.expression:
            text.append(f"capturing {cal.expression}: {bar(cal.progress, width=30)} {cal.progress:.0%}\n")
    else:
        text.append("calibration finished\n" if not cal.error else "calibration stopped\n", "bold green")
    text.append(f"stored prototypes: {', '.join(cal.stored) or 'none'}")
    if cal.file:
        text.append(f"\nfile: {cal.file}", "grey62")
    return text


class HeadOverrideScreen(Dialog):
    """Drive the head by hand: each change sends `cmd/head` override at once; r releases it."""

    DEFAULT_CSS = MODAL_CSS
    STEP = 0.25
    BINDINGS = [
        Binding("left", "nudge('pleasure', -1)", "P-"),
        Binding("right", "nudge('pleasure', 1)", "P+"),
        Binding("down", "nudge('arousal', -1)", "A-"),
        Binding("up", "nudge('arousal', 1)", "A+"),
        Binding("left_square_bracket", "nudge('dominance', -1)", "D-"),
        Binding("right_square_bracket", "nudge('dominance', 1)", "D+"),
        Binding("r", "release", "release"),
        Binding("escape", "close", "close"),
    ]

    def __init__(self, link: RigLink | None) -> None:
        super().__init__()
        self.link = link
        self.pad = {"pleasure": 0.0, "arousal": 0.0, "dominance": 0.0}
        self.overriding = False

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Label("Head override (pleasure / arousal / dominance)", classes="title")
            yield Static(self._pad_text(), id="pad")
            yield Static("", id="dialog-ack")
            yield Static(
                "←/→ pleasure · ↓/↑ arousal · [/] dominance · r release · escape close "
                "(the override stays until released)",
                classes="help",
                markup=False,
            )

    def action_nudge(self, axis: str, direction: int) -> None:
        self.pad[axis] = round(max(-1.0, min(1.0, self.pad[axis] + direction * self.STEP)), 2)
        if self.link is not None:
            self.link.head("override", **self.pad)
        self.overriding = True
        self.query_one("#pad", Static).update(self._pad_text())

    def action_release(self) -> None:
        if self.link is not None:
            self.link.head("release")
        self.overriding = False
        self.query_one("#pad", Static).update(self._pad_text())

    def action_close(self) -> None:
        self.dismiss(None)

    def update_from(self, snap: Snapshot, now: float) -> None:
        show_ack(self, snap, now)

    def _pad_text(self) -> Text:
        text = Text()
        for axis, value in self.pad.items():
            text.append(f"{axis:<10} {bar(value, -1.0, 1.0, 24)} {value:+.2f}\n")
        text.append(
            "override ACTIVE" if self.overriding else "not overriding (the emotion model drives)",
            "bold magenta" if self.overriding else "grey62",
        )
        return text
