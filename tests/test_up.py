"""`earl up --headless`: the whole rig as real processes, present on the bus, and gone after Ctrl-C."""

import os
import re
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from rig.bus import Bus
from rig.launch import SPECS
from tests.conftest import free_port, rig_overrides


def processes_with_token(token: str) -> list[int]:
    """Pids of live processes whose environment carries `token` (everything `earl up` started inherits it)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if f"EARL_UP_TEST={token}".encode() in (entry / "environ").read_bytes().split(b"\0"):
                status = (entry / "status").read_text()
                if "State:\tZ" not in status:
                    found.append(int(entry.name))
        except OSError:
            continue
    return found


def wait_for_line(path: Path, pattern: str, proc: subprocess.Popen, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        text = path.read_text() if path.exists() else ""
        if re.search(pattern, text):
            return text
        assert proc.poll() is None, f"earl up exited early:\n{text}"
        time.sleep(0.1)
    pytest.fail(f"no line matching {pattern!r} in:\n{path.read_text()}")


@pytest.mark.slow
def test_up_headless_brings_up_the_rig_and_ctrl_c_stops_everything(tmp_path):
    rig_id, port, token = f"up{uuid.uuid4().hex[:8]}", free_port(), uuid.uuid4().hex
    out = tmp_path / "up.out"
    args = [sys.executable, "-m", "rig.cli", "up", "--headless", "--log-dir", str(tmp_path / "logs"),
            *rig_overrides(rig_id, port, tmp_path / "sessions"), "--set", "agent.cap=300"]
    with open(out, "wb") as f:
        up = subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, EARL_UP_TEST=token))
    try:
        text = wait_for_line(out, r"running; Ctrl-C stops the rig", up, timeout=90)
        assert "logs in" in text  # tells the user where the logs go
        started = set(re.findall(r"started (\S+) \(pid \d+\)", text))
        assert {"router", "agent"} <= started
        assert "dashboard" not in started  # headless
        on_bus = {name for name in started if SPECS[name].on_bus}
        with Bus.connect(f"tcp/127.0.0.1:{port}", process="test", rig_id=rig_id, announce=False,
                         log_to_bus=False) as bus:
            deadline = time.monotonic() + 60
            while not on_bus <= bus.alive():
                assert time.monotonic() < deadline, f"alive: {bus.alive()}, expected {on_bus}\n{out.read_text()}"
                time.sleep(0.2)
        assert len(processes_with_token(token)) > len(started)  # earl up itself, plus each child
        # a crashed process is restarted (after a backoff) and comes back on the bus
        agent_pid = int(re.search(r"started agent \(pid (\d+)\)", text).group(1))
        os.kill(agent_pid, signal.SIGKILL)
        text = wait_for_line(out, r"agent exited with code -9; restarting in 1 s", up, timeout=30)
        text = wait_for_line(out, r"started agent \(pid (?!%d\))\d+\)" % agent_pid, up, timeout=30)
        with Bus.connect(f"tcp/127.0.0.1:{port}", process="test", rig_id=rig_id, announce=False,
                         log_to_bus=False) as bus:
            steps = []
            bus.subscribe("agent/step", steps.append)
            deadline = time.monotonic() + 60
            while not steps:
                assert time.monotonic() < deadline, "the restarted agent never stepped"
                time.sleep(0.1)
        up.send_signal(signal.SIGINT)  # Ctrl-C
        assert up.wait(timeout=60) == 0
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    assert "stopped" in out.read_text()
    deadline = time.monotonic() + 10
    while processes_with_token(token):  # no orphans
        assert time.monotonic() < deadline, f"left running: {processes_with_token(token)}"
        time.sleep(0.1)
    assert (tmp_path / "logs" / "agent.log").exists()
