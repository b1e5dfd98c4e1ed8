"""One owner per session directory, whatever the rig id: a second rig (another id, another port) pointed at
the same `rig.session_dir` is refused at start (exit 3, naming the first rig), agent and recorder alike.

Before: locks were keyed by rig id, so the second agent resumed the first one's running session (3-43
duplicated trials in six runs) and both shared one checkpoint temp file."""

import uuid

from rig.owner import EXIT_ALREADY_RUNNING
from tests.conftest import free_port, rig_overrides, start_router, wait_for


def test_a_second_rig_on_the_same_session_dir_is_refused(spawn, tmp_path):
    sessions = tmp_path / "sessions"
    first, second = f"a{uuid.uuid4().hex[:6]}", f"b{uuid.uuid4().hex[:6]}"
    port_a, port_b = free_port(), free_port()
    start_router(spawn, first, port_a, tmp_path / "ra")
    start_router(spawn, second, port_b, tmp_path / "rb")
    limits = ["--set", "agent.cap=100", "--set", "agent.trials=400"]
    agent_a = spawn.start("agent-a", ["-m", "processes.agent", *rig_overrides(first, port_a, sessions), *limits])
    wait_for(lambda: any(sessions.glob("*/trials.jsonl")), 60, "the first rig's session")
    for name in ("agent", "recorder"):
        proc = spawn.start(f"{name}-b", ["-m", f"processes.{name}", *rig_overrides(second, port_b, sessions), *limits])
        assert proc.wait(timeout=60) == EXIT_ALREADY_RUNNING
        text = proc.log_path.read_text()
        assert f"session directory of rig {first}" in text and "rig.session_dir" in text, text
        assert "Traceback" not in text
    assert agent_a.poll() is None
    assert len([p for p in sessions.iterdir() if p.is_dir()]) == 1
