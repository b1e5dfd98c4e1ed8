"""Every command the dashboard sends is answered, and the answer reaches the screen.

A real agent (`AgentService` serving in a thread), a real camera and head service (their command handlers
only: no frames, an in-memory head) and the real dashboard under `run_test`, all on the in-process loopback
bus (rig.loopback).
Each test presses one command's key and waits for its `ack/<process>` on screen: applied with what was done,
or refused with why.
"""

import threading
import time

import pytest

from firmware_protocol.emulator import EmulatedHead
from firmware_protocol.urlhandler.protocol_earlhead import serve
from processes.agent import AgentService
from processes.camera import CameraService
from processes.head import HeadService
from rig.config import DashboardSection, build_config
from rig.dashboard.app import DashboardApp
from rig.dashboard.export import screen_text
from rig.dashboard.link import RigLink
from rig.dashboard.screens import ConfirmScreen
from rig.dashboard.state import LiveState
from rig.head.interface import SerialHead
from tests.test_agent_process import SOCIAL_SETTINGS as SETTINGS  # non-social, and early: window 1-1000

SIZE = (150, 45)
TIMEOUT = 20.0

NO_ROUTER = "tcp/127.0.0.1:1"  # the config's endpoint: unused, every service here is on the loopback bus


class RestingAgent(AgentService):
    """An agent that rests a millisecond after each step (under a thousand steps a second, as a live rig
    runs): these tests are about commands and their answers, and an unpaced agent beside the app would
    take a whole core from both for nothing."""

    def step(self) -> None:
        super().step()
        self._stop.wait(0.001)


class Rig:
    """An agent serving on the bus, and the dashboard connected to it."""

    def __init__(self, router, tmp_path, loop_factory, **agent):
        (tmp_path / "settings.toml").write_text(SETTINGS)
        self.cfg = build_config(
            {
                "rig": {"connect": router, "session_dir": str(tmp_path / "sessions")},
                # a run far longer than any test: on this bus 50 trials of the CPU kernel end within a second
                "agent": {
                    "cap": 5000,
                    "trials": 100000,
                    "pace_seconds": 0.01,
                    "settings_file": str(tmp_path / "settings.toml"),
                    "autostart": False,
                    "status_every_seconds": 0.2,
                    "setting": "non-social",
                    **agent,
                },
                "camera": {"calibration_dir": str(tmp_path / "calibration")},
            }
        )
        self.agent = RestingAgent(self.cfg, loop_factory("agent"))
        self.thread = threading.Thread(target=self.agent.serve, daemon=True)
        self.thread.start()
        state = LiveState()
        # the dashboard's own settings are the shipped ones: what it offers must come from agent/status
        self.app = DashboardApp(
            link=RigLink(loop_factory("dashboard", log_to_bus=False), state),
            state=state,
            # an answer later than 3 s (a loaded machine) is still an answer here
            config=DashboardSection(refresh_hz=5, stale_seconds=30),
            setting="non-social",
            user="ana",
        )

    def close(self):
        self.agent.stop()
        self.thread.join(timeout=10)
        self.agent.close()


@pytest.fixture
def rig(tmp_path, loop_factory):
    made = []

    def make(**agent):
        made.append(Rig(NO_ROUTER, tmp_path, loop_factory, **agent))
        return made[-1]

    yield make
    for r in made:
        r.close()


async def until_shown(pilot, *texts, press=None, timeout=TIMEOUT):
    """Wait until every text is on screen, pressing `press` (a key, or a function that sends) again each
    second: a new subscription takes a moment to be routed."""
    app = pilot.app
    deadline = time.monotonic() + timeout
    next_press = 0.0
    while True:
        text = screen_text(app)
        if all(t in text for t in texts):
            return text
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {texts} on\n{text}")
        if press is not None and time.monotonic() >= next_press:
            await pilot.press(press) if isinstance(press, str) else press()
            next_press = time.monotonic() + 1.0
        await pilot.pause(0.2)


async def ready(pilot):
    """The agent's status is shown and a command's answer has come back once (both ways routed)."""
    await until_shown(pilot, "IDLE", "setting non-social")
    await until_shown(pilot, "neutral (cmd/feedback) refused", press="n")


async def started(pilot):
    await until_shown(pilot, "start (cmd/experiment) applied", "started run 0 of non-social", "RUNNING", press="s")


async def test_start_pause_resume_and_a_second_start_are_answered(rig):
    app = rig().app
    async with app.run_test(size=SIZE) as pilot:
        await ready(pilot)
        await started(pilot)
        await pilot.press("s")
        await until_shown(pilot, "start (cmd/experiment) refused", "already running: a run of non-social")
        await pilot.press("p")
        await until_shown(pilot, "pause (cmd/experiment) applied", "paused at trial", "PAUSED")
        await pilot.press("r")
        await until_shown(pilot, "resume (cmd/experiment) applied", "resumed at trial", "RUNNING")


async def test_stop_asks_first_is_answered_and_a_resume_after_it_is_refused(rig):
    app = rig().app
    async with app.run_test(size=SIZE) as pilot:
        await ready(pilot)
        await pilot.press("x")  # nothing to end: no question, the agent says why
        await until_shown(pilot, "stop (cmd/experiment) refused", "no run to stop: the agent is idle")
        await started(pilot)
        await pilot.press("x")
        await until_shown(pilot, "End the run of non-social")
        await pilot.press("n")  # no: nothing is sent, the run goes on
        assert not isinstance(app.screen, ConfirmScreen)
        await pilot.press("x")
        await until_shown(pilot, "End the run of non-social")
        await pilot.press("y")
        await until_shown(pilot, "stop (cmd/experiment) applied", "run ended at trial", "STOPPED")
        await pilot.press("r")
        await until_shown(pilot, "resume (cmd/experiment) refused", "a stopped run is never resumed")


async def test_choosing_a_setting_is_answered_and_comes_from_the_agent(rig):
    app = rig().app
    async with app.run_test(size=SIZE) as pilot:
        await ready(pilot)
        await pilot.press("t")
        picker = await until_shown(pilot, "Setting for the next start", "early: m = 2, trials 1-1000")
        assert "b: m = 2" not in picker  # the agent's settings file, not the shipped one
        await pilot.press("down", "enter")
        await until_shown(
            pilot, "setting (cmd/experiment) applied", "the next start runs setting early", "next start: early"
        )


async def test_a_new_setting_over_a_running_run_asks_and_replaces_it(rig):
    r = rig()
    app = r.app
    async with app.run_test(size=SIZE) as pilot:
        await ready(pilot)
        await started(pilot)
        await pilot.press("t")
        await until_shown(pilot, "Setting to start next")
        await pilot.press("down", "enter")
        await until_shown(pilot, "Confirm")
        question = app.screen.question  # the words, whatever the dialog's line breaks
        assert "A run of non-social is running" in question and "End it and start early?" in question
        assert "resumes its newest unfinished run of early if there is one, else begins a new run" in question
        await pilot.press("y")
        await until_shown(pilot, "start (cmd/experiment) applied", "started run 0 of early", "setting early")
    assert [s.state for s in r.agent.session.all_in(r.cfg.rig.session_dir)] == ["stopped", "running"]


async def test_a_run_resumed_by_the_same_agent_shows_its_earlier_trials(rig):
    """An unfinished run of early (its agent went away after 3 trials); a running agent resumes it on
    `start early`: the dashboard, subscribed all along, must get the earlier trials (they were only put in
    a cache for late joiners, and its curve said "no finished trial yet")."""
    before = rig(cap=60, setting="early", autostart=True)
    deadline = time.monotonic() + 60
    while len(before.agent.records) < 3:
        assert time.monotonic() < deadline, "the first agent never finished 3 trials"
        time.sleep(0.05)
    before.close()
    before.agent.bus.close()  # its caches go with it: only the resuming agent can give the trials
    r = rig(cap=60)  # the same cap and trials as the session, or it would not be resumed
    async with r.app.run_test(size=SIZE) as pilot:
        await ready(pilot)
        # choose early while the agent is idle (a non-social run would be running, and the picker would then
        # ask to replace it), then start
        await pilot.press("t")
        await until_shown(pilot, "Setting for the next start")
        await pilot.press("down", "enter")
        await until_shown(pilot, "setting (cmd/experiment) applied", "the next start runs setting early")
        await pilot.press("s")  # once: the command path is routed (the setting was answered)
        text = await until_shown(pilot, "resumed run 0 of early at trial")
        resumed_at = int(text.split("resumed run 0 of early at trial ")[1].split()[0])
        assert resumed_at >= 4
        await until_shown(pilot, "setting early")

        def earlier_trials_shown() -> bool:
            snap = r.app.state.snapshot()
            return {1, 2, 3} <= {trial for trial, _ in snap.curve} and snap.curve_key[0] == r.agent.session.name

        deadline = time.monotonic() + TIMEOUT
        while not earlier_trials_shown():
            assert time.monotonic() < deadline, f"the resumed run's curve: {r.app.state.snapshot().curve}"
            await pilot.pause(0.2)
        assert "no finished trial yet" not in screen_text(r.app)


async def test_feedback_outside_a_paced_step_says_so(rig):
    app = rig().app
    async with app.run_test(size=SIZE) as pilot:
        await ready(pilot)
        await started(pilot)
        await pilot.press("h")
        await until_shown(
            pilot, "happy (cmd/feedback) refused", "not in a paced step: setting non-social has no social reward"
        )


async def test_feedback_in_a_paced_step_is_applied(rig):
    r = rig(setting="early", pace_seconds=3.0, cap=200)
    app = r.app
    async with app.run_test(size=SIZE) as pilot:
        await until_shown(pilot, "IDLE", "setting early")
        await until_shown(pilot, "start (cmd/experiment) applied", press="s")
        deadline = time.monotonic() + 60
        while r.agent._pacing is None:  # the agent waits in `e` for the human: now a key counts
            assert time.monotonic() < deadline, f"the agent never reached a paced step:\n{screen_text(app)}"
            await pilot.pause(0.05)
        await pilot.press("h")
        await until_shown(pilot, "happy (cmd/feedback) applied", "counts for the paced step")


async def test_calibration_commands_are_answered_in_the_wizard(rig, loop_factory):
    r = rig()
    camera = CameraService(r.cfg, loop_factory("camera"))
    camera.bus.subscribe("cmd/calibrate", camera.on_calibrate)  # the command side of camera.start()
    async with r.app.run_test(size=SIZE) as pilot:
        await ready(pilot)
        await until_shown(
            pilot,
            "cancel (cmd/calibrate) refused",
            "no calibration in progress",
            press=lambda: r.app.link.calibrate("cancel", "ana"),
        )  # routed to the camera
        await pilot.press("c", "enter")
        await until_shown(pilot, "start (cmd/calibrate) applied", "calibrating ana")
        await pilot.press("space")
        await until_shown(pilot, "capture (cmd/calibrate) applied", "capturing for ana")


async def test_head_override_is_answered_in_its_dialog(rig, loop_factory):
    r = rig()
    head = HeadService(r.cfg, loop_factory("head"), head=SerialHead(serve(EmulatedHead())))
    head.start()
    async with r.app.run_test(size=SIZE) as pilot:
        await ready(pilot)
        await until_shown(pilot, "release (cmd/head) applied", press=lambda: r.app.link.head("release"))
        await pilot.press("o", "right")
        await until_shown(pilot, "override (cmd/head) applied", "holding P +0.25")
        await pilot.press("r")
        await until_shown(pilot, "release (cmd/head) applied", "the emotion model drives the head again")


async def test_a_command_nobody_answers_is_shown_as_unanswered(loop_factory):
    state = LiveState()
    app = DashboardApp(
        link=RigLink(loop_factory("dashboard", log_to_bus=False), state),
        state=state,
        config=DashboardSection(stale_seconds=0.5),
        setting="a",
        user="ana",
    )
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("p")
        await until_shown(pilot, "no answer from agent to pause")
