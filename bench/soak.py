"""Bounded soak of the rig's lifecycle: `earl up --headless` under random `kill -9`s and SIGTERM storms.

For `--minutes` (default 10): every `--kill-every` seconds (default 20) one of the rig's processes, chosen
at random, gets SIGKILL; halfway between two kills another one gets a storm of 20 SIGTERM/SIGINT. A
history-less (plain) subscriber counts every `agent/trial`. At the end `earl up` gets SIGTERM, and the
script prints (and writes as JSON with --json) what came out:

- trials in trials.jsonl / trials.csv: how many, duplicates, gaps (every trial 1..N exactly once?);
- `earl sessions check` of every session;
- trials seen by the plain subscriber: duplicates, and which of the files' trials it missed;
- restarts per process, processes that hit their stop bound, and processes left behind (orphans).

    nice -n 5 .venv/bin/python bench/soak.py --minutes 10 --json soak.json
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

from rig import owner
from rig.bus import Bus, BusError
from rig.config import load_config
from rig.session import Session
from rig.up import started_pids

ROOT = Path(__file__).resolve().parents[1]

TARGETS = ["router", "head-emulator", "agent", "camera", "emotion", "head"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def with_token(token: str) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if f"EARL_SOAK={token}".encode() in (entry / "environ").read_bytes().split(b"\0"):
                if "State:\tZ" not in (entry / "status").read_text():
                    found.append(int(entry.name))
        except OSError:
            continue
    return found


class PlainSubscriber:
    """A history-less subscriber of agent/trial that reconnects when the router goes away."""

    def __init__(self, endpoint: str, rig_id: str) -> None:
        self.endpoint, self.rig_id = endpoint, rig_id
        self.trials: list[tuple[str, int]] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.loop, daemon=True)
        self.thread.start()

    def loop(self) -> None:
        bus = None
        while not self.stop.is_set():
            if bus is None:
                try:
                    bus = Bus.connect(
                        self.endpoint, process="soak", rig_id=self.rig_id, announce=False, log_to_bus=False
                    )
                    bus.subscribe("agent/trial", lambda t: self.trials.append((t.session, t.trial)))
                except BusError:
                    bus = None
            self.stop.wait(0.5)
        if bus is not None:
            bus.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--kill-every", type=float, default=20.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--dir", help="working directory (default: a new temporary one)")
    parser.add_argument("--json", help="write the counts here too")
    args = parser.parse_args()
    rng = random.Random(args.seed)
    work = Path(args.dir or tempfile.mkdtemp(prefix="earl-soak-"))
    work.mkdir(parents=True, exist_ok=True)
    rig_id, port, token = f"soak{uuid.uuid4().hex[:6]}", free_port(), uuid.uuid4().hex
    sets = [
        f"rig.rig_id={rig_id}",
        f"rig.connect=tcp/127.0.0.1:{port}",
        f"router.listen=tcp/127.0.0.1:{port}",
        f"rig.session_dir={work / 'sessions'}",
        "agent.cap=300",
        "agent.trials=20000",
    ]
    flags = [a for s in sets for a in ("--set", s)]
    cfg = load_config(None, sets)
    out = open(work / "up.out", "wb")
    up = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "up", "--headless", "--log-dir", str(work / "logs"), *flags],
        stdout=out,
        stderr=subprocess.STDOUT,
        cwd=work,
        env=dict(os.environ, EARL_SOAK=token),
    )
    print(f"soak: rig {rig_id} in {work}, {args.minutes} min, kill -9 every {args.kill_every:.0f} s", flush=True)
    deadline = time.monotonic() + 120
    while b"running; Ctrl-C" not in (work / "up.out").read_bytes():
        if up.poll() is not None or time.monotonic() > deadline:
            print((work / "up.out").read_text())
            return 1
        time.sleep(0.5)
    subscriber = PlainSubscriber(f"tcp/127.0.0.1:{port}", rig_id)
    kills, storms = collections.Counter(), collections.Counter()
    end = time.monotonic() + args.minutes * 60
    next_kill = time.monotonic() + args.kill_every
    next_storm = time.monotonic() + args.kill_every / 2
    extra = {"head-emulator": Path(f"/tmp/earl-{rig_id}-head.lock")}
    router_down: list[list[float]] = []  # wall-clock intervals without a router (trials then reach no one)
    while time.monotonic() < end:
        now = time.monotonic()
        held = owner.running(cfg, TARGETS, extra=extra)
        if "router" not in held:
            if router_down and router_down[-1][1] >= time.time() - 0.5:
                router_down[-1][1] = time.time()
            else:
                router_down.append([time.time(), time.time()])
        if now >= next_kill:
            next_kill += args.kill_every
            name = rng.choice([n for n in TARGETS if n in held] or TARGETS)
            pid = held.get(name, {}).get("pid")
            if isinstance(pid, int):
                os.kill(pid, signal.SIGKILL)
                kills[name] += 1
                print(f"soak: {time.strftime('%H:%M:%S')} kill -9 {name} (pid {pid})", flush=True)
        if now >= next_storm:
            next_storm += args.kill_every
            name = rng.choice([n for n in TARGETS if n in held] or TARGETS)
            pid = held.get(name, {}).get("pid")
            if isinstance(pid, int):
                for i in range(20):
                    try:
                        os.kill(pid, signal.SIGTERM if i % 2 == 0 else signal.SIGINT)
                    except ProcessLookupError:
                        break
                storms[name] += 1
                print(f"soak: {time.strftime('%H:%M:%S')} SIGTERM/SIGINT storm x20 to {name} (pid {pid})", flush=True)
        time.sleep(0.2)
    # let the rig settle: every process back, then a clean stop
    time.sleep(min(30.0, args.kill_every))
    up.send_signal(signal.SIGTERM)
    try:
        up_code = up.wait(timeout=120)
    except subprocess.TimeoutExpired:
        up_code = "hung"
        up.kill()
    subscriber.stop.set()
    subscriber.thread.join(10)
    time.sleep(2)
    orphans = with_token(token)
    for pid in orphans:
        os.kill(pid, signal.SIGKILL)
    text = (work / "up.out").read_text()
    starts = {name: len(pids) for name, pids in started_pids(text).items()}
    logs = {p.stem: p.read_text(errors="replace") for p in (work / "logs").glob("*.log")}
    bound_hits = {name: log.count("did not stop within") for name, log in logs.items() if "did not stop within" in log}
    sessions = [s for s in Session.all_in(work / "sessions")]
    files = {}
    for s in sessions:
        jsonl = [r["trial"] for r in s.read_trials()]
        csv_rows, csv_problems = s.read_csv_rows()
        csv_trials = [int(r[3]) for r in csv_rows if len(r) > 3]
        check = subprocess.run(
            [sys.executable, "-m", "rig.cli", "sessions", "check", str(s.path)],
            capture_output=True,
            text=True,
            cwd=ROOT,
        )
        files[s.name] = {
            "trials": len(jsonl),
            "exactly_1_to_n": jsonl == list(range(1, len(jsonl) + 1)),
            "csv_equals_jsonl": csv_trials == jsonl and not csv_problems,
            "duplicates": len(jsonl) - len(set(jsonl)),
            "sessions_check": check.returncode,
            "state": s.state,
        }
    seen = collections.Counter(subscriber.trials)
    on_disk = {(s.name, r["trial"]) for s in sessions for r in s.read_trials()}
    finished_at = {(s.name, r["trial"]): r["time"] for s in sessions for r in s.read_trials()}
    margin = 3.0  # clients take a moment to find the restarted router again
    missed = sorted(on_disk - set(seen))
    in_outage = [k for k in missed if any(a - 0.5 <= finished_at[k] <= b + margin for a, b in router_down)]
    result = {
        "minutes": args.minutes,
        "seed": args.seed,
        "dir": str(work),
        "kills": dict(kills),
        "router_outages": len(router_down),
        "storms": dict(storms),
        "starts": dict(starts),
        "earl_up_exit": up_code,
        "orphans": len(orphans),
        "stop_bound_hits": bound_hits,
        "up_killed_on_stop": text.count("did not stop within"),
        "sessions": files,
        "subscriber": {
            "received": sum(seen.values()),
            "distinct": len(seen),
            "delivered_twice": sum(1 for c in seen.values() if c > 1),
            "missed": len(missed),
            "missed_while_router_down": len(in_outage),
            "missed_otherwise": [k[1] for k in missed if k not in in_outage][:50],
            "router_down_s": round(sum(b - a for a, b in router_down), 1),
            "not_on_disk": len(set(seen) - on_disk),
        },
    }
    print(json.dumps(result, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
