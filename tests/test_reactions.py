"""`agent/reaction`: for every step in `e`, the reading the agent used and what came of it, or why nothing."""

import queue
import time

import pytest

from processes.agent import AgentService
from rig.config import build_config
from rig.messages import AgentReaction
from tests.test_agent_process import FaceFeed, paced_step

SETTINGS = """
[non-social]
magnitude = 0.0

[early]
magnitude = 2.0
window = [1, 1000]

[late]
magnitude = 2.0
window = [900, 1000]
"""


LOOP = "tcp/127.0.0.1:7447"  # rig.connect of a service on the loopback bus (never dialled)


def service_for(router, tmp_path, bus_factory, setting: str) -> AgentService:
    settings = tmp_path / "settings.toml"
    settings.write_text(SETTINGS)
    cfg = build_config(
        {
            "rig": {"connect": router, "session_dir": str(tmp_path / "sessions")},
            "agent": {
                "cap": 200,
                "trials": 50,
                "pace_seconds": 0.01,
                "settings_file": str(settings),
                "expression_stale_seconds": 30.0,
                "autostart": False,
                "setting": setting,
            },
        }
    )
    service = AgentService(cfg, bus_factory("agent"))
    service.begin(service.setting)
    return service


def reaction_for(reactions: "queue.Queue", step, timeout: float = 5.0) -> AgentReaction:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            r = reactions.get(timeout=0.1)
        except queue.Empty:
            continue
        if (r.trial, r.step) == (step.trial, step.step):
            return r
    pytest.fail(f"no agent/reaction for trial {step.trial} step {step.step}")


def test_each_paced_step_says_which_reading_it_used_or_why_none(loop_factory, tmp_path):
    service = service_for(LOOP, tmp_path, loop_factory, "early")
    watcher = loop_factory("watcher", log_to_bus=False)
    steps: queue.Queue = queue.Queue()
    reactions: queue.Queue = queue.Queue()
    watcher.subscribe("agent/step", steps.put)
    watcher.subscribe("agent/reaction", reactions.put)
    step = paced_step(service, steps)  # no camera yet
    r = reaction_for(reactions, step)
    assert (r.outcome, r.face, r.human, r.social_reward) == ("no_reading", None, 0.0, 0.0) and r.paced
    camera = FaceFeed(loop_factory("camera"))
    try:
        for shown, outcome, reward in [
            (("happy",), "face", 2.0),
            (("fear",), "face", -2.0),
            (("happy", 100.0), "before_move", 0.0),
            (("happy", 0.0, False), "no_face", 0.0),
        ]:
            camera.show(service, *shown)
            step = paced_step(service, steps)
            r = reaction_for(reactions, step)
            assert (r.outcome, r.social_reward, step.social_reward) == (outcome, reward, reward), shown
            assert r.face is not None and r.face.dominant == shown[0] and r.session == step.session
            expected_age = shown[1] if len(shown) > 1 else 0.0
            assert abs(r.face_age_s - expected_age) < 5.0
    finally:
        camera.close()
    service.close()


@pytest.mark.parametrize("setting, outcome", [("non-social", "not_paced"), ("late", "outside_window")])
def test_unpaced_steps_in_e_say_why(loop_factory, tmp_path, setting, outcome):
    service = service_for(LOOP, tmp_path, loop_factory, setting)
    watcher = loop_factory("watcher", log_to_bus=False)
    reactions: queue.Queue = queue.Queue()
    watcher.subscribe("agent/reaction", reactions.put)
    entered: list = []
    watcher.subscribe("agent/step", lambda s: entered.append(s) if s.in_social_cell else None)
    for _ in range(50000):  # until the agent has been in `e` once
        service.step()
        if entered:
            break
    assert entered, "the agent never entered the social cell"
    r = reactions.get(timeout=10)
    assert (r.outcome, r.paced, r.face, r.social_reward) == (outcome, False, None, 0.0)
    service.close()
