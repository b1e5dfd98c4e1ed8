"""The experimenter's dashboard: a Textual app over a `LiveState` fed by the bus.

Bus callbacks only store the latest values (see `state.py`); a timer at `dashboard.refresh_hz` takes a
snapshot and redraws. Keys on the main screen send `cmd/**` through `RigLink`; the line under the status
shows each command's answer (`ack/<process>`), or that none came. Ending a run (`x`, or a start of another
setting over a running one) asks first. Below WIDE the panels are pages behind keys 1-4.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import time
from collections.abc import Callable

from dataclasses import dataclass

from rich.text import Text
from textual import events
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.screen import Screen
from textual.widgets import Static

from rig.config import DashboardSection
from rig.dashboard import panels
from rig.dashboard.curve import LearningCurve
from rig.dashboard.link import RigLink
from rig.dashboard.curve import legend
from rig.dashboard.key_hints import KeyHints
from rig.dashboard.maze_view import CELL_COLUMNS, CELL_ROWS, SMALL_CELL, render_maze
from rig.dashboard.preview import decode_jpeg, half_blocks
from rig.dashboard.reference import ReferenceCurve
from rig.dashboard.screens import CalibrationScreen, ConfirmScreen, HeadOverrideScreen, SettingScreen
from rig.dashboard.state import LiveState, Snapshot
from rig.messages import AgentStatus, CommandAck
from rig.settings import Setting
from rig.world.maze import Maze, MazeError, load_maze

log = logging.getLogger(__name__)

LOG_PANEL_LINES = 10
DRAW_ERROR_INTERVAL_S = 5.0  # at most one log line per this many seconds for a drawing error

CSS = """
#status { height: 1; background: $boost; padding: 0 1; }
#study { height: auto; max-height: 2; padding: 0 1; }
#ack { height: auto; max-height: 3; padding: 0 1; }
#top { height: 1fr; }
#left { width: 44; }
#maze { height: auto; border: round $primary; padding: 0 1; }
#health { height: 1fr; min-height: 7; border: round $primary; padding: 0 1; }
#middle { width: 1fr; }
#curve { height: 1fr; border: round $primary; }
#curve-legend { height: auto; max-height: 2; padding: 0 1; }
#curve-note { height: auto; max-height: 2; color: $text-muted; padding: 0 1; }
#right { width: 46; }
#face { height: auto; border: round $primary; padding: 0 1; }
#preview { height: 1fr; border: round $primary; }
#bottom { height: 15; }
#emotion { width: 1fr; border: round $primary; padding: 0 1; }
#head { width: 1fr; border: round $primary; padding: 0 1; }
#logs { width: 2fr; border: round $primary; padding: 0 1; }
#bottom > Static { height: 100%; }
/* paged: a terminal smaller than WIDE shows one page at a time, keys 1-4 (see Layout) */
MainScreen.paged #right, MainScreen.paged #bottom { display: none; }
MainScreen.paged.page-2 #left, MainScreen.paged.page-2 #middle { display: none; }
MainScreen.paged.page-2 #right { display: block; width: 1fr; }
MainScreen.paged.page-3 #top, MainScreen.paged.page-4 #top { display: none; }
MainScreen.paged.page-3 #bottom, MainScreen.paged.page-4 #bottom { display: block; height: 1fr; }
MainScreen.paged.page-3 #logs, MainScreen.paged.page-4 #emotion, MainScreen.paged.page-4 #head { display: none; }
MainScreen.small-maze #left { width: 29; }  /* room for the maze's legend in its bottom border */
MainScreen.small-maze #curve-note { display: none; }
"""

WIDE = (150, 42)  # columns, lines from which every panel is on one screen
SMALL_MAZE_BELOW = 30  # lines: under this the maze is drawn at half size, so the process list fits
PAGES = {1: "rig", 2: "camera", 3: "emotion/head", 4: "log"}


@dataclass(frozen=True)
class Layout:
    paged: bool
    small_maze: bool


def layout_for(width: int, height: int) -> Layout:
    """Every panel at once on a big terminal; pages (maze, curve and processes first) on a smaller one."""
    paged = width < WIDE[0] or height < WIDE[1]
    return Layout(paged=paged, small_maze=paged and height < SMALL_MAZE_BELOW)


def show(widget: Static, text: Text) -> None:
    """Update only on change: every update costs a layout and repaint (and bytes over a remote shell)."""
    if getattr(widget, "_shown_text", None) != text:
        widget._shown_text = text
        widget.update(text)


def study_text(config: DashboardSection, wall_time: float) -> Text:
    """The participant, condition and plan line of `earl study run`, with a break reminder once it is due."""
    text = Text(config.study_line, "bold")
    if config.study_break_at and wall_time >= config.study_break_at:
        text.append("  BREAK DUE: finish this condition, then give the participant a break", "black on yellow")
    return text


def reference_note(reference: ReferenceCurve | None) -> Text:
    if reference is None:
        return Text("no reference curve (set dashboard.reference_results to a finished `earl reproduce`)")
    if not reference.ok:
        return Text(reference.note or "reference unavailable", "yellow")
    extra = f"; {reference.note}" if reference.note else ""
    return Text(f"reference (orange): non-social mean of {reference.runs} runs from {reference.source}{extra}")


class MainScreen(Screen):
    """The overview; its keys control the experiment (modal screens have keys of their own)."""

    # quit first: the footer is cut at the right on a narrow terminal, and quitting must always show
    BINDINGS = [
        Binding("q", "app.quit", "quit"),
        *(Binding(str(n), f"page({n})", name) for n, name in PAGES.items()),
        Binding("s", "app.experiment('start')", "start"),
        Binding("p", "app.experiment('pause')", "pause"),
        Binding("r", "app.experiment('resume')", "resume"),
        Binding("x", "app.experiment('stop')", "stop"),
        Binding("t", "app.choose_setting", "setting"),
        Binding("h", "app.feedback('happy')", "happy"),
        Binding("f", "app.feedback('fear')", "fear"),
        Binding("n", "app.feedback('neutral')", "neutral"),
        Binding("c", "app.calibrate", "calibrate"),
        Binding("o", "app.head_override", "head"),
        Binding("l", "log_scale", "log axis"),
    ]

    def __init__(self) -> None:
        super().__init__()
        self.page = 1
        self.layout_now = layout_for(*WIDE)

    def compose(self) -> ComposeResult:
        yield Static(id="status")
        if self.app.config.study_line:  # under `earl study run` only: other layouts stay as they are
            yield Static(id="study")
        yield Static(id="ack")
        with Horizontal(id="top"):
            with Vertical(id="left"):
                yield Static(id="maze")
                yield Static(id="health")
            with Vertical(id="middle"):
                yield LearningCurve(self.app.reference, id="curve")
                yield Static(id="curve-legend")
                yield Static(reference_note(self.app.reference), id="curve-note")
            with Vertical(id="right"):
                yield Static(id="face")
                yield Static(id="preview")
        with Horizontal(id="bottom"):
            yield Static(id="emotion")
            yield Static(id="head")
            yield Static(id="logs")
        yield KeyHints()

    def on_mount(self) -> None:
        self.apply_layout(layout_for(self.app.size.width, self.app.size.height))

    def on_resize(self, event: events.Resize) -> None:
        self.apply_layout(layout_for(event.size.width, event.size.height))

    def apply_layout(self, layout: Layout) -> None:
        self.layout_now = layout
        self.set_class(layout.paged, "paged")
        self.set_class(layout.small_maze, "small-maze")
        for n in PAGES:
            self.set_class(layout.paged and n == self.page, f"page-{n}")
        self.refresh_bindings()
        self.app.refresh_from_state()

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        if action == "page":
            return self.layout_now.paged  # page keys only where there are pages
        return True

    def action_page(self, n: int) -> None:
        self.page = n
        self.apply_layout(self.layout_now)

    def action_log_scale(self) -> None:
        self.query_one(LearningCurve).toggle_log()
        self.app.refresh_from_state()


class DashboardApp(App):
    CSS = CSS
    TITLE = "EARL rig"
    ENABLE_COMMAND_PALETTE = False  # its footer entry took room from `q quit` on narrow terminals
    # Ctrl-C quits like q (Textual binds it to copy); in a raw-mode terminal it is a key, not SIGINT
    BINDINGS = [Binding("ctrl+c", "quit", "quit", show=False, priority=True)]

    def __init__(
        self,
        *,
        link: RigLink | None,
        state: LiveState,
        config: DashboardSection,
        setting: str,
        user: str,
        reference: ReferenceCurve | None = None,
        handle_signals: bool = False,
    ) -> None:
        super().__init__()
        self.link = link
        self.state = state
        self.config = config
        self.default_setting = setting  # shown as "next start" until the agent's status says
        self.picked: str | None = None  # chosen with `t` here; else `s` starts what the agent has chosen
        self.user = user
        self.reference = reference
        self.handle_signals = handle_signals
        self.sent: panels.Sent | None = None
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
        status = snap.status.value if snap.status else None
        next_start = self.picked or self.default_setting  # shown until the agent's status names its own
        status_box = main.query_one("#status", Static)
        show(
            status_box,
            panels.render_status(snap, now, stale_s, next_start, status_box.content_size.width or self.size.width - 2),
        )
        if self.config.study_line:
            show(main.query_one("#study", Static), study_text(self.config, time.time()))
        show(main.query_one("#ack", Static), panels.render_ack(self.sent, snap.ack, now, stale_s))
        maze_name = status.maze if status else "reference"
        maze = self._maze(maze_name)
        step = snap.step.value if snap.step else None
        maze_box = main.query_one("#maze", Static)
        if isinstance(maze, Maze):
            small = main.layout_now.small_maze
            # PACED leads: a border title is cut at its end (a long maze name, the half-size maze's box)
            paced_mark = ("PACED " if small else "PACED — ") if step and step.paced else ""
            maze_box.border_title = paced_mark + f"maze {maze.name}"
            maze_box.border_subtitle = panels.MAZE_LEGEND  # the cells' letters (the arrow is the agent)
            cell = SMALL_CELL if small else (CELL_COLUMNS, CELL_ROWS)
            show(maze_box, render_maze(maze, step, stale=panels.is_stale(snap.step, now, stale_s), cell=cell))
        else:
            maze_box.border_title = "maze"
            show(maze_box, Text(maze))
        show(main.query_one("#health", Static), panels.render_health(snap, self.config.expected_processes))
        setting = self.running_setting(snap)
        window = setting.paced_window if setting else None
        curve = main.query_one(LearningCurve)
        curve.show(snap.curve, snap.capped, window)
        show(main.query_one("#curve-legend", Static), legend(self.reference, window, curve.log_scale))
        show(main.query_one("#face", Static), panels.render_face(snap, now, stale_s))
        self._draw_preview(main, snap, now)
        show(main.query_one("#emotion", Static), panels.render_emotion(snap, now, stale_s))
        show(main.query_one("#head", Static), panels.render_head(snap, now, stale_s))
        show(main.query_one("#logs", Static), panels.render_logs(snap, LOG_PANEL_LINES))

    # --- what the agent runs: from agent/status only (the agent is the settings file's one reader, so a
    # dashboard elsewhere shows the settings the agent runs with, not a local file's) -------------------

    def known_settings(self, snap: Snapshot | None = None) -> dict[str, Setting]:
        snap = snap or self.state.snapshot()
        fields = snap.status.value.settings if snap.status else {}
        return {name: Setting.from_dict(f) for name, f in fields.items()}

    def running_setting(self, snap: Snapshot) -> Setting | None:
        if snap.status is not None and snap.status.value.definition:
            return Setting.from_dict(snap.status.value.definition)
        return self.known_settings(snap).get(snap.status.value.setting if snap.status else self.default_setting)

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

    # --- commands ---------------------------------------------------------------------------------------

    def _send(self, what: str, process: str, send: Callable[[], bool]) -> None:
        """Send, and remember what was sent, so the line under the status shows its answer (or that none came).

        The time is taken before sending: on a loaded machine the answer can be stored before `send`
        returns, and an answer older than the command it answers is not shown."""
        at = self.state.now()
        if send():
            self.sent = panels.Sent(what, process, at)
        else:
            self.sent = None
            self.state.on_ack(
                CommandAck(
                    process="dashboard",
                    command="cmd",
                    action=what,
                    outcome="refused",
                    detail="could not send it: the bus is gone (see log)",
                )
            )
        self.refresh_from_state()

    def _active_run(self) -> AgentStatus | None:
        snap = self.state.snapshot()
        status = snap.status.value if snap.status else None
        return status if isinstance(status, AgentStatus) and status.state in ("running", "paused") else None

    def action_experiment(self, action: str) -> None:
        run = self._active_run()
        if action == "stop" and run is not None:
            self._confirm(
                lambda snap: (
                    f"End the run of {run.setting} at trial {panels.current_trial(snap)}? A "
                    "stopped run is kept on disk but cannot be resumed: s then starts a new run."
                ),
                lambda: self._experiment("stop"),
            )
        elif action == "start" and run is not None and self.picked not in (None, run.setting):
            self._replace_run(run, self.picked)
        else:
            self._experiment(action, self.picked if action == "start" else None)

    def _experiment(self, action: str, setting: str | None = None) -> None:
        self._send(
            action + (f" {setting}" if setting else ""),
            "agent",
            lambda: self.link.experiment(action, setting) if self.link else False,
        )

    def _replace_run(self, run: AgentStatus, setting: str) -> None:
        def replace() -> None:
            self._experiment("stop")
            self._experiment("start", setting)

        def keep() -> None:
            self.picked = None  # the run goes on; a later `s` must not ask again

        # the agent resumes an unfinished run of the setting if it has one (one cut short by a crash or a
        # restart), else begins a new one: the question says both, the answer line says which it was
        self._confirm(
            lambda snap: (
                f"A run of {run.setting} is {run.state} at trial {panels.current_trial(snap)}. "
                f"End it and start {setting}? The agent resumes its newest unfinished run of {setting} if "
                "there is one, else begins a new run; the answer line says which. The ended run cannot "
                "be resumed."
            ),
            replace,
            keep,
        )

    def _confirm(
        self,
        question: str | Callable[[Snapshot], str],
        then: Callable[[], None],
        otherwise: Callable[[], None] = lambda: None,
    ) -> None:
        self.push_screen(ConfirmScreen(question, self.state.snapshot()), lambda yes: then() if yes else otherwise())

    def action_feedback(self, expression: str) -> None:
        self._send(f"feedback {expression}", "agent", lambda: self.link.feedback(expression) if self.link else False)

    def action_choose_setting(self) -> None:
        run = self._active_run()

        def chosen(name: str | None) -> None:
            if name is None:
                return
            self.picked = name
            if run is not None and name != run.setting:
                self.call_later(self._replace_run, run, name)  # once the picker is gone
            else:
                self._experiment("setting", name)

        snap = self.state.snapshot()
        title = (
            "Setting for the next start"
            if run is None
            else f"Setting to start next (the run of {run.setting} at trial {panels.current_trial(snap)} would end)"
        )
        current = self.picked or (snap.status.value.next_setting if snap.status else "") or self.default_setting
        definitions = snap.status.value.settings if snap.status else {}
        self.push_screen(SettingScreen(self.known_settings(snap), current, title, definitions), chosen)

    def action_calibrate(self) -> None:
        self.push_screen(CalibrationScreen(self.link, self.user))

    def action_head_override(self) -> None:
        self.push_screen(HeadOverrideScreen(self.link))
