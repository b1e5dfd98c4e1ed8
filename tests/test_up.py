"""`earl up --headless`: the whole rig as real processes, present on the bus, and gone after Ctrl-C."""

import os
import re
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from rig.bus import Bus
from rig.launch import SPECS
from tests.conftest import free_port, rig_overrides, wait_for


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
    def matched() -> str:
        text = path.read_text() if path.exists() else ""
        found = re.search(pattern, text)
        assert found or proc.poll() is None, f"earl up exited early:\n{text}"
        return text if found else ""

    return wait_for(matched, timeout, lambda: f"a line matching {pattern!r} in:\n{path.read_text()}")


@pytest.mark.slow
def test_up_headless_brings_up_the_rig_and_ctrl_c_stops_everything(tmp_path):
    rig_id, port, token = f"up{uuid.uuid4().hex[:8]}", free_port(), uuid.uuid4().hex
    out = tmp_path / "up.out"
    args = [
        sys.executable,
        "-m",
        "rig.cli",
        "up",
        "--headless",
        "--log-dir",
        str(tmp_path / "logs"),
        *rig_overrides(rig_id, port, tmp_path / "sessions"),
        "--set",
        "agent.cap=300",
    ]
    with open(out, "wb") as f:
        up = subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, EARL_UP_TEST=token))
    try:
        text = wait_for_line(out, r"running; Ctrl-C stops the rig", up, timeout=90)
        assert "logs in" in text  # tells the user where the logs go
        started = set(re.findall(r"started (\S+) \(pid \d+\)", text))
        assert {"router", "agent"} <= started
        assert "dashboard" not in started  # headless
        on_bus = {name for name in started if SPECS[name].on_bus}
        with Bus.connect(
            f"tcp/127.0.0.1:{port}", process="test", rig_id=rig_id, announce=False, log_to_bus=False
        ) as bus:
            wait_for(
                lambda: on_bus <= bus.alive(),
                60,
                lambda: f"{on_bus} alive (alive: {bus.alive()})\n{out.read_text()}",
                interval=0.2,
            )
        assert len(processes_with_token(token)) > len(started)  # earl up itself, plus each child
        # a crashed process is restarted (after a backoff) and comes back on the bus
        agent_pid = int(re.search(r"started agent \(pid (\d+)\)", text).group(1))
        os.kill(agent_pid, signal.SIGKILL)
        text = wait_for_line(out, r"agent exited with code -9; restarting in 1 s", up, timeout=30)
        text = wait_for_line(out, rf"started agent \(pid (?!{agent_pid}\))\d+\)", up, timeout=30)
        with Bus.connect(
            f"tcp/127.0.0.1:{port}", process="test", rig_id=rig_id, announce=False, log_to_bus=False
        ) as bus:
            steps = []
            bus.subscribe("agent/step", steps.append)
            wait_for(lambda: steps, 60, "a step of the restarted agent")
        up.send_signal(signal.SIGINT)  # Ctrl-C
        assert up.wait(timeout=60) == 0
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    assert "stopped" in out.read_text()
    wait_for(
        lambda: not processes_with_token(token),
        10,  # no orphans
        lambda: f"no process left running (left: {processes_with_token(token)})",
    )
    assert (tmp_path / "logs" / "agent.log").exists()


def test_stopping_says_so_before_it_waits(tmp_path, capsys):
    """Ctrl-C under load took 12-16 s with no word: the "stopping" line comes before any wait."""
    from rig.config import build_config
    from rig.up import Supervisor

    slow = child(
        tmp_path,
        "slow",
        "import signal, time; signal.signal(signal.SIGTERM, lambda *_: time.sleep(1)"
        " or exit(0)); print('ready', flush=True); signal.pause()",
    )
    supervisor = Supervisor([slow], build_config({}), stop_timeout=20)
    supervisor.spawn(slow)
    wait_for(lambda: "ready" in (tmp_path / "slow.log").read_text(), 30, "the child to start")
    supervisor.stop()
    err = capsys.readouterr().err
    assert "earl up: stopping slow (each stops cleanly; at most 20 s before a SIGKILL)..." in err, err
    assert err.index("stopping slow") < err.index("earl up: stopped")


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
    steady = child(tmp_path, "steady", "import signal; signal.pause()")
    supervisor = Supervisor([crashing, misconfigured, steady], build_config({}), stop_timeout=5)
    for c in supervisor.children:
        supervisor.spawn(c)
    try:
        first_pid = crashing.proc.pid

        def restarted_twice() -> bool:
            supervisor.poll()  # what `earl up`'s loop does
            return crashing.restarts >= 2

        wait_for(restarted_twice, 60, lambda: f"two restarts:\n{capsys.readouterr().err}", interval=0.05)
        assert crashing.proc.pid != first_pid
        assert crashing.backoff == 4 * BACKOFF_FIRST_S  # 1 s, then 2 s, doubling
        crashing.proc.wait(timeout=30)  # its third run, so that the log below holds three
        misconfigured.proc.wait(timeout=30)  # under load it may exit after the crasher's restarts
        supervisor.poll()  # sees the refusal (and the crasher's third exit)
        assert misconfigured.restarts == 0 and misconfigured.proc.returncode == 2
        assert supervisor.left_stopped == ["misconfigured"]
        assert steady.restarts == 0 and steady.proc.poll() is None
    finally:
        supervisor.stop()
    err = capsys.readouterr().err
    assert "crasher exited with code 1; restarting in 1 s" in err and "restarting in 2 s" in err
    assert "misconfigured refused its configuration" in err
    assert steady.proc.returncode == -signal.SIGTERM  # stopped by SIGTERM, no SIGKILL needed
    assert (tmp_path / "crasher.log").read_text().count("up") >= 3  # every run logged to the same file
