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


def child(tmp_path, name: str, code: str):
    from rig.launch import ProcessSpec
    from rig.up import Child
    spec = ProcessSpec(name, f"earl-{name}", f"x.{name}:main")
    return Child(spec, [sys.executable, "-c", code], tmp_path / f"{name}.log")


def test_supervisor_restarts_crashes_with_backoff_but_not_config_errors(tmp_path, capsys):
    from rig.config import build_config
    from rig.up import BACKOFF_FIRST_S, Supervisor
    crashing = child(tmp_path, "crasher", "import sys; print('up'); sys.exit(1)")
    misconfigured = child(tmp_path, "misconfigured", "import sys; sys.exit(2)")
    steady = child(tmp_path, "steady", "import time; time.sleep(60)")
    supervisor = Supervisor([crashing, misconfigured, steady], build_config({}), stop_timeout=5)
    for c in supervisor.children:
        supervisor.spawn(c)
    try:
        first_pid = crashing.proc.pid
        deadline = time.monotonic() + 30
        while crashing.restarts < 2:
            assert time.monotonic() < deadline, capsys.readouterr().err
            supervisor.poll()
            time.sleep(0.05)
        assert crashing.proc.pid != first_pid
        assert crashing.backoff == 4 * BACKOFF_FIRST_S  # 1 s, then 2 s, doubling
        assert misconfigured.restarts == 0 and misconfigured.proc.returncode == 2
        assert steady.restarts == 0 and steady.proc.poll() is None
        crashing.proc.wait(timeout=30)  # its third run, so that the log below holds three
    finally:
        supervisor.stop()
    err = capsys.readouterr().err
    assert "crasher exited with code 1; restarting in 1 s" in err and "restarting in 2 s" in err
    assert "misconfigured refused its configuration" in err
    assert steady.proc.returncode == -signal.SIGTERM  # stopped by SIGTERM, no SIGKILL needed
    assert (tmp_path / "crasher.log").read_text().count("up") >= 3  # every run logged to the same file
