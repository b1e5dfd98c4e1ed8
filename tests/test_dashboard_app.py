"""The dashboard headless (`App.run_test`) against a real Zenoh router on loopback."""

import asyncio
import itertools
import time

import zenoh

from rig import messages
from rig.config import DashboardSection
from rig.dashboard.app import DashboardApp
from rig.dashboard.export import screen_text
from rig.dashboard.link import RigLink
from rig.dashboard.screens import CalibrationScreen, HeadOverrideScreen, SettingScreen
from rig.dashboard.state import LiveState
from rig.settings import load_settings
from rig.messages import (
    AgentStatus,
    AgentStep,
    AgentTrial,
    EmotionState,
    FaceCalibration,
    FaceExpression,
    HeadState,
    LogRecord,
)

SIZE = (150, 45)
TIMEOUT = 10.0


def make_app(bus, **config) -> DashboardApp:
    state = LiveState()
    return DashboardApp(
        link=RigLink(bus, state), state=state, config=DashboardSection(**config), setting="non-social", user="ana"
    )


def step(n, trial=1, run=0, paced=False):
    return AgentStep(
        session="s1",
        setting="a",
        run=run,
        trial=trial,
        step=n,
        x=150.0,
        y=70.0,
        heading=8,
        cell=(7, 3),
        action=0,
        env_reward=0.0,
        social_reward=0.0,
        value=0.0,
        next_value=0.0,
        td_error=0.0,
        preferences=[0.0] * 5,
        in_social_cell=False,
        paced=paced,
    )


async def until(pilot, condition, timeout=TIMEOUT, what="condition"):
    """Let the app run until `condition()` holds; fail after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await pilot.pause(0.05)


async def publish_until(pilot, publish, condition, what, timeout=TIMEOUT):
    """Publish again until it shows: a fresh subscription needs a moment to be routed."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        publish()
        await pilot.pause(0.1)


class CommandTap:
    """Subscribes to `cmd/**` like the agent, camera and head do, and decodes what arrives."""

    def __init__(self, bus):
        self.got = []
        bus.subscribe_raw(
            "cmd/**", lambda key, payload: self.got.append(messages.decode(payload, messages.kind_for_key(key)))
        )

    async def routed(self, pilot, app):
        """Press n until a feedback arrives, then f once: when the f is in, no n is still on its way (one
        publisher, one key: in order), so every later command is delivered exactly once."""
        await publish_until(pilot, lambda: app.action_feedback("neutral"), lambda: self.got, "cmd routing")
        app.action_feedback("fear")
        await until(pilot, lambda: any(getattr(m, "expression", None) == "fear" for m in self.got), what="the f")
        self.got.clear()

    async def nothing_else(self, pilot, app):
        """Nothing more was sent: an f sent now arrives alone (the app's commands leave in order on one session)."""
        app.action_feedback("fear")
        await until(pilot, lambda: self.got, what="the f")
        assert [(m.schema, getattr(m, "expression", None)) for m in self.got] == [("cmd.feedback/1", "fear")]

    async def next(self, pilot, timeout=TIMEOUT):
        await until(pilot, lambda: self.got, timeout, "a command")
        return self.got.pop(0)


async def test_published_messages_appear_in_the_widgets(bus_factory):
    dash, rig = bus_factory("dashboard", log_to_bus=False), bus_factory("camera")
    app = make_app(dash)
    async with app.run_test(size=SIZE) as pilot:

        def everything():
            rig.publish(
                "agent/status",
                AgentStatus(session="s1", setting="b", run=3, trial=21, state="running", paced=True, trials_total=200),
            )
            rig.publish("agent/step", step(77, trial=21, run=3, paced=True))
            rig.publish(
                "agent/trial",
                AgentTrial(
                    session="s1",
                    setting="b",
                    run=3,
                    trial=20,
                    steps=1234,
                    capped=False,
                    env_reward=10.0,
                    social_reward=2.0,
                    social_events=3,
                ),
            )
            rig.publish(
                "face/expression",
                FaceExpression(
                    frame=5,
                    capture_time=time.time(),
                    latency_ms=17.0,
                    face_found=True,
                    intensities={"neutral": 0.1, "happy": 0.2, "fear": 0.7},
                    dominant="fear",
                ),
            )
            rig.publish("face/calibration", FaceCalibration(user="ana", file=None, stored=["neutral", "happy"]))
            rig.publish(
                "emotion/state",
                EmotionState(model="rolls", pleasure=-0.5, arousal=0.25, dominance=0.0, intensities={"distress": 0.8}),
            )
            rig.publish(
                "head/state",
                HeadState(
                    commanded={"ear_left": 0.3},
                    measured={"ear_left": 0.25},
                    eye_rgb=(10, 20, 200),
                    link="up",
                    firmware="2.1",
                ),
            )
            rig.publish("log/camera", LogRecord(process="camera", level="ERROR", message="webcam unplugged"))

        expected = [
            "RUNNING",
            "setting b",
            "run 3",
            "trial 21/200",
            "step 77",
            "PACED",
            "last: trial 20, 1234 steps",
            "fear",
            "0.70",
            "latency 17 ms",
            "stored neutral",
            "model rolls",
            "-0.50",
            "distress",
            "fw 2.1",
            "ear_left",
            "+0.30 → +0.25",
            "webcam unplugged",
            "● camera",
            "maze reference",
        ]
        missing = lambda: [e for e in expected if e not in screen_text(app)]  # noqa: E731
        try:
            await publish_until(pilot, everything, lambda: not missing(), "every panel to show its message")
        except AssertionError as e:
            raise AssertionError(f"{e}; missing {missing()} in\n{screen_text(app)}") from None
        shown = screen_text(app)
        assert "○ head not seen" in shown


async def test_keys_send_commands(bus_factory):
    dash, agent = bus_factory("dashboard", log_to_bus=False), bus_factory("agent")
    tap = CommandTap(agent)
    app = make_app(dash)
    async with app.run_test(size=SIZE) as pilot:
        await tap.routed(pilot, app)
        for key, expected in [
            ("h", ("cmd.feedback/1", "happy")),
            ("f", ("cmd.feedback/1", "fear")),
            ("n", ("cmd.feedback/1", "neutral")),
        ]:
            await pilot.press(key)
            got = await tap.next(pilot)
            assert (got.schema, got.expression) == expected
        for key, action in [("s", "start"), ("p", "pause"), ("r", "resume"), ("x", "stop")]:
            await pilot.press(key)
            got = await tap.next(pilot)
            assert got.action == action
            assert got.setting is None  # nothing picked with t: the agent starts its own next setting

        # choose setting b, then start with it: the picker lists what the agent's status offers
        offered = {name: s.as_dict() for name, s in load_settings().items()}
        idle = AgentStatus(
            session="", setting="non-social", run=0, trial=0, state="idle", paced=False, settings=offered
        )
        await publish_until(
            pilot, lambda: agent.publish("agent/status", idle), lambda: app.known_settings(), "the agent's settings"
        )
        await pilot.press("t")
        assert isinstance(app.screen, SettingScreen)
        names = list(offered)
        for _ in range(names.index("b")):
            await pilot.press("down")
        await pilot.press("enter")
        got = await tap.next(pilot)
        assert (got.action, got.setting) == ("setting", "b")
        assert not isinstance(app.screen, SettingScreen)
        await pilot.press("s")
        got = await tap.next(pilot)
        assert (got.action, got.setting) == ("start", "b")
        await until(pilot, lambda: "next start: b" in screen_text(app), what="the chosen setting shown")

        # head override: each nudge sends the new PAD, r releases
        await pilot.press("o")
        assert isinstance(app.screen, HeadOverrideScreen)
        await pilot.press("right", "right", "up", "left_square_bracket")
        sent = [await tap.next(pilot) for _ in range(4)]
        assert all(m.action == "override" for m in sent)
        assert (sent[-1].pleasure, sent[-1].arousal, sent[-1].dominance) == (0.5, 0.25, -0.25)
        await pilot.press("r")
        assert (await tap.next(pilot)).action == "release"
        await pilot.press("escape")
        assert not isinstance(app.screen, HeadOverrideScreen)
        await tap.nothing_else(pilot, app)  # nothing sent twice


async def test_calibration_wizard(bus_factory):
    dash, camera = bus_factory("dashboard", log_to_bus=False), bus_factory("camera")
    tap = CommandTap(camera)
    app = make_app(dash)
    async with app.run_test(size=SIZE) as pilot:
        await tap.routed(pilot, app)
        await pilot.press("c")
        assert isinstance(app.screen, CalibrationScreen)
        # the offered name is selected: typing replaces it; space is a character here, not a capture
        await pilot.press("b", "o", "space", "backspace", "enter")
        got = await tap.next(pilot)
        assert (got.schema, got.action, got.user) == ("cmd.calibrate/1", "start", "bo")

        def prompting():
            camera.publish(
                "face/calibration",
                FaceCalibration(
                    user="bo",
                    file=None,
                    active=True,
                    prompt="Look happy and press space",
                    expression="happy",
                    progress=0.5,
                    stored=["neutral"],
                ),
            )

        # wait for all of it: a taller text is laid out a frame after it is set
        await publish_until(
            pilot,
            prompting,
            lambda: all(part in screen_text(app) for part in ("Look happy and press space", "capturing happy", "50%")),
            "prompt and progress",
        )

        await pilot.press("space")
        got = await tap.next(pilot)
        assert (got.action, got.user) == ("capture", "bo")
        await pilot.press("h")  # the wizard's screen has no feedback key: nothing is sent
        await pilot.press("escape")
        got = await tap.next(pilot)
        assert (got.action, got.user) == ("cancel", "bo")
        assert not isinstance(app.screen, CalibrationScreen)
        await tap.nothing_else(pilot, app)


async def test_finished_calibration_closes_without_cancel(bus_factory):
    dash, camera = bus_factory("dashboard", log_to_bus=False), bus_factory("camera")
    tap = CommandTap(camera)
    app = make_app(dash)
    async with app.run_test(size=SIZE) as pilot:
        await tap.routed(pilot, app)
        await pilot.press("c", "enter")
        assert (await tap.next(pilot)).action == "start"

        def done():
            camera.publish(
                "face/calibration",
                FaceCalibration(user="ana", file="/cal/ana.json", active=False, stored=["neutral", "happy", "fear"]),
            )

        await publish_until(
            pilot,
            done,
            lambda: "calibration finished" in screen_text(app) and "/cal/ana.json" in screen_text(app),
            "result",
        )
        await pilot.press("escape")
        await tap.nothing_else(pilot, app)


async def test_malformed_payloads_do_not_crash_it(bus_factory):
    dash, rig = bus_factory("dashboard", log_to_bus=False), bus_factory("scripts")
    tap = CommandTap(rig)
    app = make_app(dash)
    garbage = [
        b"",
        b"not json",
        b"{}",
        b"[1,2,3]",
        b"\xff\xfe\x00",
        b'{"schema":"agent.step/1","run":"x"}',
        b'{"schema":"head.state/1"}',
        b"{" * 10_000,
    ]
    keys = list(messages.KEYS) + ["log/camera"]
    async with app.run_test(size=SIZE) as pilot:
        await tap.routed(pilot, app)
        for key in keys:
            for payload in garbage:
                rig.put_raw(key, payload)

        def good():
            rig.publish("agent/step", step(4242))

        await publish_until(pilot, good, lambda: "step 4242" in screen_text(app), "a good step after garbage")
        # images are sent best-effort (dropped under congestion, like the camera's): repeat until seen
        await publish_until(
            pilot,
            lambda: rig.publish_image("camera/preview", b"\xff\xd8 this is no jpeg"),
            lambda: "not a decodable JPEG" in screen_text(app),
            "preview note",
        )
        assert app.is_running
        await pilot.press("h")
        assert (await tap.next(pilot)).expression == "happy"


async def test_a_burst_of_steps_keeps_it_responsive(bus_factory):
    dash, agent = bus_factory("dashboard", log_to_bus=False), bus_factory("agent")
    tap = CommandTap(agent)
    app = make_app(dash)
    # BLOCK so that none of the 5,000 is dropped by the sender: the test checks the receiving side
    publisher = agent.session.declare_publisher(
        agent.key("agent/step"), congestion_control=zenoh.CongestionControl.BLOCK
    )
    payloads = [messages.encode(step(n)) for n in range(1, 5001)]
    async with app.run_test(size=SIZE) as pilot:
        await tap.routed(pilot, app)
        await publish_until(
            pilot, lambda: publisher.put(payloads[0]), lambda: app.state.snapshot().steps_received > 0, "step routing"
        )
        before = app.state.snapshot().steps_received
        refreshes = app.refreshes

        def burst():
            for payload in payloads:
                publisher.put(payload)

        await asyncio.to_thread(burst)
        await until(pilot, lambda: app.state.snapshot().steps_received >= before + 5000, what="all 5,000 steps")
        await until(pilot, lambda: "step 5000 (trial 1)" in screen_text(app), what="the last step on screen")
        # far fewer redraws than messages: steps are sampled, never queued into the UI
        assert app.refreshes - refreshes < 5000
        await pilot.press("f")
        assert (await tap.next(pilot)).expression == "fear"
    publisher.undeclare()


async def test_late_joiner_gets_the_curve_so_far(bus_factory):
    agent = bus_factory("agent")
    trials = agent.publisher("agent/trial", history=200)
    for n in range(1, 8):
        trials.put(
            messages.encode(
                AgentTrial(
                    session="s1",
                    setting="a",
                    run=0,
                    trial=n,
                    steps=1000 - n,
                    capped=False,
                    env_reward=10.0,
                    social_reward=0.0,
                    social_events=0,
                    time=float(n),
                )
            )
        )
    dash = bus_factory("dashboard", log_to_bus=False)
    app = make_app(dash)
    async with app.run_test(size=SIZE) as pilot:
        await until(pilot, lambda: "last: trial 7, 993 steps" in screen_text(app), what="the cached trials")
        assert len(app.state.snapshot().curve) == 7


async def test_processes_coming_and_going(bus_factory):
    dash = bus_factory("dashboard", log_to_bus=False)
    app = make_app(dash)
    async with app.run_test(size=SIZE) as pilot:
        head = bus_factory("head")
        await until(pilot, lambda: "● head" in screen_text(app), what="head alive")
        head.close()
        await until(pilot, lambda: "○ head gone" in screen_text(app), what="head gone")


async def test_stale_values_show_their_age(bus_factory):
    dash, camera = bus_factory("dashboard", log_to_bus=False), bus_factory("camera")
    app = make_app(dash, stale_seconds=0.5)
    async with app.run_test(size=SIZE) as pilot:

        def face():
            camera.publish(
                "face/expression",
                FaceExpression(
                    frame=1,
                    capture_time=time.time(),
                    latency_ms=5.0,
                    face_found=False,
                    intensities={"neutral": 1.0, "happy": 0.0, "fear": 0.0},
                    dominant="neutral",
                ),
            )

        await publish_until(pilot, face, lambda: "NO FACE" in screen_text(app), "a face reading")
        # the reading stays on screen, with its growing age, once nothing new arrives
        await until(
            pilot, lambda: app.state.now() - app.state.snapshot().expression.received > 1.0, what="the reading to age"
        )

        def face_line() -> str:
            return next(line for line in screen_text(app).splitlines() if "Observer's face" in line)

        await until(pilot, lambda: "<1s ago" not in face_line(), what="the shown age to pass 1 s")
        assert "s ago" in face_line()


async def test_an_answer_stored_before_the_send_returns_is_shown(bus_factory):
    """On a loaded machine the agent's ack can arrive (on a Zenoh thread) before the dashboard's send has
    returned: it answers the command, not an older one. A clock that ticks on every reading makes the
    order of the two stamps certain."""
    ticks = itertools.count()
    state = LiveState(clock=lambda: float(next(ticks)))

    class AnsweredAtOnce(RigLink):
        def send(self, suffix, message):
            ok = super().send(suffix, message)
            state.on_ack(
                messages.CommandAck(
                    process="agent",
                    command=suffix,
                    action=message.action,
                    outcome="applied",
                    detail="paused at trial 3",
                    time=messages.now(),
                )
            )
            return ok

    app = DashboardApp(
        link=AnsweredAtOnce(bus_factory("dashboard"), state),
        state=state,
        config=DashboardSection(),
        setting="non-social",
        user="ana",
    )
    async with app.run_test(size=SIZE) as pilot:
        app.action_experiment("pause")
        await until(pilot, lambda: "pause (cmd/experiment) applied" in screen_text(app), what="the answer")
        assert "no answer" not in screen_text(app) and "waiting for agent" not in screen_text(app)
