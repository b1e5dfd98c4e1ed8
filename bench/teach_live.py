"""The teaching loop with real processes (`earl teach`, frame per move): how often the child's reading
matches the valence the parent meant, and the latency from the parent's emotion to the child's reading.

    .venv/bin/python bench/teach_live.py --parent PARENT.bin --moves 150 --out /tmp/teach-live

Calibrates the child on the head (`earl calibrate --user head --auto --set camera.source=head`), starts
`earl teach PARENT --headless` on a rig of its own (free port, own session directory) with a child setting
whose window covers every trial (so paced moves come at once), and listens: for each paced move the
parent's emotion/state (its PAD, so the valence it meant, and its publication time) and the child's
face/expression of that move (what it read, and when the reading arrived). Prints the confusion matrix and
the latency percentiles, writes <out>/live.json. The load (`uptime`) is printed with them.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
import uuid
from collections import Counter
from pathlib import Path

import numpy as np

from rig.bus import Bus, BusError
from rig.emotion.tdrl import calibration_pads
from rig.teach.valence import meant

SETTINGS = """
[non-social]
magnitude = 0.0

[taught]
magnitude = 0.5
window = [1, 1000]
feedback = "policy"
"""


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--parent", required=True)
    parser.add_argument("--moves", type=int, default=150, help="paced moves to observe")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--timeout", type=float, default=1200.0)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "settings.toml").write_text(SETTINGS)
    rig_id, port = f"live{uuid.uuid4().hex[:6]}", free_port()
    shared = [
        a
        for s in (
            f"rig.rig_id={rig_id}",
            f"rig.connect=tcp/127.0.0.1:{port}",
            f"router.listen=tcp/127.0.0.1:{port}",
            f"rig.session_dir='{args.out / 'sessions'}'",
            f"agent.settings_file='{args.out / 'settings.toml'}'",
            "agent.setting=taught",
            f"camera.calibration_dir='{args.out / 'calibration'}'",
        )
        for a in ("--set", s)
    ]
    cal = subprocess.run(
        [
            sys.executable,
            "-m",
            "rig.cli",
            "calibrate",
            "--user",
            "head",
            "--auto",
            "--set",
            "camera.source=head",
            *shared,
        ],
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
    )
    if cal.returncode != 0:
        print(cal.stdout, cal.stderr, file=sys.stderr)
        return 1
    print("calibrated the child on the head", flush=True)
    log = open(args.out / "teach.log", "wb")
    up = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rig.cli",
            "teach",
            args.parent,
            "--headless",
            "--log-dir",
            str(args.out / "logs"),
            *shared,
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
    )
    pads = calibration_pads()
    emotions: dict = {}
    readings: dict = {}
    lock = threading.Lock()

    def on_emotion(e):
        with lock:
            emotions[(e.trial, e.step)] = (meant((e.pleasure, e.arousal, e.dominance), pads), e.time)

    def on_face(f):
        if f.move is not None:
            with lock:
                readings[(f.move[1], f.move[2])] = (
                    f.dominant if f.face_found else "no face",
                    time.time(),
                    f.capture_time,
                )

    bus = None
    deadline = time.monotonic() + args.timeout
    try:
        while bus is None and time.monotonic() < deadline:
            try:
                bus = Bus.connect(f"tcp/127.0.0.1:{port}", process="bench", rig_id=rig_id, log_to_bus=False)
            except BusError:
                time.sleep(0.5)
        bus.subscribe("emotion/state", on_emotion)
        bus.subscribe("face/expression", on_face)
        started = time.monotonic()
        while time.monotonic() < deadline:
            with lock:
                done = sum(1 for k in readings if k in emotions)
            if done >= args.moves:
                break
            if up.poll() is not None:
                print("earl teach stopped; see", args.out / "teach.log", file=sys.stderr)
                return 1
            time.sleep(1.0)
        wall = time.monotonic() - started
    finally:
        if bus is not None:
            bus.close()
        up.terminate()
        up.wait(60)
    with lock:
        pairs = [(emotions[k], readings[k]) for k in sorted(readings) if k in emotions]
    confusion = Counter((e[0], r[0]) for e, r in pairs)
    latency = np.array([r[1] - e[1] for e, r in pairs]) * 1000
    camera = np.array([r[2] - e[1] for e, r in pairs]) * 1000
    load = os.getloadavg()
    result = {
        "moves": len(pairs),
        "wall_s": round(wall, 1),
        "load": load,
        "confusion": [[m, r, n] for (m, r), n in sorted(confusion.items())],
        "latency_ms": {q: round(float(np.percentile(latency, q)), 1) for q in (50, 90, 99)},
        "to_capture_ms": {q: round(float(np.percentile(camera, q)), 1) for q in (50, 90, 99)},
    }
    (args.out / "live.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
