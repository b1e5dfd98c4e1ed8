"""One rig, one owner: the lifecycle faults of issue 10, each reproduced with real processes.

1 a second rig start is refused; 2, 3, 9 bad values stop everything at start with exit 2 and the key;
4 signal storms and `kill -9` of `earl up`; 5 the head goes neutral before the emulator stops;
6 a torn trials.csv is repaired; 7 a disk below the floor holds the run; 8 re-sent history is not live.
"""

import os
import queue
import re
import signal
import socket
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from rig.bus import Bus
from rig.check import main as check_main
from rig.sessions_cli import main as sessions_main
from rig.messages import TRIAL_ROW_FIELDS, AgentStatus, CommandAck, ExperimentCommand, LogRecord
from rig.session import Session, SessionInfo
from tests.conftest import free_port, rig_overrides, start_router, wait_for
from tests.test_agent_process import agent_args, drain_until
from tests.test_up import child, processes_with_token, wait_for_line

EARL = [sys.executable, "-m", "rig.cli"]


def earl(*args, timeout=120, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([*EARL, *args], capture_output=True, text=True, timeout=timeout, env=env)


def start_up(tmp_path, rig_id, port, token, only, name="up"):
    out = tmp_path / f"{name}.out"
    args = [
        *EARL,
        "up",
        "--headless",
        "--log-dir",
        str(tmp_path / "logs"),
        "--only",
        only,
        *rig_overrides(rig_id, port, tmp_path / "sessions"),
    ]
    with open(out, "wb") as f:
        proc = subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, EARL_UP_TEST=token))
    return proc, out


def wait_alive(port, rig_id, names, timeout=90):
    with Bus.connect(f"tcp/127.0.0.1:{port}", process="test", rig_id=rig_id, announce=False, log_to_bus=False) as bus:
        wait_for(
            lambda: set(names) <= bus.alive(),
            timeout,
            lambda: f"{sorted(names)} alive (alive: {bus.alive()})",
            interval=0.2,
        )


def no_processes_left(token, timeout=20):
    wait_for(
        lambda: not processes_with_token(token),
        timeout,
        lambda: f"no process left running (left: {processes_with_token(token)})",
    )


# --- item 1 (and 5, earl stop): one owner --------------------------------------------------------


@pytest.mark.slow
def test_a_second_rig_is_refused_and_earl_stop_stops_head_before_emulator(tmp_path):
    rig_id, port, token = f"own{uuid.uuid4().hex[:6]}", free_port(), uuid.uuid4().hex
    up, out = start_up(tmp_path, rig_id, port, token, "head-emulator,head,agent")
    overrides = rig_overrides(rig_id, port, tmp_path / "sessions")
    try:
        wait_for_line(out, r"running; Ctrl-C stops the rig", up, timeout=90)
        wait_alive(port, rig_id, {"router", "head", "agent"})
        # a second `earl up` in the same folder: refused, naming what runs and how to stop it
        second = earl("up", "--headless", "--log-dir", str(tmp_path / "logs2"), *overrides)
        assert second.returncode == 3, second.stderr
        assert "already up" in second.stderr and "earl stop" in second.stderr
        assert re.search(r"agent \(pid \d+, started by earl up", second.stderr)
        assert not (tmp_path / "logs2").exists()  # nothing was started
        # the processes one by one (what a systemd unit would start beside it): refused too
        agent = subprocess.run(
            [sys.executable, "-m", "processes.agent", *overrides], capture_output=True, text=True, timeout=120
        )
        assert agent.returncode == 3 and "already has a running agent" in agent.stderr, agent.stderr
        router = subprocess.run(
            [sys.executable, "-m", "processes.router", *overrides], capture_output=True, text=True, timeout=60
        )
        assert router.returncode == 3, router.stderr
        assert len([p for p in (tmp_path / "sessions").iterdir() if p.is_dir()]) == 1  # one session only
        # `earl stop` stops it cleanly, the head reaching neutral while the emulator still runs
        stopped = earl("stop", *overrides)
        assert stopped.returncode == 0, stopped.stdout + stopped.stderr
        assert up.wait(timeout=60) == 0
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    no_processes_left(token)
    head = (tmp_path / "logs" / "head.log").read_text()
    emulator = (tmp_path / "logs" / "head-emulator.log").read_text()
    neutral_at = re.search(r"^(\S+ \S+) INFO earl.head: head to neutral", head, re.M).group(1)
    emulator_stop_at = re.search(r"^(\S+ \S+) INFO earl.service: stopping", emulator, re.M).group(1)
    assert neutral_at < emulator_stop_at  # same clock, same format: the strings sort by time
    assert "did not stop" not in out.read_text()


@pytest.mark.slow
def test_a_leftover_router_is_named_and_earl_up_refuses(spawn, tmp_path):
    rig_id, port, sessions = f"own{uuid.uuid4().hex[:6]}", free_port(), tmp_path / "sessions"
    start_router(spawn, rig_id, port, sessions)
    other = earl(
        "up",
        "--headless",
        "--log-dir",
        str(tmp_path / "logs"),
        "--only",
        "emotion",
        *rig_overrides(rig_id, port, sessions),
    )
    assert other.returncode == 3, other.stderr
    assert "router (pid" in other.stderr and f"alive there for rig {rig_id}: router" in other.stderr


# --- items 2, 3, 9: bad values ---------------------------------------------------------------------


def test_bad_values_stop_everything_at_start_with_exit_2_naming_each_key(tmp_path, capsys):
    rig_id, port = f"cfg{uuid.uuid4().hex[:6]}", free_port()
    binary_maze = tmp_path / "maze.bin"
    binary_maze.write_bytes(bytes(range(256)))
    credentials = tmp_path / "credentials"
    credentials.write_text("rig:secret\nanalyst:pw\n")
    bad = [
        "agent.setting=z",
        "emotion.model=foo",
        "agent.variant=fancy",
        f"agent.maze={binary_maze}",
        "router.readonly_users=[]",
        f'router.remote_listen="tcp/127.0.0.1:{free_port()}"',
        f"router.credentials_file={credentials}",
    ]
    flags = [*rig_overrides(rig_id, port, tmp_path / "sessions"), *[a for b in bad for a in ("--set", b)]]
    up = earl("up", "--headless", "--log-dir", str(tmp_path / "logs"), *flags)
    assert up.returncode == 2, up.stderr
    for key in ("agent.setting", "emotion.model", "agent.variant", "agent.maze", "router.readonly_users"):
        assert f"config key {key}:" in up.stderr, up.stderr
    assert "Traceback" not in up.stderr and "nothing was started" in up.stderr
    assert not (tmp_path / "logs").exists() and not (tmp_path / "sessions").exists()  # no session left
    assert check_main(flags) == 2  # `earl check` alone: the same lines
    assert capsys.readouterr().err.count("config key") == up.stderr.count("config key")
    # each process alone says the same, exit 2 (systemd's RestartPreventExitStatus), no traceback
    for module, key in (("processes.agent", "agent.variant"), ("processes.router", "router.readonly_users")):
        alone = subprocess.run([sys.executable, "-m", module, *flags], capture_output=True, text=True, timeout=120)
        assert alone.returncode == 2 and f"config key {key}:" in alone.stderr, alone.stderr
        assert "Traceback" not in alone.stderr
    assert not (tmp_path / "sessions").exists()
    assert check_main(rig_overrides(rig_id, port, tmp_path / "sessions")) == 0


def test_earl_check_names_a_login_the_processes_could_not_use(tmp_path, capsys):
    rig_id, port = f"cfg{uuid.uuid4().hex[:6]}", free_port()
    credentials = tmp_path / "credentials"
    flags = [
        *rig_overrides(rig_id, port, tmp_path / "sessions"),
        "--set",
        "rig.user='rig'",
        "--set",
        f"rig.credentials_file='{credentials}'",
    ]
    assert check_main(flags) == 2  # no such file
    assert f"config key rig.credentials_file: cannot read credentials file {credentials}" in capsys.readouterr().err
    credentials.write_text("analyst:pw\n")
    assert check_main(flags) == 2
    assert f"config key rig.credentials_file: {credentials} has no line for user 'rig'" in capsys.readouterr().err
    credentials.write_text("analyst:pw\nrig:secret\n")
    assert check_main(flags) == 0


# --- item 4: signal storms, kill -9 of earl up -------------------------------------------------------


@pytest.mark.parametrize("module", ["processes.emotion", "processes.head"])
def test_a_storm_of_sigterm_and_sigint_stops_a_process_cleanly(spawn, router, tmp_path, module):
    port = int(router.rsplit(":", 1)[1])
    notify = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(notify))
    sock.settimeout(60)
    proc = spawn.start(
        "proc",
        ["-m", module, *rig_overrides("rig0", port, tmp_path / "sessions")],
        env=dict(os.environ, NOTIFY_SOCKET=str(notify)),
    )
    try:
        assert sock.recv(64) == b"READY=1"  # systemd readiness (Type=notify), once it serves
    finally:
        sock.close()
    for i in range(40):
        try:
            os.kill(proc.pid, signal.SIGTERM if i % 2 == 0 else signal.SIGINT)
        except ProcessLookupError:
            break
    assert proc.wait(timeout=20) == 0, proc.log_path.read_text()
    assert "Traceback" not in proc.log_path.read_text()


@pytest.mark.slow
def test_kill_9_of_earl_up_leaves_no_process_behind(tmp_path):
    rig_id, port, token = f"k9{uuid.uuid4().hex[:6]}", free_port(), uuid.uuid4().hex
    up, out = start_up(tmp_path, rig_id, port, token, "head-emulator,head,emotion")
    try:
        wait_for_line(out, r"running; Ctrl-C stops the rig", up, timeout=90)
        wait_alive(port, rig_id, {"router", "head", "emotion"})
        assert len(processes_with_token(token)) == 5  # earl up and its four children
        up.kill()
        up.wait()
        no_processes_left(token)
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    assert not Path(f"/tmp/earl-{rig_id}-head").exists()  # the emulator removed its own link


# --- item 6: a torn trials.csv ---------------------------------------------------------------------


def rows(n):
    return [
        {
            "session": "s",
            "setting": "non-social",
            "run": 0,
            "trial": t,
            "steps": 10 + t,
            "capped": False,
            "env_reward": 1.0,
            "social_reward": 0.0,
            "social_events": 0,
            "manual_events": 0,
            "time": 1.5 + t,
        }
        for t in range(1, n + 1)
    ]


def test_a_torn_csv_is_found_and_repaired_against_the_jsonl(tmp_path, capsys):
    info = SessionInfo(setting="non-social", base_seed=0, variant="default", maze="reference", trials=20, cap=50)
    session = Session.create(tmp_path / "sessions", info, "")
    for row in rows(16):
        session.append_trial(row)
    csv_path = session.path / "trials.csv"
    os.truncate(csv_path, csv_path.stat().st_size - 30)  # kill -9 mid-line, as the issue did it
    check = earl("sessions", "check", str(session.path))
    assert check.returncode == 1 and "trials.csv" in check.stdout, check.stdout
    assert sessions_main(["--set", f"rig.session_dir={tmp_path / 'sessions'}"]) == 0
    assert re.search(r"interrupted \(resumable\) +16/20", capsys.readouterr().out)  # its agent was killed
    repair = earl("sessions", "repair", str(session.path))
    assert repair.returncode == 0 and "repaired" in repair.stdout, repair.stdout
    assert sessions_main(["check", str(session.path)]) == 0
    lines = csv_path.read_text().splitlines()
    assert len(lines) == 17 and all(line.count(",") == len(TRIAL_ROW_FIELDS) - 1 for line in lines)
    # the agent's resume makes the same repair: a row appended after it is whole
    os.truncate(csv_path, csv_path.stat().st_size - 30)
    assert session.reconcile_trials(rows(16)) == set()
    session.append_trial(rows(17)[-1])
    assert session.verify(rows(17)) == []


# --- item 7: the disk floor ------------------------------------------------------------------------


def test_a_disk_below_the_floor_holds_the_agent_with_a_fatal_status_and_no_crash(spawn, tmp_path):
    rig_id, port, sessions = f"df{uuid.uuid4().hex[:6]}", free_port(), tmp_path / "sessions"
    start_router(spawn, rig_id, port, sessions)
    with Bus.connect(f"tcp/127.0.0.1:{port}", process="test", rig_id=rig_id, log_to_bus=False) as bus:
        statuses: queue.Queue = queue.Queue()
        logs: queue.Queue = queue.Queue()
        bus.subscribe("agent/status", statuses.put)
        bus.subscribe("log/agent", logs.put, kind=LogRecord)
        agent = spawn.start("agent", agent_args(rig_id, port, sessions, "--set", "rig.min_free_mb=1000000000"))
        drain_until(statuses, lambda s: isinstance(s, AgentStatus) and s.state == "disk-full", timeout=60)
        record = drain_until(logs, lambda r: r.level == "ERROR")
        assert "disk full" in record.message and "rig.min_free_mb" in record.message
        drain_until(statuses, lambda s: s.state == "disk-full")  # still up, still saying so
        # a command while held is answered, not a crash (it once unpacked None and killed the agent)
        acks: queue.Queue = queue.Queue()
        bus.subscribe("ack/agent", acks.put, kind=CommandAck)
        for action in ("start", "stop", "pause"):
            bus.publish("cmd/experiment", ExperimentCommand(action=action))
            ack = drain_until(acks, lambda a, action=action: a.action == action, timeout=30)
            assert ack.outcome == "refused" and "disk is full" in ack.detail
        drain_until(statuses, lambda s: s.state == "disk-full")
        assert agent.poll() is None
        agent.send_signal(signal.SIGTERM)
        assert agent.wait(timeout=20) == 0
    assert not [p for p in sessions.iterdir() if p.is_dir()]  # nothing half-written


# --- item 8: re-sent history is not live -----------------------------------------------------------


@pytest.mark.slow
def test_a_restarted_agent_resends_no_trial_to_a_plain_subscriber(spawn, tmp_path):
    rig_id, port, sessions = f"h{uuid.uuid4().hex[:6]}", free_port(), tmp_path / "sessions"
    start_router(spawn, rig_id, port, sessions)
    with Bus.connect(f"tcp/127.0.0.1:{port}", process="test", rig_id=rig_id, log_to_bus=False) as bus:
        live: queue.Queue = queue.Queue()
        bus.subscribe("agent/trial", live.put)
        seen = []

        def collect_until(last):
            while not seen or seen[-1] < last:
                seen.append(live.get(timeout=60).trial)

        agent = spawn.start("agent1", agent_args(rig_id, port, sessions))
        collect_until(3)
        agent.send_signal(signal.SIGTERM)
        assert agent.wait(timeout=20) == 0
        before = max(seen)
        agent = spawn.start("agent2", agent_args(rig_id, port, sessions))
        collect_until(before + 2)
        assert seen == list(range(1, len(seen) + 1)), f"trials as a plain subscriber saw them: {seen}"
        # a late joiner that asks for history gets every trial, the ones before the restart included
        history: queue.Queue = queue.Queue()
        bus.subscribe("agent/trial", history.put, history=True)
        got = set()
        while not set(seen) <= got:
            got.add(history.get(timeout=30).trial)
        agent.send_signal(signal.SIGTERM)
        assert agent.wait(timeout=20) == 0


# --- earl up's own messages reach the dashboard's warnings -------------------------------------------


def test_earl_ups_refusals_and_restarts_go_to_the_dashboards_warnings(bus_factory, tmp_path):
    from rig.config import build_config
    from rig.up import Supervisor, UpLog

    up_bus, dashboard = bus_factory("up", announce=False, log_to_bus=False), bus_factory("dashboard")
    up_bus.publisher("log/up", history=50)
    UpLog.bus = up_bus
    supervisor = Supervisor(
        [child(tmp_path, "misconfigured", "import sys; print('config key x.y: bad'); sys.exit(2)")],
        build_config({}),
        stop_timeout=5,
    )
    try:
        supervisor.spawn(supervisor.children[0])
        supervisor.children[0].proc.wait(timeout=30)
        supervisor.poll()
        records: queue.Queue = queue.Queue()
        dashboard.subscribe("log/*", records.put, kind=LogRecord, history=True)  # joins after: the cache has it
        record = drain_until(records, lambda r: r.process == "up")
        assert record.level == "WARNING" and "misconfigured refused its configuration" in record.message
        assert "config key x.y: bad" in record.message  # the process's own one-line reason
    finally:
        UpLog.bus = None
        supervisor.stop()
