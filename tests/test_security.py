"""The router's remote endpoint: usrpwd login, and read-only analysts that cannot put anything."""

import queue
import threading
import time

import pytest

from processes.agent import AgentService
from processes.router import RouterService
from rig.bus import Bus, BusError
from rig.config import build_config
from rig.messages import (
    AgentStep,
    AgentTrial,
    EmotionState,
    ExperimentCommand,
    FaceExpression,
    FeedbackCommand,
    HeadCommand,
    encode,
)
from tests.conftest import free_port, wait_for

RIG = "sec"


@pytest.fixture
def secured(tmp_path):
    """A router with a loopback listener and a 'remote' one (also on loopback here), usrpwd required."""
    credentials = tmp_path / "users.txt"
    credentials.write_text("rig:local-secret\nanalyst:read-secret\nstranger:other-secret\n")
    local, remote = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    cfg = build_config(
        {
            "rig": {
                "rig_id": RIG,
                "connect": local,
                "user": "rig",
                "credentials_file": str(credentials),
                "session_dir": str(tmp_path / "sessions"),
            },
            "router": {"listen": local, "remote_listen": remote, "credentials_file": str(credentials)},
            "agent": {"cap": 200, "autostart": True},
        }
    )
    router = RouterService(cfg)
    router.start()
    opened: list[Bus] = []

    def connect(endpoint, process, user, password, **kwargs):
        bus = Bus.connect(
            endpoint, process=process, rig_id=RIG, user=user, password=password, log_to_bus=False, **kwargs
        )
        opened.append(bus)
        return bus

    try:
        yield cfg, local, remote, connect
    finally:
        for bus in opened:
            bus.close()
        router.close()


def test_wrong_or_missing_credentials_cannot_connect(secured):
    cfg, local, remote, connect = secured
    for endpoint in (local, remote):
        with pytest.raises(BusError, match="cannot reach"):
            connect(endpoint, "intruder", "analyst", "wrong-password", timeout=1.0)
        with pytest.raises(BusError, match="cannot reach"):
            connect(endpoint, "intruder", None, None, timeout=1.0)
    connect(remote, "analysis", "analyst", "read-secret")  # the right password works


def test_readonly_analyst_receives_but_cannot_put(secured):
    cfg, local, remote, connect = secured
    rig = connect(local, "agent", "rig", "local-secret")
    analyst = connect(remote, "analysis", "analyst", "read-secret")
    stranger = connect(remote, "stranger", "stranger", "other-secret")  # in neither user list
    stranger_pub = connect(remote, "stranger2", "stranger", "other-secret")

    reached: queue.Queue = queue.Queue()
    for key in ("cmd/**", "face/**", "agent/**", "emotion/**", "head/**"):
        rig.subscribe_raw(key, lambda k, payload: reached.put((k, payload)))
    received: queue.Queue = queue.Queue()
    analyst.subscribe("agent/step", received.put)
    stranger_got: queue.Queue = queue.Queue()
    stranger.subscribe_raw("**", lambda k, p: stranger_got.put(k))
    trials = rig.publisher("agent/trial", history=10)
    for n in range(1, 4):
        trials.put(
            encode(
                AgentTrial(
                    session="s",
                    setting="a",
                    run=0,
                    trial=n,
                    steps=n,
                    capped=False,
                    env_reward=10.0,
                    social_reward=0.0,
                    social_events=0,
                )
            )
        )

    step = AgentStep(
        session="s",
        setting="a",
        run=0,
        trial=1,
        step=1,
        x=1.0,
        y=2.0,
        heading=8,
        cell=(0, 0),
        action=0,
        env_reward=0.0,
        social_reward=0.0,
        value=0.0,
        next_value=0.0,
        td_error=0.0,
        preferences=[0.0] * 5,
        in_social_cell=False,
        paced=False,
    )
    evil = {
        "cmd/experiment": ExperimentCommand(action="stop"),
        "cmd/feedback": FeedbackCommand(expression="fear"),
        "cmd/head": HeadCommand(action="override"),
        "face/expression": FaceExpression(
            frame=1,
            capture_time=time.time(),
            latency_ms=1.0,
            face_found=True,
            intensities={"neutral": 0.0, "happy": 0.0, "fear": 1.0},
            dominant="fear",
        ),
        "agent/step": step,
        "emotion/state": EmotionState(model="evil", pleasure=1.0, arousal=1.0, dominance=1.0),
    }
    # the analyst receives live data (and the trusted control put below proves the routes are up)
    deadline = time.monotonic() + 10
    got_step = None
    while got_step is None and time.monotonic() < deadline:
        rig.publish("agent/step", step)
        for key, message in evil.items():
            analyst.publish(key, message)
            stranger_pub.publish(key, message)
        try:
            got_step = received.get(timeout=0.1)
        except queue.Empty:
            pass
    assert got_step == step
    arrived = []

    def collect(seconds: float) -> None:
        """What reaches the rig within `seconds` (the window in which a forbidden put would show)."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                arrived.append(reached.get(timeout=left))
            except queue.Empty:
                return

    for _ in range(20):  # keep trying for a while: none of it may ever arrive
        for key, message in evil.items():
            analyst.publish(key, message)
            analyst.put_raw(key, b"raw")
        collect(0.02)
    control = FeedbackCommand(expression="happy")
    trusted = connect(local, "dashboard", "rig", "local-secret")

    def control_arrived() -> bool:
        trusted.publish("cmd/feedback", control)
        collect(0.05)
        return any(k == "cmd/feedback" for k, _ in arrived)

    wait_for(control_arrived, 30, "the trusted control message", interval=0)
    collect(0.3)  # and a last window for anything the analyst sent that is still on its way
    # what reached the rig: its own steps and the trusted control message, never the analyst's puts
    keys = {k for k, _ in arrived}
    assert "cmd/feedback" in keys
    assert all(payload != b"raw" for _, payload in arrived)
    assert all(k == "agent/step" or payload == encode(control) for k, payload in arrived if k != "agent/trial")
    assert not any(k in ("face/expression", "emotion/state", "cmd/head", "cmd/experiment") for k in keys)

    # history for late joiners works for the analyst too
    history: queue.Queue = queue.Queue()
    analyst.subscribe("agent/trial", history.put, history=True)
    assert sorted(history.get(timeout=5).trial for _ in range(3)) == [1, 2, 3]
    # the analyst's liveliness token does not reach the rig: it cannot pose as a rig process
    assert "analysis" not in rig.alive()
    wait_for(lambda: {"agent", "router"} <= analyst.alive(), 30, "the rig's tokens to reach the analyst")
    # a user in neither list gets nothing at all (and, above, its puts reached nobody)
    assert stranger_got.empty()


def test_analyst_commands_never_reach_the_agent(secured):
    cfg, local, remote, connect = secured
    agent_bus = Bus.connect(cfg, process="agent", log_to_bus=False)  # logs in as rig.user from the file
    service = AgentService(cfg, agent_bus)
    thread = threading.Thread(target=service.serve, daemon=True)
    thread.start()
    try:
        analyst = connect(remote, "analysis", "analyst", "read-secret")
        status: queue.Queue = queue.Queue()
        analyst.subscribe("agent/status", status.put)
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            analyst.publish("cmd/experiment", ExperimentCommand(action="pause"))
            time.sleep(0.05)
        assert service.state == "running"
        trusted = connect(local, "dashboard", "rig", "local-secret")

        def paused() -> bool:
            trusted.publish("cmd/experiment", ExperimentCommand(action="pause"))  # until its route is up
            return service.state == "paused"

        wait_for(paused, 30, "the trusted pause", interval=0.05)
        seen = status.get(timeout=5)  # and the analyst still sees the agent's status
        assert seen.setting == cfg.agent.setting
    finally:
        service.stop()
        thread.join(timeout=10)
        service.close()
        agent_bus.close()
