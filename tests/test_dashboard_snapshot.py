"""Golden-text snapshots of the main screens, from fixed data and a fixed clock (nothing volatile to mask).

The dashboard runs offline here (no bus): the state is filled directly, so every run renders the same.
Regenerate after an intended change with `EARL_UPDATE_SNAPSHOTS=1 .venv/bin/python -m pytest
tests/test_dashboard_snapshot.py` and review the diff. (The screenshot in docs/ comes from the live rig:
`bench/dashboard_screenshot.py`.)
"""

import os
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from rig.config import DashboardSection
from rig.dashboard.app import DashboardApp
from rig.dashboard.export import screen_text
from rig.dashboard.reference import load_reference
from rig.dashboard.screens import CalibrationScreen, HeadOverrideScreen, SettingScreen
from rig.dashboard.state import LiveState
from rig.settings import load_settings
from rig.messages import (
    AgentReaction,
    AgentStatus,
    AgentStep,
    AgentTrial,
    EmotionState,
    FaceCalibration,
    FaceExpression,
    HeadState,
    LogRecord,
)

SNAPSHOTS = Path(__file__).with_name("snapshots")
UPDATE = os.environ.get("EARL_UPDATE_SNAPSHOTS") == "1"
SIZE = (150, 45)


class FixedClock:
    def __init__(self, t: float) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def rig_moment(clock: FixedClock) -> LiveState:
    """A plausible moment of a live run in setting a: trial 23, the agent paced in the social cell."""
    state = LiveState(clock=clock)
    settings = {name: s.as_dict() for name, s in load_settings().items()}  # what the agent sends
    state.on_status(
        AgentStatus(
            session="2026-12-14T01",
            setting="a",
            run=2,
            trial=23,
            state="running",
            paced=True,
            trials_total=200,
            time=5.0,
            definition=settings["a"],
            settings=settings,
        )
    )
    state.on_step(
        AgentStep(
            session="2026-12-14T01",
            setting="a",
            run=2,
            trial=23,
            step=140,
            x=72.0,
            y=66.0,
            heading=8,
            cell=(3, 3),
            action=1,
            env_reward=0.0,
            social_reward=0.5,
            social_source="face",
            value=1.2,
            next_value=1.3,
            td_error=0.1,
            preferences=[0.1, 0.2, 0.0, 0.3, 0.1],
            in_social_cell=True,
            paced=True,
        )
    )
    for n in range(1, 23):
        steps = 5000 if n == 2 else int(2600 - 90 * n + 300 * np.sin(n))
        state.on_trial(
            AgentTrial(
                session="2026-12-14T01",
                setting="a",
                run=2,
                trial=n,
                steps=steps,
                capped=n == 2,
                env_reward=10.0,
                social_reward=0.0,
                social_events=0,
            )
        )
    state.on_expression(
        FaceExpression(
            frame=901,
            capture_time=1.0,
            latency_ms=14.0,
            face_found=True,
            intensities={"neutral": 0.2, "happy": 0.7, "fear": 0.1},
            dominant="happy",
            confidence=8 / 9,
        )
    )
    for step, outcome in enumerate(["face"] * 6 + ["no_fresh_reading"], 134):
        state.on_reaction(
            AgentReaction(
                session="2026-12-14T01",
                run=2,
                trial=23,
                step=step,
                paced=True,
                outcome=outcome,
                human=1.0,
                social_reward=0.5,
            )
        )
    state.on_calibration(
        FaceCalibration(
            user="ana", file="~/.local/share/earl/calibration/ana.json", stored=["neutral", "happy", "fear"]
        )
    )
    state.on_emotion(
        EmotionState(
            model="tdrl",
            pleasure=0.4,
            arousal=-0.2,
            dominance=0.1,
            intensities={"joy": 0.6, "hope": 0.3, "fear": 0.1, "distress": 0.0},
        )
    )
    state.on_head(
        HeadState(
            commanded={"eyes": 0.1, "ear_left": 0.5, "ear_right": 0.5, "lips": 0.3},
            measured={"eyes": 0.1, "ear_left": 0.45, "ear_right": 0.5, "lips": 0.28},
            eye_rgb=(255, 200, 0),
            link="up",
            firmware="1.2.0",
        )
    )
    state.on_log(LogRecord(process="camera", level="WARNING", message="only 8 of 9 stickers found"))
    state.on_log(LogRecord(process="head", level="ERROR", message="no ack for seq 41; resent"))
    for name in ("agent", "camera", "emotion"):
        state.on_alive(name, True)
    state.on_alive("head", False)
    image = np.full((120, 160, 3), 40, np.uint8)
    cv2.circle(image, (80, 60), 45, (150, 180, 220), -1)
    state.on_preview(cv2.imencode(".jpg", image)[1].tobytes())
    clock.t += 0.5  # everything half a second old
    return state


def make_app() -> DashboardApp:
    clock = FixedClock(1000.0)
    return DashboardApp(link=None, state=rig_moment(clock), config=DashboardSection(), setting="a", user="ana")


async def settled_text(pilot) -> str:
    """The screen once two captures in a row agree (a changed text is laid out a frame later)."""
    app = pilot.app
    previous = None
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        app.refresh_from_state()
        await pilot.pause()
        text = screen_text(app)
        if text == previous:
            return text
        previous = text
    raise AssertionError("the screen never settled")


def check(name: str, text: str, app: DashboardApp) -> None:
    golden = SNAPSHOTS / f"{name}.txt"
    if UPDATE:
        golden.write_text(text)
    if not golden.is_file():
        pytest.fail(f"no golden file {golden}; create it with EARL_UPDATE_SNAPSHOTS=1")
    assert text == golden.read_text(), f"screen differs from {golden} (EARL_UPDATE_SNAPSHOTS=1 to accept)"


async def test_main_screen():
    app = make_app()
    async with app.run_test(size=SIZE) as pilot:
        text = await settled_text(pilot)
        check("main", text, app)


async def test_setting_screen():
    app = make_app()
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("t")
        assert isinstance(app.screen, SettingScreen)
        check("setting", await settled_text(pilot), app)


async def test_calibration_screen():
    app = make_app()
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("c", "enter")
        assert isinstance(app.screen, CalibrationScreen)
        app.state.on_calibration(
            FaceCalibration(
                user="ana",
                file=None,
                stored=["neutral"],
                active=True,
                prompt="Smile (happy) and press space",
                expression="happy",
                progress=0.4,
            )
        )
        check("calibration", await settled_text(pilot), app)


async def test_head_override_screen():
    app = make_app()
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("o", "right", "up", "up")
        assert isinstance(app.screen, HeadOverrideScreen)
        check("head_override", await settled_text(pilot), app)


async def test_a_small_terminal_still_shows_the_essentials():
    app = make_app()
    async with app.run_test(size=(80, 24)) as pilot:
        text = await settled_text(pilot)
        assert "RUNNING" in text and "PACED maze reference" in text  # the half-size maze: PACED first
        await pilot.resize_terminal(200, 60)
        assert "Warnings and errors" in await settled_text(pilot)


async def test_reference_curve_is_drawn_behind_the_run(tmp_path):
    rows = [f"non-social,{run},{t},{3000 - 10 * t + run}" for run in range(3) for t in range(1, 41)]
    (tmp_path / "trials.csv").write_text("setting,run,trial,steps\n" + "\n".join(rows) + "\n")
    app = make_app()
    app.reference = load_reference(tmp_path)
    async with app.run_test(size=SIZE) as pilot:
        text = await settled_text(pilot)
        assert "non-social mean of 3 runs from" in text


async def test_a_broken_reference_is_a_note_on_screen(tmp_path):
    (tmp_path / "trials.csv").write_text("this is not,the expected\nheader,at all\n")
    app = make_app()
    app.reference = load_reference(tmp_path)
    async with app.run_test(size=SIZE) as pilot:
        assert "reference unavailable" in await settled_text(pilot)
