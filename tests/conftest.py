"""Shared fixtures: a real Zenoh router on a free loopback port (multicast scouting off) and clients."""

import fcntl
import socket
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

import zenoh

from processes.router import open_router
from rig.bus import Bus, BusError
from rig.config import build_config


def wait_for(
    condition: Callable[[], object],
    timeout: float = 30.0,
    what: str | Callable[[], str] = "the condition",
    interval: float = 0.02,
):
    """Poll `condition` until it returns something true, and return that; fail the test after `timeout` s.

    The one way the tests wait for what gives them no event: a file, a counter, another process's state,
    a port that starts answering. `what` (or what it returns) says what was awaited in the failure."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() >= deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what() if callable(what) else what}")
        time.sleep(interval)


def compile_kernel(kernel: str) -> None:
    """Run the CPU kernel's live step ("live") or its batch loop in one precision for a few steps: numba
    compiles it (half a minute to a minute) or, when its disk cache has it, loads it (a second)."""
    from rig.settings import get_setting
    from rig.world.maze import load_maze

    maze, setting = load_maze("reference"), get_setting("non-social")
    if kernel == "live":
        from rig.agent.live import LiveRun

        run = LiveRun(maze, setting, trials=1, cap=2, seed=0)
        run.act()
        run.learn()
    else:
        from rig.agent.cpu_engine import CpuRunner
        from rig.agent.runner import RunSpec

        CpuRunner(maze, [RunSpec(setting, 1, 0)], trials=1, cap=5, precision=kernel, threads=1).advance(10)


KERNELS = ("live", "float64", "float32")


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels(worker_id: str) -> None:
    """Compile the CPU kernels once, here, before any test; their disk cache then serves every test, agent
    subprocess and Ray worker. On a fresh clone the first agent a test starts would otherwise compile inside
    the test's wait for its first step, and each test worker and Ray worker would compile the same kernel
    at once. One lock per kernel: the first worker to take it compiles, the next loads what it wrote; the
    workers start from opposite ends, so that two cores compile two kernels at a time."""
    order = KERNELS if worker_id in ("master", "gw0") else KERNELS[::-1]
    for kernel in order:
        with open(Path(tempfile.gettempdir()) / f"earl-tests-kernel-{kernel}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            compile_kernel(kernel)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def port() -> int:
    return free_port()


def open_test_router(endpoint: str, rig_id: str = "rig0", **router) -> zenoh.Session:
    """A router in the test's own process, configured by the function `earl-router` uses (`router` are
    [router] keys besides `listen`)."""
    return open_router(build_config({"rig": {"rig_id": rig_id}, "router": {"listen": endpoint, **router}}))


@pytest.fixture
def router() -> Iterator[str]:
    """A router-mode session in this process; the value is its endpoint, e.g. tcp/127.0.0.1:PORT."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_test_router(endpoint)
    try:
        yield endpoint
    finally:
        session.close()


@pytest.fixture
def bus_factory(router: str) -> Iterator[Callable[..., Bus]]:
    """`bus_factory("camera")` opens a client Bus to the test router; all are closed at teardown."""
    opened: list[Bus] = []

    def connect(process: str, rig_id: str = "rig0", **kwargs) -> Bus:
        bus = Bus.connect(router, process=process, rig_id=rig_id, **kwargs)
        opened.append(bus)
        return bus

    yield connect
    for bus in opened:
        bus.close()


@pytest.fixture
def loop_factory() -> Iterator[Callable[..., Bus]]:
    """`loop_factory("agent")`: a Bus on an in-process loopback hub (rig.loopback), for tests of a
    service's own logic; `loop_factory.hub.settle()` waits until everything published was delivered."""
    from rig.loopback import LoopbackHub

    hub, opened = LoopbackHub(), []

    def connect(process: str, rig_id: str = "rig0", **kwargs) -> Bus:
        bus = hub.bus(process, rig_id, **kwargs)
        opened.append(bus)
        return bus

    connect.hub = hub
    yield connect
    for bus in opened:
        bus.close()
    hub.close()


# --- real subprocesses of the rig -------------------------------------------------------------------


class Spawned:
    """Subprocesses started by a test; every one is killed at teardown, whatever happened."""

    def __init__(self, log_dir) -> None:
        self.log_dir = log_dir
        self.procs: list = []

    def start(self, name: str, args: list[str], **kwargs):
        import subprocess
        import sys

        log = open(self.log_dir / f"{name}.log", "ab")
        proc = subprocess.Popen(
            [sys.executable, *args], stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, **kwargs
        )
        proc.log_path = self.log_dir / f"{name}.log"
        log.close()
        self.procs.append(proc)
        return proc

    def kill_all(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
            proc.wait()


@pytest.fixture
def spawn(tmp_path) -> Iterator[Spawned]:
    spawned = Spawned(tmp_path)
    try:
        yield spawned
    finally:
        spawned.kill_all()


def rig_overrides(rig_id: str, port: int, session_dir) -> list[str]:
    """`--set` flags for a rig of its own: unique id, its own router port and session directory."""
    flags = [
        f"rig.rig_id={rig_id}",
        f"rig.connect=tcp/127.0.0.1:{port}",
        f"router.listen=tcp/127.0.0.1:{port}",
        f"rig.session_dir={session_dir}",
    ]
    return [a for flag in flags for a in ("--set", flag)]


def start_router(spawn: Spawned, rig_id: str, port: int, session_dir, timeout: float = 30.0):
    """An `earl-router` subprocess for the rig, returned once a client can connect to it."""
    proc = spawn.start("router", ["-m", "processes.router", *rig_overrides(rig_id, port, session_dir)])

    def answers() -> bool:
        assert proc.poll() is None, proc.log_path.read_text()
        try:
            Bus.connect(
                f"tcp/127.0.0.1:{port}", process="probe", rig_id=rig_id, announce=False, log_to_bus=False
            ).close()
            return True
        except BusError:
            return False

    wait_for(answers, timeout, "the router to answer", interval=0.1)
    return proc


# --- the head's C reference core ---------------------------------------------------------------------


@pytest.fixture(scope="session")
def c_head_binary():
    """firmware_protocol/c built once per run (make, or gcc where make is missing): `earl-head-c`."""
    from firmware_protocol.emulator import build_c_emulator

    return build_c_emulator()
