"""The services on a test's clock (rig.clock.ManualClock on the loopback bus): pacing, the causal rule's
timings, status intervals and the head's command rate are decided by the clock the test moves, so
these tests say the same on a loaded machine as on a quiet one."""

import queue
import threading
from types import SimpleNamespace

import pytest

from firmware_protocol.emulator import EmulatedHead
from firmware_protocol.urlhandler.protocol_earlhead import serve
from processes.agent import AgentService
from processes.head import HeadService
from rig.clock import ManualClock
from rig.head.pad import EMOTIONS, pad_to_pose
from rig.loopback import LoopbackHub
from rig.messages import FaceExpression, FeedbackCommand
from tests.conftest import wait_for
from tests.test_agent_process import LOOP, drain_until, face, make_cfg
from tests.test_head import NO_ROUTER, emotion, head_config


@pytest.fixture
def clock():
    return ManualClock()


@pytest.fixture
def hub(clock):
    hub = LoopbackHub(clock=clock)
    yield hub
    hub.close()


# --- the clock itself -----------------------------------------------------------------------------


def test_a_wait_ends_when_the_clock_passes_its_deadline_or_its_event_is_set(clock):
    event, ended = threading.Event(), queue.Queue()
    waiter = threading.Thread(target=lambda: ended.put(clock.wait(event, 2.0)))
    waiter.start()
    assert clock.wait_until_waiting() == pytest.approx(2.0)
    clock.advance(1.5)
    assert clock.wait_until_waiting() == pytest.approx(0.5)  # still waiting: its deadline has not come
    clock.advance(0.5)
    assert ended.get(timeout=30) is False
    waiter.join()

    waiter = threading.Thread(target=lambda: ended.put(clock.wait(event, 60.0)))
    waiter.start()
    clock.wait_until_waiting()
    event.set()
    assert ended.get(timeout=30) is True
    waiter.join()
    assert clock.monotonic() == ManualClock.MONOTONIC_START + 2.0
    with pytest.raises(ValueError, match="cannot go back"):
        clock.advance(-1.0)


# --- the agent's paced step -----------------------------------------------------------------------

PACE, LAG, GRACE, STALE = 0.5, 0.1, 0.3, 0.25


def reading(clock: ManualClock, expression: str = "happy", found: bool = True) -> FaceExpression:
    """A reading whose frame was captured now, on the test's clock."""
    return face(expression, found=found, now=clock.time())


def start_paced_agent(hub, clock, tmp_path, *, camera_heard: bool = True):
    """An agent stepping on its own thread in a social setting (the camera heard once before it began,
    unless not), the buses a camera and a dashboard would use, and what the agent publishes."""
    cfg = make_cfg(
        LOOP,
        tmp_path,
        setting="early",
        pace_seconds=PACE,
        min_reaction_seconds=LAG,
        reading_grace_seconds=GRACE,
        expression_stale_seconds=STALE,
    )
    agent = AgentService(cfg, hub.bus("agent"))
    watcher, camera, dashboard = hub.bus("watcher", log_to_bus=False), hub.bus("camera"), hub.bus("dashboard")
    steps, reactions = queue.Queue(), queue.Queue()
    watcher.subscribe("agent/step", steps.put)
    watcher.subscribe("agent/reaction", reactions.put)
    if camera_heard:
        camera.publish("face/expression", reading(clock, "neutral"))
        hub.settle()
    agent.begin(agent.setting)

    def step_until_stopped() -> None:
        while not agent._stop.is_set():
            agent.step()

    stepping = threading.Thread(target=step_until_stopped, daemon=True)
    stepping.start()

    def stop() -> None:
        agent.stop()
        stepping.join(timeout=30)
        agent.close()

    return SimpleNamespace(agent=agent, camera=camera, dashboard=dashboard, steps=steps, reactions=reactions, stop=stop)


def play(paced, clock: ManualClock, hub: LoopbackHub, script) -> tuple:
    """Play `script` from the next paced move; (the provisional step, the complete one, its reaction)."""
    move = drain_until(paced.steps, lambda s: s.provisional, timeout=60)
    assert move.time == clock.time()  # the clock has not moved since the move was published
    for action, value in script:
        if action == "read":
            paced.camera.publish("face/expression", reading(clock, value or "neutral", found=value is not None))
        elif action == "key":
            paced.dashboard.publish("cmd/feedback", FeedbackCommand(expression=value, time=clock.time()))
        else:
            clock.wait_until_waiting()  # the agent has set its deadline (the pace, then the grace)
            clock.advance(value)
        hub.settle()
    done = drain_until(paced.steps, lambda s: not s.provisional and (s.trial, s.step) == (move.trial, move.step))
    reaction = drain_until(paced.reactions, lambda r: (r.trial, r.step) == (move.trial, move.step))
    return move, done, reaction


# Each case, from the move's publication: ("read", expression) the camera sends a frame captured now
# (None: no face in it); ("key", expression) the experimenter presses a feedback key; ("wait", s) the
# clock moves s seconds once the agent waits. Then what the step
# must get: its reaction's outcome, the social reward, and the age of the reading it read.
CASES = {
    "a smile during the pace": ([("wait", 0.3), ("read", "happy"), ("wait", 0.2)], "face", 2.0, 0.2),
    "fear during the pace": ([("wait", 0.4), ("read", "fear"), ("wait", 0.1)], "face", -2.0, 0.1),
    "a frame just too early": (
        [("wait", LAG / 2), ("read", "happy"), ("wait", PACE - LAG / 2), ("wait", GRACE)],
        "before_move",
        0.0,
        PACE + GRACE - LAG / 2,
    ),
    "at the shortest lag, stale by the read": (
        [("wait", LAG), ("read", "happy"), ("wait", PACE - LAG)],
        "stale",
        0.0,
        PACE - LAG,
    ),
    "a smile in the grace": ([("wait", PACE), ("wait", 0.1), ("read", "happy")], "face", 2.0, 0.0),
    "nothing after the move": ([("wait", PACE), ("wait", GRACE)], "no_fresh_reading", 0.0, PACE + GRACE),
    "no face in the frame": ([("wait", 0.3), ("read", None), ("wait", 0.2)], "no_face", 0.0, 0.2),
    "a key beats the face": ([("wait", 0.3), ("read", "happy"), ("key", "fear"), ("wait", 0.2)], "manual", -2.0, 0.2),
}


@pytest.mark.parametrize("script, outcome, social_reward, age", list(CASES.values()), ids=list(CASES))
def test_a_paced_step_is_judged_by_the_readings_times_on_the_clock(
    hub, clock, tmp_path, script, outcome, social_reward, age
):
    paced = start_paced_agent(hub, clock, tmp_path)
    try:
        move, done, reaction = play(paced, clock, hub, script)
    finally:
        paced.stop()
    assert (reaction.outcome, done.social_reward, reaction.social_reward) == (outcome, social_reward, social_reward)
    assert done.social_source == {"face": "face", "manual": "manual"}.get(outcome, "none")
    # the move was announced first: the same pose, no reward yet; the reaction says when it was made
    assert (move.x, move.y, move.social_reward) == (done.x, done.y, 0.0) and done.paced
    assert reaction.move_time == move.time and reaction.time == move.time + sum(v for a, v in script if a == "wait")
    assert reaction.face_age_s == pytest.approx(age, abs=1e-6)
    assert reaction.face_latency_s == pytest.approx(0.0, abs=1e-6)  # delivered at its capture time
    shown = [v for a, v in script if a == "read"]  # the newest reading is the one read (the first: neutral)
    assert reaction.face.dominant == ((shown[-1] or "neutral") if shown else "neutral")
    assert reaction.session == done.session == move.session


def test_a_paced_step_before_any_camera_was_heard_has_no_reading(hub, clock, tmp_path):
    paced = start_paced_agent(hub, clock, tmp_path, camera_heard=False)
    try:
        _, done, reaction = play(paced, clock, hub, [("wait", PACE), ("wait", GRACE)])
    finally:
        paced.stop()
    assert (reaction.outcome, reaction.face, reaction.face_age_s, done.social_reward) == ("no_reading", None, None, 0.0)


def test_a_key_outside_a_paced_wait_is_refused(hub, clock, tmp_path):
    paced = start_paced_agent(hub, clock, tmp_path)
    acks = queue.Queue()
    paced.dashboard.subscribe("ack/agent", acks.put)
    try:
        _, _, reaction = play(paced, clock, hub, [("key", "happy"), ("wait", PACE)])
        assert reaction.outcome == "manual"
        counted = drain_until(acks, lambda a: a.command == "cmd/feedback")
        assert counted.outcome == "applied" and "counts for the paced step" in counted.detail
    finally:
        paced.stop()
    paced.dashboard.publish("cmd/feedback", FeedbackCommand(expression="happy", time=clock.time()))
    refused = drain_until(acks, lambda a: a.command == "cmd/feedback")
    assert refused.outcome == "refused" and "not in a paced step" in refused.detail


def test_a_paced_step_never_ends_before_its_pace_however_long_the_test_takes(hub, clock, tmp_path):
    paced = start_paced_agent(hub, clock, tmp_path)
    try:
        move = drain_until(paced.steps, lambda s: s.provisional, timeout=60)
        paced.camera.publish("face/expression", reading(clock))  # captured at the move: too early to judge it
        clock.wait_until_waiting()
        clock.advance(PACE - 0.01)
        assert clock.wait_until_waiting() == pytest.approx(0.01, abs=1e-6)  # the agent waits out the last 10 ms
        hub.settle()
        assert not any(not s.provisional and s.step == move.step for s in list(paced.steps.queue))
    finally:
        paced.stop()


# --- intervals ---------------------------------------------------------------------------------------


def test_an_idle_agent_publishes_its_status_on_the_clocks_interval(hub, clock, tmp_path):
    agent = AgentService(make_cfg(LOOP, tmp_path, status_every_seconds=60.0), hub.bus("agent"))
    watcher = hub.bus("dashboard", log_to_bus=False)
    statuses = queue.Queue()
    watcher.subscribe("agent/status", statuses.put)
    serving = threading.Thread(target=agent.serve, daemon=True)
    serving.start()
    try:
        first = statuses.get(timeout=30)  # on start
        assert first.state == "idle" and first.time == clock.time()
        clock.advance(60.0)  # a minute on the clock, a moment in real time
        second = statuses.get(timeout=30)
        assert second.time - first.time == 60.0
    finally:
        agent.stop()
        serving.join(timeout=30)


def test_the_head_sends_at_most_one_command_per_period_of_the_clock(hub, clock):
    emulated = EmulatedHead()
    service = HeadService(head_config(NO_ROUTER, serve(emulated), command_hz=5.0), hub.bus("head"))
    service.start()
    stop = threading.Event()
    loop = threading.Thread(target=service.run, args=(stop,), daemon=True)
    loop.start()
    emotions = hub.bus("emotion")
    happy, afraid = pad_to_pose(*EMOTIONS["happy"]), pad_to_pose(*EMOTIONS["afraid"])
    try:
        wait_for(lambda: service.sent is not None, 30, "the head to connect and get its first pose")
        for name, pose in (("happy", happy), ("afraid", afraid)):
            emotions.publish("emotion/state", emotion(name))
            hub.settle()
            assert clock.wait_until_waiting() == pytest.approx(0.2)  # parked until the next period
            assert service.sent != pose  # no second command within a period, however long this takes
            clock.advance(0.2)
            wait_for(lambda: service.sent == pose, 30, f"the {name} pose to go in the next period")
    finally:
        stop.set()
        clock.advance(1.0)  # the loop sees the stop at the end of its period
        loop.join(timeout=30)
    assert not loop.is_alive() and emulated.applied_poses()[-1].source == "host"  # neutral on the way out
