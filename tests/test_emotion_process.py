"""The emotion process: its service logic on the in-process loopback bus, the real `earl-emotion` over a real
router on loopback."""

import os
import queue
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from processes.emotion import EmotionService, sanitized
from rig.emotion import Emotion, RollsModel, TDRLModel, Transition, create_model
from rig.messages import AgentStep, EmotionState
from tests.conftest import wait_for

ROOT = Path(__file__).resolve().parents[1]


def agent_step(run: int, trial: int, step: int, **values) -> AgentStep:
    fields = dict(env_reward=0.0, social_reward=0.0, value=0.0, next_value=0.0, td_error=0.0, done=False)
    fields.update(values)
    return AgentStep(
        session="test",
        setting="a",
        run=run,
        trial=trial,
        step=step,
        x=0.0,
        y=0.0,
        heading=8,
        cell=(0, 0),
        action=0,
        preferences=[0.0] * 5,
        in_social_cell=False,
        paced=False,
        **fields,
    )


# A run's opening: a happy face in the social cell, leaving it, a fearful face, then the food.
SEQUENCE = [
    agent_step(1, 1, 1, value=1.0, next_value=1.2, td_error=0.188),
    agent_step(1, 1, 2, social_reward=2.0, value=1.2, next_value=1.5, td_error=2.285),
    agent_step(1, 1, 3, value=1.5, next_value=1.0, td_error=-0.51),
    agent_step(1, 1, 4, social_reward=-2.0, value=1.0, next_value=-0.5, td_error=-3.495),
    agent_step(1, 1, 5, value=-0.5, next_value=4.0, td_error=4.46),
    agent_step(1, 1, 6, env_reward=10.0, value=4.0, next_value=0.0, td_error=6.0, done=True),
    agent_step(1, 2, 1),
]


def probe_until_routed(agent, states: "queue.Queue", run: int = 0) -> None:
    """Publish throw-away steps of run `run` until their states come back (subscriptions are routed)."""
    for n in range(1, 200):
        agent.publish("agent/step", agent_step(run, 1, n, td_error=1.0))
        try:
            while True:
                state = states.get(timeout=0.05)
                if state.run == run and state.step > 0:
                    return
        except queue.Empty:
            continue
    pytest.fail("the emotion service never answered")


def drain_run(states: "queue.Queue", run: int, count: int, timeout: float = 5.0) -> list[EmotionState]:
    got = []
    while len(got) < count:
        state = states.get(timeout=timeout)
        if state.run == run:
            got.append(state)
    return got


@pytest.mark.parametrize("name, model_class", [("rolls", RollsModel), ("tdrl", TDRLModel)])
def test_service_publishes_the_models_emotion_and_resets_per_run(loop_factory, name, model_class):
    service = EmotionService(loop_factory("emotion"), create_model(name), name)
    service.start()
    agent, head = loop_factory("agent"), loop_factory("head")
    states: queue.Queue = queue.Queue()
    head.subscribe("emotion/state", states.put)
    probe_until_routed(agent, states)  # run 0 leaves the model excited: run 1 must start from neutral
    for step in SEQUENCE:
        agent.publish("agent/step", step)
    received = drain_run(states, 1, len(SEQUENCE))

    local = model_class()
    expected = [local.step(Transition.from_step(s)) for s in SEQUENCE]
    for state, want, step in zip(received, expected, SEQUENCE):
        assert (state.model, state.trial, state.step) == (name, step.trial, step.step)
        assert (state.pleasure, state.arousal, state.dominance) == pytest.approx(want.pad)
        assert state.intensities == pytest.approx(dict(want.intensities))
    felt = "pleasure" if name == "rolls" else "joy"
    assert received[5].intensities[felt] > received[4].intensities[felt]  # the food
    assert received[5].pleasure > received[4].pleasure


def test_service_skips_provisional_steps(loop_factory):
    service = EmotionService(loop_factory("emotion"), create_model("tdrl"), "tdrl")
    service.start()
    agent, head = loop_factory("agent"), loop_factory("head")
    states: queue.Queue = queue.Queue()
    head.subscribe("emotion/state", states.put)
    probe_until_routed(agent, states)
    steps_before = service.steps
    # A paced step: first provisional (no TD error yet), then complete.
    agent.publish("agent/step", agent_step(4, 1, 1, value=2.0, provisional=True))
    agent.publish("agent/step", agent_step(4, 1, 1, value=2.0, next_value=3.0, social_reward=2.0, td_error=2.97))
    agent.publish("agent/step", agent_step(4, 1, 2, value=3.0, next_value=3.0, td_error=-0.03))
    first, second = drain_run(states, 4, 2)
    assert (first.step, second.step) == (1, 2)
    want = TDRLModel()
    want.step(Transition(value=2.0, next_value=3.0, social_reward=2.0, td_error=2.97))
    assert (first.pleasure, first.arousal, first.dominance) == pytest.approx(want.emotion().pad)
    assert service.steps == steps_before + 2


def test_service_survives_malformed_and_extreme_steps(loop_factory):
    service = EmotionService(loop_factory("emotion"), create_model("rolls"), "rolls")
    service.start()
    agent, head = loop_factory("agent"), loop_factory("head")
    states: queue.Queue = queue.Queue()
    head.subscribe("emotion/state", states.put)
    probe_until_routed(agent, states)
    for payload in (b"not json", b"{}", b'{"schema":"agent.step/1","run":"x"}', b"\xff"):
        agent.put_raw("agent/step", payload)
    agent.publish(
        "agent/step",
        agent_step(2, 1, 1, env_reward=1e308, social_reward=1e308, value=-1e308, next_value=-1e308, td_error=1e308),
    )
    (state,) = drain_run(states, 2, 1)
    assert all(-1.0 <= axis <= 1.0 for axis in (state.pleasure, state.arousal, state.dominance))
    assert service.failures == 0


class Explodes:
    """A broken plug-in: raises on every other step, and returns out-of-range values otherwise."""

    def __init__(self) -> None:
        self.calls = 0

    def reset(self) -> None:
        pass

    def step(self, transition: Transition) -> Emotion:
        self.calls += 1
        if self.calls % 2 == 0:
            raise RuntimeError("boom")
        return Emotion(5.0, float("nan"), -3.0, {"rage": 7.0})


def test_service_contains_a_broken_model(loop_factory, caplog):
    service = EmotionService(loop_factory("emotion"), Explodes(), "explodes")
    service.start()
    agent, head = loop_factory("agent"), loop_factory("head")
    states: queue.Queue = queue.Queue()
    head.subscribe("emotion/state", states.put)
    probe_until_routed(agent, states)
    for n in range(1, 5):
        agent.publish("agent/step", agent_step(3, 1, n))
    (a, b) = drain_run(states, 3, 2)  # two of the four raised, two were clamped
    for state in (a, b):
        assert (state.pleasure, state.arousal, state.dominance) == (1.0, 0.0, -1.0)
        assert state.intensities == {"rage": 1.0}
    assert service.failures >= 2
    assert any("failed" in r.getMessage() or "clamped" in r.getMessage() for r in caplog.records)


def test_sanitized_reports_whether_it_clamped():
    fine = Emotion(0.5, -0.5, 0.0, {"joy": 0.3})
    assert sanitized(fine) == (fine, False)
    assert sanitized(Emotion(2.0, 0.0, 0.0, {}))[1]


def test_earl_emotion_process_end_to_end(router, bus_factory):
    """The real console-script module as a subprocess: answers steps, shows up alive, stops on SIGTERM."""
    head = bus_factory("head")
    states: queue.Queue = queue.Queue()
    head.subscribe("emotion/state", states.put, history=True)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "processes.emotion",
            "--set",
            f'rig.connect="{router}"',
            "--set",
            'emotion.model="tdrl"',
            "--set",
            "emotion.params={decay=0.5}",
        ],
        cwd=ROOT,
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        neutral = states.get(timeout=20)  # the cached neutral state, delivered to us as a late joiner
        assert (neutral.model, neutral.pleasure, neutral.step) == ("tdrl", 0.0, 0)
        wait_for(lambda: "emotion" in head.alive(), 30, "the emotion process's token")
        agent = bus_factory("agent")
        probe_until_routed(agent, states)
        agent.publish("agent/step", agent_step(1, 1, 1, td_error=1.0))
        agent.publish("agent/step", agent_step(1, 1, 2))
        first, second = drain_run(states, 1, 2)
        assert second.intensities["joy"] == pytest.approx(0.5 * first.intensities["joy"])
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(timeout=10)
        finally:
            proc.kill()
        err = proc.stderr.read()
    assert rc == 0, err
    assert "stopping after" in err


def test_earl_emotion_refuses_an_unknown_model():
    done = subprocess.run(
        [sys.executable, "-m", "processes.emotion", "--set", 'emotion.model="nope"'],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "emotion.model" in done.stderr and "rolls" in done.stderr and "tdrl" in done.stderr
