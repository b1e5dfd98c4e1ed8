"""`agent/reaction` for the steps in `e` that are not paced: why no reading was used. The paced ones, one
case per outcome on a test's clock, are in tests/test_clock.py."""

import queue

import pytest

from processes.agent import AgentService
from rig.config import build_config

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
