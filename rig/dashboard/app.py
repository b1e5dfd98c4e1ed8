"""The experimenter's dashboard: a Textual app over a `LiveState` fed by the bus.

Bus callbacks only store the latest values (see `state.py`); a timer at `dashboard.refresh_hz` takes a
snapshot and redraws. Keys on the main screen send `cmd/**` through `RigLink`.
"""

from __future__ import annotations

import asyncio
import logging
import signal

from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.screen import Screen
from textual.widgets import Footer, Static

from rig.config import DashboardSection
from rig.dashboard import panels
from rig.dashboard.curve import LearningCurve
from rig.dashboard.link import RigLink
from rig.dashboard.maze_view import render_maze
from rig.dashboard.preview import decode_jpeg, half_blocks
from rig.dashboard.reference import ReferenceCurve
from rig.dashboard.screens import CalibrationScreen, HeadOverrideScreen, SettingScreen
from rig.dashboard.state import LiveState, Snapshot
from rig.experiment.settings import Setting
from rig.world.maze import Maze, MazeError, load_maze

log = logging.getLogger(__name__)

LOG_PANEL_LINES = 10
DRAW_ERROR_INTERVAL_S = 5.0  # at most one log line per this many seconds for a drawing error

CSS = """
#status { height: 1; background: $boost; padding: 0 1; }
#top { height: 1fr; }
#left { width: 44; }
#maze { height: auto; border: round $primary; padding: 0 1; }
#maze-note { color: $text-muted; height: auto; }
#health { height: 1fr; border: round $primary; padding: 0 1; }
#middle { width: 1fr; }
#curve { height: 1fr; border: round $primary; }
#curve-note { height: auto; max-height: 3; color: $text-muted; padding: 0 1; }
#right { width: 46; }
#face { height: auto; border: round $primary; padding: 0 1; }
#preview { height: 1fr; border: round $primary; }
#bottom { height: 15; }
#emotion { width: 1fr; border: round $primary; padding: 0 1; }
#head { width: 1fr; border: round $primary; padding: 0 1; }
#logs { width: 2fr; border: round $primary; padding: 0 1; }
#bottom > Static { height: 100%; }
"""


def show(widget: Static, text: Text) -> None:
    """Update only on change: every update costs a layout and repaint (and bytes over a remote shell)."""
    if getattr(widget, "_shown_text", None) != text:
        widget._shown_text = text
        widget.update(text)


def reference_note(reference: ReferenceCurve | None) -> Text:
    if reference is None:
        return Text("no reference curve (set dashboard.reference_results to a finished `earl reproduce`)")
    if not reference.ok:
        return Text(reference.note or "reference unavailable", "yellow")
    extra = f"; {reference.note}" if reference.note else ""
    return Text(f"grey: non-social mean of {reference.runs} runs from {reference.source}{extra}")


class MainScreen(Screen):
    """The overview; its keys control the experiment (modal screens have keys of their own)."""

    BINDINGS = [
        Binding("s", "app.experiment('start')", "start"),
        Binding("p", "app.experiment('pause')", "pause"),
        Binding("r", "app.experiment('resume')", "resume"),
        Binding("x", "app.experiment('stop')", "stop"),
        Binding("t", "app.choose_setting", "setting"),
        Binding("c", "app.calibrate", "calibrate"),
        Binding("o", "app.head_override", "head"),
        Binding("h", "app.feedback('happy')", "happy"),
        Binding("f", "app.feedback('fear')", "fear"),
        Binding("n", "app.feedback('neutral')", "neutral"),
        Binding("q", "app.quit", "quit"),
    ]

    def compose(self) -> ComposeResult:
        yield Static(id="status")
        with Horizontal(id="top"):
            with Vertical(id="left"):
                yield Static(id="maze")
                yield Static(id="health")
            with Vertical(id="middle"):
                yield LearningCurve(self.app.reference, id="curve")
                yield Static(reference_note(self.app.reference), id="curve-note")
            with Vertical(id="right"):
                yield Static(id="face")
                yield Static(id="preview")
        with Horizontal(id="bottom"):
            yield Static(id="emotion")
            yield Static(id="head")
            yield Static(id="logs")
        yield Footer()


class DashboardApp(App):
    CSS = CSS
    TITLE = "EARL rig"

    def __init__(self, *, link: RigLink | None, state: LiveState, config: DashboardSection,
                 settings: dict[str, Setting], setting: str, user: str,
                 reference: ReferenceCurve | None = None, handle_signals: bool = False) -> None:
        super().__init__()
        self.link = link
        self.state = state
        self.config = config
        self.settings = settings
        self.chosen_setting = setting
        self.user = user
        self.reference = reference
        self.handle_signals = handle_signals
        self.last_command = "none"
        self.refreshes = 0
        self._mazes: dict[str, Maze | str] = {}  # name -> maze, or the error text for a bad name
        self._preview_version = -1
        self._last_draw_error = float("-inf")

    def get_default_screen(self) -> Screen:
        return MainScreen()

    def on_mount(self) -> None:
        if self.handle_signals:
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.add_signal_handler(sig, self.exit)
        self.set_interval(1.0 / self.config.refresh_hz, self.refresh_from_state)
        self.refresh_from_state()

    # --- drawing ------------------------------------------------------------------------------------

    def refresh_from_state(self) -> None:
        snap, now = self.state.snapshot(), self.state.now()
        self.refreshes += 1
        try:
            main = self.get_screen_main()
            if main is not None:
                self._draw_main(main, snap, now)
            top = self.screen
            if top is not main and top.is_mounted and hasattr(top, "update_from"):
                top.update_from(snap, now)
        except Exception as e:  # a drawing bug on odd data must not take the experimenter's screen away
            self._report_draw_error(e)

    def _report_draw_error(self, error: Exception) -> None:
        now = self.state.now()
        if now - self._last_draw_error >= DRAW_ERROR_INTERVAL_S:
            self._last_draw_error = now
            log.error("dashboard could not draw the latest state: %r", error, exc_info=error)

    def get_screen_main(self) -> MainScreen | None:
        for screen in self.screen_stack:
            if isinstance(screen, MainScreen) and screen.is_mounted:
                return screen
        return None

    def _draw_main(self, main: MainScreen, snap: Snapshot, now: float) -> None:
        stale_s = self.config.stale_seconds
        show(main.query_one("#status", Static), panels.render_status(snap, now, stale_s, self.chosen_setting)
             .append(f"  │ sent: {self.last_command}", "grey62"))
        maze_name = snap.status.value.maze if snap.status else "reference"
        maze = self._maze(maze_name)
        step = snap.step.value if snap.step else None
        maze_box = main.query_one("#maze", Static)
        if isinstance(maze, Maze):
            maze_box.border_title = f"maze {maze.name}" + (" — PACED" if step and step.paced else "")
            show(maze_box, render_maze(maze, step, stale=panels.is_stale(snap.step, now, stale_s)))
        else:
            maze_box.border_title = "maze"
            show(maze_box, Text(maze))
        show(main.query_one("#health", Static), panels.render_health(snap, self.config.expected_processes))
        setting = self.settings.get(snap.status.value.setting if snap.status else self.chosen_setting)
        main.query_one(LearningCurve).show(snap.curve, snap.capped, setting.window if setting else None)
        show(main.query_one("#face", Static), panels.render_face(snap, now, stale_s))
        self._draw_preview(main, snap, now)
        show(main.query_one("#emotion", Static), panels.render_emotion(snap, now, stale_s))
        show(main.query_one("#head", Static), panels.render_head(snap, now, stale_s))
        show(main.query_one("#logs", Static), panels.render_logs(snap, LOG_PANEL_LINES))

    def _maze(self, name: str) -> Maze | str:
        if name not in self._mazes:
            try:
                self._mazes[name] = load_maze(name)
            except MazeError as e:
                log.warning("cannot show maze %r: %s", name, e)
                self._mazes[name] = f"cannot show maze {name!r}:\n{e}"
        return self._mazes[name]

    def _draw_preview(self, main: MainScreen, snap: Snapshot, now: float) -> None:
        box = main.query_one("#preview", Static)
        box.border_title = f"camera preview ({panels.age_text(snap.preview, now)})"
        version = snap.versions.get("preview", 0)
        if version == self._preview_version:
            return
        self._preview_version = version
        if snap.preview is None:
            box.update(Text("no preview image yet"))
            return
        rgb = decode_jpeg(snap.preview.value)
        if rgb is None:
            box.update(Text("preview: not a decodable JPEG (ignored)"))
            return
        size = box.content_size
        box.update(half_blocks(rgb, size.width or 40, size.height or 10))

    # --- commands -----------------------------------------------------------------------------------

    def _sent(self, what: str, ok: bool) -> None:
        self.last_command = what if ok else f"{what} FAILED (see log)"

    def action_experiment(self, action: str) -> None:
        setting = self.chosen_setting if action == "start" else None
        ok = self.link.experiment(action, setting) if self.link else False
        self._sent(f"{action}" + (f" {setting}" if setting else ""), ok)

    def action_feedback(self, expression: str) -> None:
        ok = self.link.feedback(expression) if self.link else False
        self._sent(f"feedback {expression}", ok)

    def action_choose_setting(self) -> None:
        def chosen(name: str | None) -> None:
            if name is None:
                return
            self.chosen_setting = name
            ok = self.link.experiment("setting", name) if self.link else False
            self._sent(f"setting {name}", ok)

        self.push_screen(SettingScreen(self.settings, self.chosen_setting), chosen)

    def action_calibrate(self) -> None:
        self.push_screen(CalibrationScreen(self.link, self.user))

    def action_head_override(self) -> None:
        self.push_screen(HeadOverrideScreen(self.link))
