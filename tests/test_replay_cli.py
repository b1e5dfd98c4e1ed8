"""`earl export` and `earl replay` as real subprocesses, and the guards between a replay and a live rig."""

import json
import queue
import subprocess
import sys
import time

import pyarrow.parquet as pq
import pytest

from rig import messages
from rig.messages import AgentStatus, AgentStep
from rig.recording.writer import RecordingWriter

STEPS = 20


def step(i: int) -> AgentStep:
    return AgentStep(
        session="s",
        setting="a",
        run=0,
        trial=1,
        step=i,
        x=1.5 + i,
        y=2.5,
        heading=3,
        cell=(1, 2),
        action=0,
        env_reward=0.0,
        social_reward=0.0,
        value=0.0,
        next_value=0.0,
        td_error=0.0,
        preferences=[0.2] * 5,
        in_social_cell=False,
        paced=False,
    )


@pytest.fixture
def recording(tmp_path):
    path = tmp_path / "s" / "recording-000.mcap"
    path.parent.mkdir()
    writer = RecordingWriter(path, metadata={"rig_id": "rig0", "session": "s", "part": "0"})
    t = time.time_ns()
    writer.write(
        "agent/status",
        messages.encode(AgentStatus(session="s", setting="a", run=0, trial=1, state="running", paced=False)),
        log_time_ns=t,
    )
    for i in range(1, STEPS + 1):
        writer.write("agent/step", messages.encode(step(i)), log_time_ns=t + i * 1_000_000)
    writer.write("cmd/experiment", b'{"schema": "cmd.experiment/1", "action": "stop"}', log_time_ns=t + 10**8)
    writer.write("face/expression", b"not json", log_time_ns=t + 10**8)
    writer.write("camera/preview", b"\xff\xd8jpeg", log_time_ns=t + 10**8)
    writer.close()
    return path


def earl(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], capture_output=True, text=True, timeout=timeout)


def connection(router, rig_id="rig0"):
    return ["--set", f"rig.connect={router}", "--set", f"rig.rig_id={rig_id}"]


def test_export_cli_writes_a_table_per_key(recording, tmp_path):
    out = tmp_path / "out"
    done = earl("export", str(recording.parent), "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert "agent/step" in done.stdout
    steps = pq.read_table(out / "agent.step.parquet")
    assert steps.column("step").to_pylist() == list(range(1, STEPS + 1))
    assert pq.read_table(out / "face.expression.parquet").column("raw").to_pylist() == [b"not json"]
    assert pq.read_table(out / "camera.preview.parquet").column("jpeg").to_pylist() == [b"\xff\xd8jpeg"]


def test_export_of_a_missing_session_names_it(tmp_path):
    done = earl("export", "no-such-session", "--out", str(tmp_path), "--set", f"rig.session_dir='{tmp_path}'")
    assert done.returncode == 2 and "no-such-session" in done.stderr


def test_replay_cli_publishes_marked_statuses_and_no_commands(recording, router, bus_factory):
    viewer = bus_factory("viewer", rig_id="past")
    got: queue.Queue = queue.Queue()
    viewer.subscribe_raw("**", lambda key, payload: got.put((key, payload)))
    done = earl("replay", str(recording), "--speed", "0", *connection(router, "rig0"), "--rig-id", "past")
    assert done.returncode == 0, done.stderr
    received = []
    deadline = time.monotonic() + 20
    while len([k for k, _ in received if k == "agent/step"]) < STEPS and time.monotonic() < deadline:
        try:
            received.append(got.get(timeout=0.5))
        except queue.Empty:
            pass
    keys = [k for k, _ in received]
    assert keys.count("agent/step") == STEPS and "cmd/experiment" not in keys
    (status,) = [json.loads(p) for k, p in received if k == "agent/status"]
    assert status["replay"] is True


def test_replay_refuses_a_rig_with_a_live_agent(recording, router, bus_factory):
    bus_factory("agent")  # holds alive/agent on rig0
    done = earl("replay", str(recording), *connection(router))
    assert done.returncode == 1 and "--rig-id rig0-replay" in done.stderr


@pytest.mark.slow
def test_the_agent_refuses_to_start_while_a_replay_plays(router, bus_factory, tmp_path):
    bus_factory("replay")  # holds alive/replay on rig0, as `earl replay` does
    agent = subprocess.run(
        [sys.executable, "-m", "processes.agent", *connection(router), "--set", f"rig.session_dir='{tmp_path}'"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert agent.returncode == 1 and "replay" in agent.stderr
    assert not [p for p in tmp_path.iterdir() if p.is_dir()]  # no session begun
