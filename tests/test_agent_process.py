"""The live agent: as real subprocesses behind a real router, and in-process on the loopback bus (rig.loopback)."""

import json
import logging
import os
import queue
import signal
import threading
import time
import uuid

import pytest

from processes.agent import AgentService
from rig.agent.core import run_seed
from rig.agent.variants import VARIANTS
from rig import messages
from rig.bus import Bus
from rig.config import build_config
from rig.messages import (
    AgentStatus,
    AgentStep,
    EmotionState,
    ExperimentCommand,
    FaceExpression,
    LogRecord,
)
from rig.session import Session
from tests.conftest import free_port, rig_overrides, start_router, wait_for

SOCIAL_SETTINGS = """
[non-social]
magnitude = 0.0

[early]
magnitude = 2.0
window = [1, 1000]
"""


LOOP = "tcp/127.0.0.1:7447"  # rig.connect of a service on the loopback bus (never dialled)


def drain_until(q: "queue.Queue", predicate, timeout: float = 20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            item = q.get(timeout=max(0.01, deadline - time.monotonic()))
        except queue.Empty:
            break
        if predicate(item):
            return item
    pytest.fail("the expected message never arrived")


def agent_args(rig_id, port, sessions, *extra):
    return [
        "-m",
        "processes.agent",
        *rig_overrides(rig_id, port, sessions),
        "--set",
        "agent.cap=150",
        "--set",
        "agent.trials=400",
        *extra,
    ]


@pytest.mark.slow
def test_steps_trials_and_resume_after_kill9(spawn, tmp_path):
    rig_id, port, sessions = f"t{uuid.uuid4().hex[:8]}", free_port(), tmp_path / "sessions"
    start_router(spawn, rig_id, port, sessions)
    watcher = Bus.connect(f"tcp/127.0.0.1:{port}", process="test", rig_id=rig_id, log_to_bus=False)
    try:
        steps: queue.Queue = queue.Queue()
        trials: queue.Queue = queue.Queue()
        watcher.subscribe("agent/step", steps.put)
        watcher.subscribe("agent/trial", trials.put)
        agent = spawn.start("agent1", agent_args(rig_id, port, sessions))
        first = drain_until(steps, lambda s: True)
        assert isinstance(first, AgentStep) and first.trial >= 1 and 0 <= first.heading < 16
        seen = {}
        while len(seen) < 4:
            t = drain_until(trials, lambda t: True)
            seen[t.trial] = t
        agent.send_signal(signal.SIGKILL)
        agent.wait()
        (session_dir,) = [p for p in sessions.iterdir() if p.is_dir()]
        before = [json.loads(line) for line in (session_dir / "trials.jsonl").read_text().splitlines()]
        assert [r["trial"] for r in before] == list(range(1, len(before) + 1))
        assert set(seen) <= {r["trial"] for r in before}  # everything published was on disk first

        restarted = time.time()
        spawn.start("agent2", agent_args(rig_id, port, sessions))
        resumed = drain_until(steps, lambda s: s.time > restarted)
        assert resumed.session == session_dir.name
        assert resumed.trial == len(before) + 1  # continues at the first unfinished trial
        # a late joiner gets the whole run from the restarted agent's history cache
        late = Bus.connect(f"tcp/127.0.0.1:{port}", process="late", rig_id=rig_id, log_to_bus=False)
        try:
            history: queue.Queue = queue.Queue()
            late.subscribe("agent/trial", history.put, history=True)
            got = {}
            while not set(range(1, len(before) + 3)) <= set(got):
                t = drain_until(history, lambda t: True)
                got[t.trial] = t
        finally:
            late.close()
        for row in before:  # the finished trials before the kill are kept, unchanged
            assert got[row["trial"]].steps == row["steps"] and got[row["trial"]].session == session_dir.name
        assert len([p for p in sessions.iterdir() if p.is_dir()]) == 1
    finally:
        watcher.close()
    rows = [json.loads(line) for line in (session_dir / "trials.jsonl").read_text().splitlines()]
    numbers = [r["trial"] for r in rows]
    assert numbers == list(range(1, len(rows) + 1))  # no trial lost or duplicated


@pytest.mark.slow
def test_malformed_messages_on_every_subscribed_key_are_survived_and_logged(spawn, tmp_path):
    rig_id, port, sessions = f"t{uuid.uuid4().hex[:8]}", free_port(), tmp_path / "sessions"
    start_router(spawn, rig_id, port, sessions)
    bus = Bus.connect(f"tcp/127.0.0.1:{port}", process="test", rig_id=rig_id, log_to_bus=False)
    try:
        logs: queue.Queue = queue.Queue()
        steps: queue.Queue = queue.Queue()
        acks: queue.Queue = queue.Queue()
        bus.subscribe("log/agent", logs.put)
        bus.subscribe("agent/step", steps.put)
        bus.subscribe("ack/agent", acks.put)
        agent = spawn.start("agent", agent_args(rig_id, port, sessions))
        drain_until(steps, lambda s: True)
        keys = ["cmd/experiment", "cmd/feedback", "face/expression", "emotion/state"]
        bad = [
            b"not json",
            b"[1, 2]",
            b"\xff\xfe",
            b"{}",
            b'{"schema": "cmd.experiment/1", "action": 7}',
            b'{"schema": "face.expression/1", "frame": "x", "dominant": "angry"}',
            b'{"schema": "emotion.state/1", "model": 1, "pleasure": "high"}',
            b'{"schema": "cmd.feedback/1", "expression": "angry"}',
        ]
        warned = set()
        deadline = time.monotonic() + 20
        while warned != set(keys) and time.monotonic() < deadline:
            for key in keys:
                for payload in bad:
                    bus.put_raw(key, payload)
            try:
                record = logs.get(timeout=0.5)
            except queue.Empty:
                continue
            assert isinstance(record, LogRecord) and record.level == "WARNING"
            warned |= {k for k in keys if record.message.startswith(k) and "malformed" in record.message}
        assert warned == set(keys)
        # a well-typed but meaningless command is refused with a clear answer, not a crash
        bus.publish("cmd/experiment", ExperimentCommand(action="start", setting="no-such-setting"))
        drain_until(acks, lambda a: a.outcome == "refused" and "unknown setting 'no-such-setting'" in a.detail)
        while not steps.empty():
            steps.get_nowait()
        drain_until(steps, lambda s: True)  # still stepping
        assert agent.poll() is None
    finally:
        bus.close()
    assert "malformed" in agent.log_path.read_text()


# --- in-process: commands, social reward, pacing, sessions --------------------------------------------


def make_cfg(router, tmp_path, **agent):
    settings = tmp_path / "settings.toml"
    settings.write_text(SOCIAL_SETTINGS)
    agent_section = {
        "cap": 200,
        "trials": 50,
        "pace_seconds": 0.01,
        "settings_file": str(settings),
        "expression_stale_seconds": 2.0,
        "autostart": False,
        **agent,
    }
    return build_config({"rig": {"connect": router, "session_dir": str(tmp_path / "sessions")}, "agent": agent_section})


def face(expression: str, age: float = 0.0, found: bool = True, now: float | None = None) -> FaceExpression:
    """A reading of `expression` whose frame was captured `age` s before `now` (default: the machine's clock)."""
    intensities = {e: (1.0 if e == expression else 0.0) for e in messages.EXPRESSIONS}
    return FaceExpression(
        frame=1,
        capture_time=(time.time() if now is None else now) - age,
        latency_ms=5.0,
        face_found=found,
        intensities=intensities,
        dominant=expression,
    )


def deliver(sender: Bus, key: str, message, service: AgentService, attribute: str, timeout: float = 30.0):
    """Publish until the service has stored it (routing a new subscription takes a moment)."""

    def stored() -> bool:
        sender.publish(key, message)
        with service._lock:
            got = getattr(service, attribute)
        return got is not None and (got == message or (isinstance(got, tuple) and got[0] == message))

    wait_for(stored, timeout, f"{key} to reach the agent")


def test_unpaced_outside_the_window_and_non_social(loop_factory, tmp_path):
    cfg = make_cfg(LOOP, tmp_path, setting="non-social")
    service = AgentService(cfg, loop_factory("agent"))
    watcher = loop_factory("dashboard", log_to_bus=False)
    steps: queue.Queue = queue.Queue()
    watcher.subscribe("agent/step", steps.put)
    service.begin(service.setting)
    camera = loop_factory("camera")
    wait_for(
        lambda: camera.publish("face/expression", face("happy")) or service.faces.latest is not None,
        30,
        "face/expression to reach the agent",
    )
    for _ in range(1500):
        service.step()
    got = []
    deadline = time.monotonic() + 5
    while len(got) < 1500 and time.monotonic() < deadline:
        try:
            got.append(steps.get(timeout=0.5))
        except queue.Empty:
            pass
    assert len(got) == 1500
    assert any(s.in_social_cell for s in got)  # it went through `e` ...
    assert not any(s.paced or s.provisional or s.social_reward for s in got)  # ... and nobody judged it


def test_commands_pause_resume_stop_and_setting(loop_factory, tmp_path):
    cfg = make_cfg(LOOP, tmp_path, setting="non-social", autostart=True, status_every_seconds=0.2)
    service = AgentService(cfg, loop_factory("agent"))
    control, watcher = loop_factory("dashboard"), loop_factory("watcher", log_to_bus=False)
    status: queue.Queue = queue.Queue()
    steps: queue.Queue = queue.Queue()
    watcher.subscribe("agent/status", status.put)
    watcher.subscribe("agent/step", steps.put)
    thread = threading.Thread(target=service.serve, daemon=True)
    thread.start()
    try:
        drain_until(status, lambda s: s.state == "running")

        def command(action, setting=None, expect=None):
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                control.publish("cmd/experiment", ExperimentCommand(action=action, setting=setting))
                try:
                    return drain_until(status, expect, timeout=0.5)
                except pytest.fail.Exception:
                    continue
            pytest.fail(f"{action} had no effect")

        paused = command("pause", expect=lambda s: s.state == "paused")
        with pytest.raises(queue.Empty):  # paused: steps still in flight were stamped before the status, then none
            while True:
                assert steps.get(timeout=0.5).time <= paused.time, "a step after the pause"
        command("resume", expect=lambda s: s.state == "running")
        steps.get(timeout=5)
        # choosing a setting while a run is on is refused (it would silently end the run)
        command("setting", "early", expect=lambda s: s.state == "running")
        assert service.setting.name == "non-social"
        first_session = service.session
        command("stop", expect=lambda s: s.state == "stopped")
        assert Session.all_in(cfg.rig.session_dir)[0].state == "stopped"
        result = command("start", "early", expect=lambda s: s.state == "running" and s.setting == "early")
        assert result.session != first_session.name
        sessions = Session.all_in(cfg.rig.session_dir)
        assert [s.info.setting for s in sessions] == ["non-social", "early"]
    finally:
        service.stop()
        thread.join(timeout=10)
        service.close()
    assert not thread.is_alive()


def test_emotion_feedback_reaches_the_learner(loop_factory, tmp_path):
    """With emotion.as_meta_parameter on, a received emotion/state changes the learner's scales."""
    cfg = build_config(
        {
            "rig": {"connect": LOOP, "session_dir": str(tmp_path / "s")},
            "agent": {"autostart": False, "cap": 100},
            "emotion": {"as_meta_parameter": "beta", "meta_parameter_scale": 0.5, "as_intrinsic_reward": True},
        }
    )
    service = AgentService(cfg, loop_factory("agent"))
    service.begin(service.setting)
    state = EmotionState(model="tdrl", pleasure=0.8, arousal=0.0, dominance=0.0)
    deliver(loop_factory("emotion"), "emotion/state", state, service, "_emotion")
    service.step()
    from rig.agent import cpu_kernel  # the live agent's learner runs the CPU kernel: beta's scale is a parameter

    assert float(service.live.runner.params[0, cpu_kernel.P_BETA_SCALE]) == pytest.approx(1.4)
    assert service.emotion_feedback().extra_reward == pytest.approx(0.1 * 0.8)


def test_corrupt_checkpoint_falls_back_then_starts_new_session(loop_factory, tmp_path, caplog):
    cfg = make_cfg(LOOP, tmp_path, setting="non-social", cap=50)
    service = AgentService(cfg, loop_factory("agent"))
    service.begin(service.setting)
    while len(service.records) < 3:
        service.step()
    session = service.session  # left as after a kill -9 at the end of trial 3
    # newest checkpoint torn: resume from the previous one (one trial older; that trial runs again)
    data = session.checkpoint_path.read_bytes()
    session.checkpoint_path.write_bytes(data[: len(data) // 2])
    again = AgentService(cfg, loop_factory("agent2"))
    with caplog.at_level(logging.WARNING):
        again.begin(again.setting)
    assert again.session.path == session.path
    assert len(again.records) == 2
    assert [r["trial"] for r in again.session.read_trials()] == [1, 2]
    assert (session.path / "trials.superseded.jsonl").exists()
    # both checkpoints unreadable: refused, kept as they were, and a new session starts beside it
    for path in (session.checkpoint_path, session.previous_checkpoint_path):
        path.write_bytes(b"garbage")
    third = AgentService(cfg, loop_factory("agent3"))
    with caplog.at_level(logging.ERROR):
        third.begin(third.setting)
    assert third.session.path != session.path
    assert session.checkpoint_path.read_bytes() == b"garbage"
    states = {s.path: s.state for s in Session.all_in(cfg.rig.session_dir)}
    assert states[session.path] == "refused"
    assert any("cannot resume" in r.getMessage() for r in caplog.records)


def test_new_flag_does_not_resume(loop_factory, tmp_path):
    cfg = make_cfg(LOOP, tmp_path, setting="non-social", cap=50, seed=7)
    service = AgentService(cfg, loop_factory("agent"))
    service.begin(service.setting)
    while not service.records:
        service.step()
    service.close()
    fresh = AgentService(cfg, loop_factory("agent2"), new_session=True)
    fresh.begin(fresh.setting)
    assert fresh.session.path != service.session.path and fresh.session.info.run == 1
    assert fresh.session.info.seed == run_seed(7, 1) == 7 * 1_000_003 + 1  # earl reproduce's seed of run 1
    meta = json.loads((fresh.session.path / "session.json").read_text())["info"]
    assert meta["variant"] == "default" and meta["variant_switches"] == VARIANTS["default"].switches()
    assert not fresh.records


def test_status_history_for_late_joiners(loop_factory, tmp_path):
    cfg = make_cfg(LOOP, tmp_path)
    service = AgentService(cfg, loop_factory("agent"))
    service.begin(service.setting)
    late = loop_factory("dashboard", log_to_bus=False)
    got: queue.Queue = queue.Queue()
    late.subscribe("agent/status", got.put, history=True)
    status = got.get(timeout=5)
    assert isinstance(status, AgentStatus) and status.state == "running" and status.session == service.session.name


def test_sigterm_checkpoints_mid_trial(spawn, tmp_path):
    rig_id, port, sessions = f"t{uuid.uuid4().hex[:8]}", free_port(), tmp_path / "sessions"
    start_router(spawn, rig_id, port, sessions)
    bus = Bus.connect(f"tcp/127.0.0.1:{port}", process="test", rig_id=rig_id, log_to_bus=False)
    try:
        steps: queue.Queue = queue.Queue()
        bus.subscribe("agent/step", steps.put)
        agent = spawn.start("agent", agent_args(rig_id, port, sessions, "--set", "agent.cap=100000"))
        drain_until(steps, lambda s: s.step > 50)
        agent.send_signal(signal.SIGTERM)
        assert agent.wait(timeout=20) == 0
    finally:
        bus.close()
    (session_dir,) = [p for p in sessions.iterdir() if p.is_dir()]  # lock files (rig.owner) are beside them
    session = Session.all_in(sessions)[0]
    state = session.load_checkpoint()
    assert state["live"]["kernel"] is not None and state["live"]["format"] == "cpu-kernel"
    assert "checkpointed session" in agent.log_path.read_text()
    assert os.path.getsize(session_dir / "trials.jsonl") == 0  # no trial finished at this cap


def test_a_readable_checkpoint_that_does_not_fit_is_refused(loop_factory, tmp_path):
    cfg = make_cfg(LOOP, tmp_path, setting="non-social", cap=50)
    service = AgentService(cfg, loop_factory("agent"))
    service.begin(service.setting)
    while not service.records:
        service.step()
    old = service.session
    bad = {"format": "earl.agent.checkpoint/1", "live": {"engine": "not a learner"}, "records": []}
    old.save_checkpoint(bad)
    resumed = AgentService(cfg, loop_factory("agent1"))
    resumed.begin(resumed.setting)  # the previous checkpoint (trial 1 done) fits: the resume falls back to it
    assert resumed.session.path == old.path and len(resumed.records) == 1
    old.save_checkpoint(bad)
    old.save_checkpoint(bad)  # now neither file fits
    again = AgentService(cfg, loop_factory("agent2"))
    again.begin(again.setting)
    assert again.session.path != old.path and not again.records
    assert {s.path: s.state for s in Session.all_in(cfg.rig.session_dir)}[old.path] == "refused"


def test_a_setting_the_live_engine_cannot_run_is_refused_not_a_crash(loop_factory, tmp_path):
    """The credit channel runs on the CPU engine only: the live agent refuses it at start, on a command and in
    `earl check`, naming why, instead of dying in its learner."""
    from processes.agent import check
    from rig.messages import ExperimentCommand

    cfg = build_config(
        {"rig": {"connect": LOOP, "session_dir": str(tmp_path / "sessions")}, "agent": {"autostart": False, "cap": 50}}
    )
    service = AgentService(cfg, loop_factory("agent"))
    for action in ("start", "setting"):
        refused, _ = service._apply(ExperimentCommand(action=action, setting="c-credit-bias"))
        assert refused is not None and "credit" in refused and "CPU engine" in refused
    assert service.state == "idle" and service.setting.name == "non-social"
    (problem,) = check(build_config({"agent": {"setting": "a-credit"}}))
    assert problem.startswith("config key agent.setting:") and "credit" in problem
    service.close()
