"""A full disk at `rig.min_free_mb = 0` (hold on ENOSPC): the agent, its lock file and the recorder hold and
go on once space is freed, as real processes on a real (tmpfs) file system that really fills up.

Before: the hold was released at once (0 >= 0), the release's checkpoint hit ENOSPC and the agent
crash-looped, each restart failing to write its lock file; the recorder died on ENOSPC at any floor.
Needs a tmpfs mount (root); skipped where the machine cannot make one."""

import base64
import errno
import os
import queue
import signal
import subprocess
import uuid

import pytest

from rig.bus import Bus
from rig.messages import AgentStatus, LogRecord
from rig.recording.reader import read_metadata
from rig.recording.writer import part_paths
from rig.sessions_cli import main as sessions_main
from tests.conftest import free_port, rig_overrides, start_router, wait_for

DISK_MB = 8


@pytest.fixture
def small_disk(tmp_path):
    mount = tmp_path / "disk"
    mount.mkdir()
    made = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={DISK_MB}m", "tmpfs", str(mount)], capture_output=True, text=True
    )
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def fill(disk) -> int:
    """Write (more of) a filler until the file system says ENOSPC: what a process frees, the filler takes,
    as another writer on a full disk would; returns the bytes written."""
    written = 0
    with open(disk / "filler", "ab", buffering=0) as f:
        block = b"\0" * 65536
        while True:
            try:
                written += f.write(block)
            except OSError as e:
                assert e.errno == errno.ENOSPC
                return written


def test_a_full_disk_at_floor_zero_holds_every_process_and_they_go_on(small_disk, spawn, tmp_path):
    rig_id, port, sessions = f"d{uuid.uuid4().hex[:8]}", free_port(), small_disk / "sessions"
    start_router(spawn, rig_id, port, tmp_path / "router")
    shared = [*rig_overrides(rig_id, port, sessions), "--set", "rig.min_free_mb=0"]
    agent_args = ["-m", "processes.agent", *shared, "--set", "agent.cap=100", "--set", "agent.trials=2000"]
    watcher = Bus.connect(f"tcp/127.0.0.1:{port}", process="watcher", rig_id=rig_id, log_to_bus=False)
    statuses: queue.Queue = queue.Queue()
    trials: list = []
    watcher.subscribe("agent/status", statuses.put)
    watcher.subscribe("agent/trial", trials.append)
    try:
        agent = spawn.start("agent1", agent_args)
        recorder = spawn.start("recorder", ["-m", "processes.recorder", *shared, "--set", "recorder.chunk_seconds=0.2"])
        wait_for(lambda: len(trials) >= 3, 120, "three trials")
        fill(small_disk)

        def held(proc) -> bool:
            assert proc.poll() is None, proc.log_path.read_text()
            fill(small_disk)
            latest = None
            while not statuses.empty():
                latest = statuses.get()
            return isinstance(latest, AgentStatus) and latest.state == "disk-full"

        wait_for(lambda: held(agent), 60, "the agent to hold on a full disk")

        def recorder_held() -> bool:  # traffic it cannot compress away, so its next chunk must hit the disk
            assert recorder.poll() is None, recorder.log_path.read_text()
            noise = LogRecord(process="watcher", level="INFO", message=base64.b64encode(os.urandom(30_000)).decode())
            watcher.publish("log/watcher", noise)
            return "disk full" in recorder.log_path.read_text()

        wait_for(recorder_held, 60, "the recorder to hold", interval=0.1)
        for _ in range(3):  # held, not flapping: floor 0 goes on only with room to write
            wait_for(lambda: held(agent), 60, "the agent to stay held")
        assert "disk space is back" not in agent.log_path.read_text()
        # a restart while the disk is full: the lock file cannot be written, the process still comes up
        agent.send_signal(signal.SIGTERM)
        assert agent.wait(timeout=60) == 0
        fill(small_disk)
        agent = spawn.start("agent2", agent_args)
        wait_for(lambda: held(agent), 60, "the restarted agent to hold")
        done = len(trials)
        (small_disk / "filler").unlink()
        wait_for(lambda: agent.poll() is None and len(trials) >= done + 2, 120, "trials after space is back")
        wait_for(
            lambda: recorder.poll() is None and "disk space is back" in recorder.log_path.read_text(),
            60,
            "the recorder to go on",
        )
        agent.send_signal(signal.SIGTERM)
        recorder.send_signal(signal.SIGTERM)
        assert agent.wait(timeout=60) == 0 and recorder.wait(timeout=60) == 0
    finally:
        watcher.close()
    for proc in (agent, recorder):
        assert "Traceback" not in proc.log_path.read_text()
    (session,) = [p for p in sessions.iterdir() if p.is_dir()]
    gaps = [read_metadata(p) for p in part_paths(session) if "gap_dropped" in read_metadata(p)]
    assert gaps and float(gaps[0]["gap_end"]) > float(gaps[0]["gap_start"])
    assert sessions_main(["check", str(session), *shared, "--set", "agent.cap=100", "--set", "agent.trials=2000"]) == 0
