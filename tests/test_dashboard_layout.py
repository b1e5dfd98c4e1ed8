"""The dashboard at the terminal sizes people have: 80x24, 120x40, 200x50 (`App.run_test(size=...)`).

At every size the footer (with `q quit`), the maze, the learning curve and the process list must be on the
first screen; below `WIDE` the other panels are pages behind keys 2-4.
"""

import pytest

from rig.dashboard.app import DashboardApp, MainScreen, layout_for
from rig.dashboard.key_hints import KeyHints
from rig.dashboard.panels import HEAD_LEGEND, PACED_CUE, PAD_LEGEND
from rig.messages import CommandAck
from tests.test_dashboard_snapshot import make_app, settled_text

SIZES = [(80, 24), (120, 40), (200, 50)]
LONG_ANSWER = (
    "nothing to resume: the agent is stopped; a stopped run is never resumed, start begins a new one "
    "of the setting shown as next start"
)

FIRST_SCREEN = {
    "footer": "q quit",
    "maze": "████",
    "maze title": "reference",
    "curve": "steps per trial",
    "curve axis": "trial",
    "process list": "● agent",
    "a gone process": "○ head gone",
    "the run": "RUNNING",
    "the maze's legend": "b start e social F food",
}


@pytest.mark.parametrize("size", [(80, 24), (120, 40), (200, 50)])
async def test_the_first_screen_shows_the_footer_maze_curve_and_processes(size):
    app = make_app()
    async with app.run_test(size=size) as pilot:
        text = await settled_text(pilot)
        missing = [what for what, shown in FIRST_SCREEN.items() if shown not in text]
        assert not missing, f"at {size} the screen lacks {missing}:\n{text}"
        footer = footer_lines(app, text)[0]
        assert footer.lstrip().startswith("q quit"), f"quit is not first in the footer: {footer!r}"


def footer_lines(app: DashboardApp, text: str) -> list[str]:
    return text.splitlines()[-app.screen.query_one(KeyHints).size.height :]


def flat(text: str) -> str:
    return " ".join(text.split())


@pytest.mark.parametrize("size", SIZES)
async def test_a_paced_step_shows_the_cue_the_maze_title_every_key_and_the_whole_answer(size):
    app = make_app()  # a paced moment of setting a
    app.state.on_ack(
        CommandAck(process="agent", command="cmd/experiment", action="resume", outcome="refused", detail=LONG_ANSWER)
    )
    async with app.run_test(size=size) as pilot:
        text = await settled_text(pilot)
        lines = text.splitlines()
        assert PACED_CUE in lines[0], f"at {size} the status line lacks the paced cue: {lines[0]!r}"
        maze_top = next(line for line in lines if "╭─" in line and "reference" in line)
        assert "PACED" in maze_top, f"at {size} the maze's title lacks PACED: {maze_top!r}"
        footer = flat("\n".join(footer_lines(app, text)))
        main = app.screen
        assert isinstance(main, MainScreen)
        keys = [
            f"{b.key} {b.description}"
            for b in main.BINDINGS
            if b.action != "page" and not (b.action.startswith("page(") and not main.layout_now.paged)
        ]
        hidden = [key for key in keys if key not in footer]
        assert not hidden, f"at {size} the footer hides {hidden}: {footer!r}"
        assert LONG_ANSWER in flat("\n".join(lines[1:4])), f"at {size} the answer is cut:\n{text}"


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize(
    "key, hint", [("t", "↑/↓ choose, enter select, escape back"), ("x", "y: yes · n or escape: no")]
)
async def test_the_dialogs_key_hints_show_at_every_size(size, key, hint):
    app = make_app()
    async with app.run_test(size=size) as pilot:
        await settled_text(pilot)
        await pilot.press(key)
        text = await settled_text(pilot)
        assert hint in text, f"at {size} the dialog of {key} lacks its key hint:\n{text}"


async def test_a_small_terminal_pages_the_other_panels():
    app = make_app()
    async with app.run_test(size=(80, 24)) as pilot:
        first = await settled_text(pilot)
        assert "Observer's face" not in first and "1 rig" in first
        for key, shown in [
            ("2", "Observer's face"),
            ("2", "camera preview"),
            ("3", "Agent's emotion"),
            ("3", "Head"),
            ("4", "Warnings and errors"),
            ("1", "steps per trial"),
        ]:
            await pilot.press(key)
            text = await settled_text(pilot)
            assert shown in text, f"page {key} lacks {shown!r}:\n{text}"
            assert "q quit" in footer_lines(app, text)[0]
        await pilot.resize_terminal(200, 50)
        wide = await settled_text(pilot)
        assert all(p in wide for p in ("Observer's face", "Agent's emotion", "Warnings and errors", "● agent"))
        assert "1 rig" not in wide  # no page keys where there are no pages


def test_layout_thresholds():
    assert layout_for(80, 24).paged and layout_for(80, 24).small_maze
    assert layout_for(120, 40).paged and not layout_for(120, 40).small_maze
    assert not layout_for(200, 50).paged


@pytest.mark.parametrize("key", ["q", "ctrl+c"])
async def test_q_and_ctrl_c_quit(key):
    app: DashboardApp = make_app()
    async with app.run_test(size=(80, 24)) as pilot:
        await settled_text(pilot)
        await pilot.press(key)
        await pilot.pause()
        assert app.return_code is not None or not app.is_running, f"{key} did not quit the dashboard"


async def test_l_switches_the_curve_to_a_log_axis():
    app = make_app()
    async with app.run_test(size=(120, 40)) as pilot:
        linear = await settled_text(pilot)
        assert "linear (l)" in linear and "5,000" in linear
        await pilot.press("l")
        log = await settled_text(pilot)
        assert "log (l)" in log and "1,000" in log and "500" in log


@pytest.mark.parametrize("size", SIZES)
async def test_the_panels_say_what_their_letters_and_numbers_mean(size):
    """P/A/D, the head's two numbers, e/b/F and the picker's m were never explained on screen."""
    app = make_app()
    async with app.run_test(size=size) as pilot:
        text = await settled_text(pilot)
        if app.screen.layout_now.paged:
            await pilot.press("3")
            text = await settled_text(pilot)
        assert PAD_LEGEND in text and HEAD_LEGEND in text, text
        await pilot.press("1", "t")
        picker = flat(await settled_text(pilot))
        assert "m: the social reward, +m for a happy face and -m for fear" in picker, picker
