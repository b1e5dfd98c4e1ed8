"""Bus benchmark: `agent/step` through a real `earl-router` process, and the live agent's publishing cost.

    .venv/bin/python bench/bus.py [--messages 5000] [--rate 1000] [--seconds 10]

Prints:
1. hop latency client -> router -> client for `agent/step` messages sent at `--rate` per second
   (p50, p99, max; both clients in this process, so one clock),
2. throughput: `agent/step` messages per second delivered when sent as fast as possible,
3. the learning core alone (`LiveRun.act` + `learn`, no bus) vs the live agent service unpaced
   (the same steps plus building and publishing every `agent/step`, trial rows, checkpoints), in
   steps per second, and their ratio (the issue asks for >= 80%).
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from processes.agent import AgentService
from rig.agent.live import LiveRun
from rig.bus import Bus
from rig.config import build_config
from rig.settings import get_setting
from rig.messages import AgentStep, encode
from rig.world.maze import load_maze

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def step_message(n: int) -> AgentStep:
    return AgentStep(
        session="bench",
        setting="non-social",
        run=0,
        trial=1,
        step=n,
        x=150.0,
        y=70.0,
        heading=8,
        cell=(7, 3),
        action=0,
        env_reward=0.0,
        social_reward=0.0,
        value=0.1,
        next_value=0.1,
        td_error=0.01,
        preferences=[0.1, 0.2, 0.3, 0.4, 0.5],
        in_social_cell=False,
        paced=False,
        time=time.time(),
    )


def start_router(port: int) -> subprocess.Popen:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "processes.router",
            "--set",
            f"router.listen=tcp/127.0.0.1:{port}",
            "--set",
            "rig.rig_id=bench",
        ],
        cwd=ROOT,
        stderr=subprocess.DEVNULL,
    )
    for _ in range(200):
        try:
            Bus.connect(
                f"tcp/127.0.0.1:{port}", process="probe", rig_id="bench", announce=False, log_to_bus=False, timeout=0.5
            ).close()
            return proc
        except Exception:
            time.sleep(0.05)
    proc.kill()
    raise SystemExit("the router did not start")


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))]


def latency(endpoint: str, count: int, rate: float) -> None:
    sender = Bus.connect(endpoint, process="bench-pub", rig_id="bench", log_to_bus=False)
    receiver = Bus.connect(endpoint, process="bench-sub", rig_id="bench", log_to_bus=False)
    sent: dict[int, float] = {}
    got: dict[int, float] = {}
    done = threading.Event()

    def on_step(payload_key: str, payload: bytes) -> None:
        t = time.perf_counter()
        n = int(payload.split(b'"step":', 1)[1].split(b",", 1)[0])
        got[n] = t
        if len(got) >= count:
            done.set()

    receiver.subscribe_raw("agent/step", on_step)
    pub = sender.publisher("agent/step")
    for n in range(-200, 0):  # warm up the route
        pub.put(encode(step_message(n)))
        time.sleep(0.001)
    got.clear()
    interval = 1.0 / rate
    next_at = time.perf_counter()
    for n in range(1, count + 1):
        payload = encode(step_message(n))
        delay = next_at - time.perf_counter()
        if delay > 0:
            time.sleep(delay)  # not a busy wait: on 2 cores it would starve Zenoh's own threads
        sent[n] = time.perf_counter()
        pub.put(payload)
        next_at += interval
    done.wait(10)
    lat_ms = [(got[n] - sent[n]) * 1000 for n in sent if n in got]
    print(
        f"hop latency agent/step via router ({len(lat_ms)}/{count} received at {rate:.0f}/s): "
        f"p50 {statistics.median(lat_ms):.3f} ms, p99 {percentile(lat_ms, 0.99):.3f} ms, "
        f"max {max(lat_ms):.3f} ms"
    )

    # throughput: as fast as the sender can go (reliable, blocking congestion control: nothing dropped)
    got.clear()
    done.clear()
    total = count * 4
    count_target = total
    counter = {"n": 0, "last": 0.0}

    def on_count(key: str, payload: bytes) -> None:
        counter["n"] += 1
        counter["last"] = time.perf_counter()
        if counter["n"] >= count_target:
            done.set()

    receiver.close()
    receiver = Bus.connect(endpoint, process="bench-sub2", rig_id="bench", log_to_bus=False)
    receiver.subscribe_raw("agent/step", on_count)
    time.sleep(0.5)
    payloads = [encode(step_message(n)) for n in range(total)]
    start = time.perf_counter()
    for payload in payloads:
        pub.put(payload)
    sent_s = time.perf_counter() - start
    done.wait(30)
    elapsed = counter["last"] - start
    print(
        f"throughput agent/step via router: {counter['n']}/{total} delivered, "
        f"{counter['n'] / elapsed:,.0f} msg/s delivered ({total / sent_s:,.0f} msg/s put), "
        f"{len(payloads[0])} bytes each"
    )
    sender.close()
    receiver.close()


COUNTER = """
import signal, sys, threading
from rig.bus import Bus
count = [0]
done = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: done.set())
bus = Bus.connect(sys.argv[1], process="counter", rig_id="bench", log_to_bus=False)
bus.subscribe_raw("agent/step", lambda k, p: count.__setitem__(0, count[0] + 1))
print("ready", flush=True)
done.wait()
print(count[0], flush=True)
bus.close()
"""


def timed(step, seconds: float) -> tuple[int, float, float, float]:
    """Run `step()` for `seconds`: (steps, wall s, CPU s of the whole process, CPU s of this thread)."""
    wall0, cpu0, thread0, n = time.perf_counter(), time.process_time(), time.thread_time(), 0
    while time.perf_counter() - wall0 < seconds:
        step()
        n += 1
    return n, time.perf_counter() - wall0, time.process_time() - cpu0, time.thread_time() - thread0


def learner_vs_agent(endpoint: str, seconds: float, rounds: int) -> None:
    """Alternate short chunks of the two (the machine is shared: load changes affect both alike), and
    report steps per wall second and per CPU second of this process (Zenoh's threads included)."""
    maze, setting = load_maze("reference"), get_setting("non-social")
    core = LiveRun(maze, setting, cap=5000, seed=0)

    def core_step() -> None:
        core.act()
        core.learn(0.0)

    with tempfile.TemporaryDirectory() as tmp:
        cfg = build_config(
            {
                "rig": {"connect": endpoint, "rig_id": "bench", "session_dir": tmp},
                "agent": {"cap": 5000, "autostart": False, "seed": 0},
            }
        )
        bus = Bus.connect(cfg, process="agent", log_to_bus=False)
        # the subscriber that receives every step runs in its own process, so that its decoding is not
        # billed to the agent's CPU time
        watcher = subprocess.Popen([sys.executable, "-c", COUNTER, endpoint], stdout=subprocess.PIPE, text=True)
        assert watcher.stdout.readline().strip() == "ready"
        service = AgentService(cfg, bus)
        service.begin(service.setting)
        time.sleep(0.5)
        timed(core_step, 0.5)  # warm up both
        timed(service.step, 0.5)
        totals = {"core": [0, 0.0, 0.0, 0.0], "agent": [0, 0.0, 0.0, 0.0]}
        for _ in range(rounds):
            for name, step in (("core", core_step), ("agent", service.step)):
                for i, value in enumerate(timed(step, seconds)):
                    totals[name][i] += value
        time.sleep(0.5)
        watcher.send_signal(signal.SIGTERM)
        got = int(watcher.stdout.readline())
        watcher.wait()
        sent = sum(r["steps"] for r in service.records) + service.live.step  # every step it took
        trials = len(service.records)
        bus.close()
    (cn, cw, cc, ct), (an, aw, ac, at) = totals["core"], totals["agent"]
    print(
        f"learning core alone (LiveRun act+learn): {cn / cw:,.0f} steps/s wall, {cn / ct:,.0f} steps per CPU s "
        f"of the stepping thread, {cn / cc:,.0f} per CPU s of the process"
    )
    print(
        f"live agent unpaced, publishing every step: {an / aw:,.0f} steps/s wall, {an / at:,.0f} steps per CPU s "
        f"of the stepping thread, {an / ac:,.0f} per CPU s of the process (Zenoh's I/O threads included); "
        f"{got}/{sent} steps received by a subscriber process, {trials} trials finished"
    )
    print(
        f"live agent / learning core: {100 * (an / aw) / (cn / cw):.1f}% wall, "
        f"{100 * (an / at) / (cn / ct):.1f}% stepping-thread CPU, {100 * (an / ac) / (cn / cc):.1f}% process CPU; "
        f"{rounds} alternating rounds of {seconds:.1f} s each"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--messages", type=int, default=5000)
    parser.add_argument("--rate", type=float, default=1000.0, help="messages per second for the latency test")
    parser.add_argument("--seconds", type=float, default=1.0, help="length of each alternating chunk")
    parser.add_argument("--rounds", type=int, default=10, help="alternating core / agent chunks")
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}")
    port = free_port()
    router = start_router(port)
    try:
        endpoint = f"tcp/127.0.0.1:{port}"
        latency(endpoint, args.messages, args.rate)
        learner_vs_agent(endpoint, args.seconds, args.rounds)
    finally:
        router.terminate()
        router.wait(timeout=20)
    return 0


if __name__ == "__main__":
    sys.exit(main())
