"""The dashboard in a real terminal (tmux) against a live rig, read back with `tmux capture-pane -p`.

Each test uses its own tmux server (`-S` socket in its tmp_path) so a user's tmux sessions are never touched.
`earl up --headless` is used when it exists (rig/up.py); the router-plus-publisher test runs always.
"""

import importlib.util
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rig import messages
from rig.bus import Bus, BusError
from rig.messages import AgentStatus, AgentStep, AgentTrial
from tests.conftest import open_test_router, wait_for

pytestmark = pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed (apt-get install tmux)")

REPO = Path(__file__).parents[1]
TRIAL = re.compile(r"trial (\d+)/\d+")


class TmuxPane:
    """One detached tmux session running one command, on a private server."""

    def __init__(self, name: str, command: list[str], tmp_path: Path, width: int = 150, height: int = 45) -> None:
        self.socket = str(tmp_path / f"{name}.tmux")  # a private server, its socket gone with tmp_path
        self.rc_file = tmp_path / f"{name}.rc"
        conf = tmp_path / "tmux.conf"
        conf.write_text(
            "set -g remain-on-exit on\nset -g default-terminal tmux-256color\n"
            f"set -g default-size {width}x{height}\nset -g status off\n"
        )
        # the shell records the exit status itself: tmux does not always learn it (it may not reap the child)
        inner = shlex.join(["env", "-u", "EARL_CONFIG", f"PYTHONPATH={REPO}", *command])
        shell = f"{inner}; echo $? > {self.rc_file}"
        self.tmux(
            "-f",
            str(conf),
            "new-session",
            "-d",
            "-s",
            "dash",
            "-x",
            str(width),
            "-y",
            str(height),
            "-c",
            str(REPO),
            shlex.join(["sh", "-c", shell]),
        )

    def command_pid(self) -> int:
        """The dashboard's pid: the only child of the pane's shell."""
        shell = int(self.pane("#{pane_pid}"))
        children = Path(f"/proc/{shell}/task/{shell}/children").read_text().split()
        assert len(children) == 1, f"expected one child of the pane's shell, found {children}"
        return int(children[0])

    def exit_status(self, timeout: float) -> int:
        written = wait_for(
            lambda: self.rc_file.is_file() and self.rc_file.read_text().strip(),
            timeout,
            lambda: f"the command to exit; the screen:\n{self.capture()}",
            interval=0.1,
        )
        return int(written)

    def tmux(self, *args: str) -> str:
        return subprocess.run(
            ["tmux", "-S", self.socket, *args], check=True, capture_output=True, text=True, timeout=10
        ).stdout

    def capture(self) -> str:
        return self.tmux("capture-pane", "-p", "-t", "dash")

    def pane(self, fmt: str) -> str:
        return self.tmux("display-message", "-p", "-t", "dash", fmt).strip()

    def wait_for(self, condition, timeout: float, what: str) -> str:
        """The screen, once `condition(screen)` holds."""

        def shown() -> str:
            screen = self.capture()
            if condition(screen):
                return screen
            if self.pane("#{pane_dead}") == "1":
                pytest.fail(f"the dashboard exited while waiting for {what}:\n{screen}")
            return ""

        return wait_for(shown, timeout, lambda: f"{what}; the screen:\n{self.capture()}", interval=0.2)

    def close(self) -> None:
        subprocess.run(["tmux", "-S", self.socket, "kill-server"], capture_output=True, timeout=10)


def shown_trial(screen: str) -> int | None:
    match = TRIAL.search(screen)
    return int(match.group(1)) if match else None


def check_live_dashboard(pane: TmuxPane, timeout: float) -> None:
    """The maze is drawn and the trial counter moves between two captures; SIGTERM ends it cleanly."""
    first = pane.wait_for(
        lambda s: "maze reference" in s and "████" in s and shown_trial(s) is not None,
        timeout,
        "the maze and a trial counter",
    )
    start = shown_trial(first)
    pane.wait_for(lambda s: (shown_trial(s) or 0) > start, timeout, f"the trial counter to pass {start}")
    os.kill(pane.command_pid(), signal.SIGTERM)
    status = pane.exit_status(timeout=30)
    assert status == 0, f"the dashboard ended with {status} (None: still running) after SIGTERM:\n{pane.capture()}"


def publish_a_run(bus: Bus, stop: threading.Event) -> None:
    """A stand-in agent: a trial every 0.3 s, a few steps in between."""
    trials = bus.publisher("agent/trial", history=200)
    trial = 1
    while not stop.is_set():
        bus.publish(
            "agent/status",
            AgentStatus(
                session="tmux", setting="non-social", run=0, trial=trial, state="running", paced=False, time=time.time()
            ),
        )
        for n in range(1, 6):
            bus.publish(
                "agent/step",
                AgentStep(
                    session="tmux",
                    setting="non-social",
                    run=0,
                    trial=trial,
                    step=n,
                    x=150.0 - 3 * n,
                    y=70.0,
                    heading=8,
                    cell=(7, 3),
                    action=0,
                    env_reward=0.0,
                    social_reward=0.0,
                    value=0.0,
                    next_value=0.0,
                    td_error=0.0,
                    preferences=[0.0] * 5,
                    in_social_cell=False,
                    paced=False,
                    time=time.time(),
                ),
            )
            stop.wait(0.05)
        trials.put(
            messages.encode(
                AgentTrial(
                    session="tmux",
                    setting="non-social",
                    run=0,
                    trial=trial,
                    steps=3000 - 10 * trial,
                    capped=False,
                    env_reward=10.0,
                    social_reward=0.0,
                    social_events=0,
                    time=time.time(),
                )
            )
        )
        trial += 1


def wait_for_agent(endpoint: str, rig_id: str, up: subprocess.Popen, timeout: float) -> None:
    """Until `earl up`'s router accepts clients and its agent is alive (the dashboard needs a router)."""

    def agent_alive() -> bool:
        assert up.poll() is None, f"earl up exited with {up.returncode}"
        try:
            with Bus.connect(endpoint, process="probe", rig_id=rig_id, announce=False, log_to_bus=False) as probe:
                return "agent" in probe.alive()
        except BusError:
            return False

    wait_for(agent_alive, timeout, f"earl up's router and agent on {endpoint}", interval=0.5)


@pytest.mark.slow
def test_dashboard_in_tmux_against_a_router_and_publisher(router, tmp_path):
    stop = threading.Event()
    agent = Bus.connect(router, process="agent", rig_id="tmuxrig")
    publisher = threading.Thread(target=publish_a_run, args=(agent, stop), daemon=True)
    publisher.start()
    pane = TmuxPane(
        "router",
        [sys.executable, "-m", "processes.dashboard", "--connect", router, "--set", "rig.rig_id=tmuxrig"],
        tmp_path,
    )
    try:
        check_live_dashboard(pane, timeout=30)
    finally:
        pane.close()
        stop.set()
        publisher.join(timeout=5)
        agent.close()


def publish_a_paced_step(bus: Bus, stop: threading.Event) -> None:
    """A stand-in agent held in the social cell during setting a's window: every step paced."""
    while not stop.is_set():
        bus.publish(
            "agent/status",
            AgentStatus(session="tmux", setting="a", run=0, trial=23, state="running", paced=True, time=time.time()),
        )
        bus.publish(
            "agent/step",
            AgentStep(
                session="tmux",
                setting="a",
                run=0,
                trial=23,
                step=140,
                x=72.0,
                y=66.0,
                heading=8,
                cell=(3, 3),
                action=1,
                env_reward=0.0,
                social_reward=0.0,
                value=0.0,
                next_value=0.0,
                td_error=0.0,
                preferences=[0.0] * 5,
                in_social_cell=True,
                paced=True,
                time=time.time(),
            ),
        )
        stop.wait(0.2)


@pytest.mark.slow
@pytest.mark.parametrize("size", [(80, 24), (120, 40), (200, 50)])
def test_a_paced_step_in_tmux_shows_the_cue_and_every_key(size, router, tmp_path):
    """What a real terminal shows: the paced cue on the status line, PACED in the maze's title and the footer's
    last key (l), at each size. EARL_DASHBOARD_CAPTURE_DIR=DIR keeps each capture (docs/dashboard_80x24.txt)."""
    stop = threading.Event()
    agent = Bus.connect(router, process="agent", rig_id="pacedrig")
    publisher = threading.Thread(target=publish_a_paced_step, args=(agent, stop), daemon=True)
    publisher.start()
    width, height = size
    pane = TmuxPane(
        "paced",
        [sys.executable, "-m", "processes.dashboard", "--connect", router, "--set", "rig.rig_id=pacedrig"],
        tmp_path,
        width=width,
        height=height,
    )
    try:
        screen = pane.wait_for(
            lambda s: "◆ PACED: react now ◆" in s.splitlines()[0] and "● agent" in s,
            60,
            f"the paced cue on the status line at {size}",
        )
        assert "PACED" in next(line for line in screen.splitlines() if "╭─" in line and "reference" in line)
        assert "l log axis" in screen and "c calibrate" in screen and "o head" in screen, screen
        keep = os.environ.get("EARL_DASHBOARD_CAPTURE_DIR")
        if keep:
            Path(keep, f"dashboard_{width}x{height}.txt").write_text(screen)
    finally:
        pane.close()
        stop.set()
        publisher.join(timeout=5)
        agent.close()


@pytest.mark.slow
def test_dashboard_in_tmux_with_usrpwd_credentials(port, tmp_path):
    """As from another machine: the router demands usrpwd; the dashboard reads a credentials file."""
    (tmp_path / "users").write_text("experimenter:correct-horse\n")
    (tmp_path / "credentials").write_text("experimenter:correct-horse\n")
    endpoint = f"tcp/127.0.0.1:{port}"
    router = open_test_router(
        endpoint,
        rig_id="authrig",
        require_credentials=True,
        credentials_file=str(tmp_path / "users"),
        local_users=["experimenter"],
    )
    stop = threading.Event()
    agent = Bus.connect(endpoint, process="agent", rig_id="authrig", user="experimenter", password="correct-horse")
    publisher = threading.Thread(target=publish_a_run, args=(agent, stop), daemon=True)
    publisher.start()
    pane = TmuxPane(
        "auth",
        [
            sys.executable,
            "-m",
            "processes.dashboard",
            "--connect",
            endpoint,
            "--credentials",
            str(tmp_path / "credentials"),
            "--set",
            "rig.rig_id=authrig",
        ],
        tmp_path,
    )
    try:
        check_live_dashboard(pane, timeout=30)
    finally:
        pane.close()
        stop.set()
        publisher.join(timeout=5)
        agent.close()
        router.close()


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("rig.up") is None, reason="rig/up.py (`earl up`) is not written yet")
def test_dashboard_in_tmux_against_earl_up(port, tmp_path):
    rig_id = f"tmux{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{port}"
    overrides = [
        "--set",
        f"rig.rig_id={rig_id}",
        "--set",
        f"rig.connect={endpoint}",
        "--set",
        f"router.listen={endpoint}",
        "--set",
        f"rig.session_dir={tmp_path / 'sessions'}",
    ]
    up = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "up", "--headless", *overrides],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    pane = None
    try:
        wait_for_agent(endpoint, rig_id, up, timeout=60)
        pane = TmuxPane("up", [sys.executable, "-m", "processes.dashboard", *overrides], tmp_path)
        check_live_dashboard(pane, timeout=120)
    finally:
        if pane is not None:
            pane.close()
        up.send_signal(signal.SIGINT)  # `earl up` stops its children on Ctrl-C
        try:
            up.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)
            up.wait(timeout=5)


def descendants(pid: int) -> set[int]:
    """Every process below `pid` now (children of children too), from /proc."""
    found, todo = set(), [pid]
    while todo:
        parent = todo.pop()
        for task in Path(f"/proc/{parent}/task").glob("*"):
            try:
                children = {int(c) for c in (task / "children").read_text().split()}
            except OSError:
                continue
            todo += list(children - found)
            found |= children
    return found


def running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (OSError, IndexError):
        return False


@pytest.mark.slow
@pytest.mark.parametrize("key", ["C-c"])
def test_ctrl_c_or_q_in_the_dashboard_stops_all_of_earl_up(key, port, tmp_path):
    """`earl up` in a real terminal: the dashboard's Ctrl-C (a key in raw mode, not SIGINT) stops the rig as q does."""
    rig_id = f"cc{os.getpid()}{key[0]}"
    endpoint = f"tcp/127.0.0.1:{port}"
    overrides = [
        "--set",
        f"rig.rig_id={rig_id}",
        "--set",
        f"rig.connect={endpoint}",
        "--set",
        f"router.listen={endpoint}",
        "--set",
        f"rig.session_dir={tmp_path / 'sessions'}",
    ]
    pane = TmuxPane(
        "up",
        [sys.executable, "-m", "rig.cli", "up", "--log-dir", str(tmp_path / "logs"), *overrides],
        tmp_path,
        width=120,
        height=40,
    )
    try:
        pane.wait_for(
            lambda s: "maze reference" in s and "● agent" in s and "q quit" in s,
            120,
            "the dashboard of earl up with a live agent",
        )
        rig = descendants(pane.command_pid()) | {pane.command_pid()}
        assert len(rig) >= 5, f"expected the router, the processes and the dashboard, found {rig}"
        pane.tmux("send-keys", "-t", "dash", key)
        status = pane.exit_status(timeout=60)
        assert status == 0, f"earl up ended with {status} (None: still running) after {key}:\n{pane.capture()}"
        left = [pid for pid in rig if running(pid)]
        assert not left, f"still running after {key}: {left}"
    finally:
        pane.close()
