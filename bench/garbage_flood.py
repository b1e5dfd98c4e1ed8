"""A garbage flood on every key from a local client: does every process stay up, and how much do logs grow?

    .venv/bin/python bench/garbage_flood.py [--seconds 60] [--rate 400] [--json out.json]

Starts `earl up --headless` (router, head emulator, recorder, agent, camera, emotion, head) in a temporary
directory, lets it run, then publishes `--rate` messages a second for `--seconds` from one local client on
every key of the rig (and on made-up keys): random bytes, 100k-deep JSON, 70 KB and 2 MB payloads, other
schema versions, and well-formed messages with hostile values (a 30 KB setting name, unknown settings and
actions, spoofed steps of made-up runs, statuses naming `../` sessions with `replay: true`, head overrides,
calibration commands for bad users, NaN emotions). Prints, per process: its log's growth during the flood
(bytes and lines), restarts, whether it is up at the end, and tracebacks; and the recording's growth.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rig import messages  # noqa: E402
from rig.bus import Bus  # noqa: E402
from rig.messages import (  # noqa: E402
    AgentStatus,
    AgentStep,
    CalibrateCommand,
    EmotionState,
    ExperimentCommand,
    FeedbackCommand,
    HeadCommand,
    LogRecord,
)
from rig.up import started_pids  # noqa: E402

PROCESSES = ["router", "head-emulator", "recorder", "agent", "camera", "emotion", "head"]


def garbage(rng: random.Random) -> list[tuple[str, bytes]]:
    """One round of (key suffix, payload): every key, every kind of garbage."""
    keys = [*messages.KEYS, "log/agent", "ack/agent", "camera/preview", f"made-up/{rng.getrandbits(32):x}"]
    deep = b'{"schema":"x","a":' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    big = b'{"schema":"log.record/1","message":"' + b"x" * 70_000 + b'"}'
    out = []
    for key in keys:
        kind = messages.KEYS.get(key)
        out += [
            (key, os.urandom(rng.randint(1, 200))),
            (key, deep),
            (key, big),
            (key, json.dumps({"schema": f"{messages.schema_of(kind).split('/')[0]}/9" if kind else "x/9"}).encode()),
        ]
    session = rng.choice(["../../escape", "/tmp/abs", "a\x00b", "x" * 300, f"fake-{rng.getrandbits(16)}"])
    hostile = [
        ("cmd/experiment", ExperimentCommand(action="setting", setting="s" * 30_000)),
        ("cmd/experiment", ExperimentCommand(action="start", setting=f"nope{rng.getrandbits(16)}")),
        ("cmd/experiment", ExperimentCommand(action=rng.choice(["pause", "resume"]))),
        ("cmd/feedback", FeedbackCommand(expression=rng.choice(["happy", "fear", "neutral"]))),
        (
            "cmd/head",
            HeadCommand(
                action=rng.choice(["override", "release"]),
                pleasure=rng.uniform(-5, 5),
                joints={f"j{rng.getrandbits(8)}": 1.0},
            ),
        ),
        (
            "cmd/calibrate",
            CalibrateCommand(
                action=rng.choice(["start", "capture", "cancel"]), user="../" + "u" * rng.randint(1, 5000)
            ),
        ),
        (
            "agent/status",
            AgentStatus(
                session=session, setting="a", run=0, trial=1, state="running", paced=False, replay=rng.random() < 0.5
            ),
        ),
        (
            "agent/step",
            AgentStep(
                session=f"spoof-{rng.getrandbits(32)}",
                setting="a",
                run=rng.getrandbits(16),
                trial=1,
                step=1,
                x=1.0,
                y=1.0,
                heading=0,
                cell=(0, 0),
                action=0,
                env_reward=0.0,
                social_reward=0.0,
                value=0.0,
                next_value=0.0,
                td_error=float("nan"),
                preferences=[0.0] * 5,
                in_social_cell=False,
                paced=False,
            ),
        ),
        ("emotion/state", EmotionState(model="x", pleasure=float("nan"), arousal=9.0, dominance=-9.0)),
        ("log/agent", LogRecord(process="agent", level="ERROR", message="spoofed " * 1000)),
    ]
    out += [(key, messages.encode(message)) for key, message in hostile]
    out.append(("log/agent", b'{"schema":"log.record/1","message":"' + b"y" * 2_000_000 + b'"}'))
    rng.shuffle(out)
    return out


def flood(bus: Bus, seconds: float, rate: float, seed: int = 1) -> int:
    """Publish garbage at about `rate` messages a second for `seconds`; returns how many went out."""
    rng = random.Random(seed)
    end, sent = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        for key, payload in garbage(rng):
            if time.monotonic() >= end:
                break
            bus.put_raw(key, payload)
            sent += 1
            time.sleep(1.0 / rate)
    return sent


def sizes(logs: Path) -> dict[str, tuple[int, int]]:
    return {p.stem: (p.stat().st_size, p.read_bytes().count(b"\n")) for p in logs.glob("*.log")}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--rate", type=float, default=400.0, help="messages a second (default 400)")
    parser.add_argument("--json", help="write the figures here too")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="earl-flood-"))
    from tests.conftest import free_port  # one free-port helper

    rig_id, port = f"flood{uuid.uuid4().hex[:6]}", free_port()
    sets = [
        f"rig.rig_id={rig_id}",
        f"rig.connect=tcp/127.0.0.1:{port}",
        f"router.listen=tcp/127.0.0.1:{port}",
        f"rig.session_dir={work / 'sessions'}",
        "agent.cap=300",
        "agent.trials=20000",
    ]
    flags = [a for s in sets for a in ("--set", s)]
    out = open(work / "up.out", "wb")
    up = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "up", "--headless", "--log-dir", str(work / "logs"), *flags],
        stdout=out,
        stderr=subprocess.STDOUT,
        cwd=work,
    )
    deadline = time.monotonic() + 180
    while b"running; Ctrl-C" not in (work / "up.out").read_bytes():
        if up.poll() is not None or time.monotonic() > deadline:
            print((work / "up.out").read_text())
            return 1
        time.sleep(0.5)
    time.sleep(10)  # the run under way, every log past its start-up lines
    recordings = lambda: sum(p.stat().st_size for p in (work / "sessions").glob("*/recording-*.mcap"))  # noqa: E731
    before, recorded_before = sizes(work / "logs"), recordings()
    bus = Bus.connect(f"tcp/127.0.0.1:{port}", process="flood", rig_id=rig_id, log_to_bus=False)
    started = time.monotonic()
    sent = flood(bus, args.seconds, args.rate)
    took = time.monotonic() - started
    bus.close()
    after, recorded_after = sizes(work / "logs"), recordings()
    text = (work / "up.out").read_text()
    starts = {name: len(pids) for name, pids in started_pids(text).items()}
    up.send_signal(signal.SIGTERM)
    try:
        up_code = up.wait(timeout=120)
    except subprocess.TimeoutExpired:
        up_code = "hung"
        up.kill()
    logs = {p.stem: p.read_text(errors="replace") for p in (work / "logs").glob("*.log")}
    result = {
        "seconds": round(took, 1),
        "sent": sent,
        "rate": round(sent / took),
        "earl_up_exit": up_code,
        "recording_growth_bytes": recorded_after - recorded_before,
        "processes": {},
    }
    for name in PROCESSES:
        b, a = before.get(name, (0, 0)), after.get(name, (0, 0))
        result["processes"][name] = {
            "log_growth_bytes": a[0] - b[0],
            "log_growth_lines": a[1] - b[1],
            "starts": starts.get(name, 0),
            "tracebacks": logs.get(name, "").count("Traceback"),
        }
    print(
        f"flood: {sent} messages in {took:.0f} s ({sent / took:.0f}/s) on rig {rig_id}; earl up exit {up_code}; "
        f"recording grew {result['recording_growth_bytes']} bytes"
    )
    for name, r in result["processes"].items():
        print(
            f"  {name:14s} log +{r['log_growth_bytes']:7d} bytes +{r['log_growth_lines']:4d} lines, "
            f"started {r['starts']}x, tracebacks {r['tracebacks']}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
