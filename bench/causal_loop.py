"""How often a paced step in real time is judged by a reading of its own move, and the camera path's latency.

Runs a real rig (`earl up --headless --only camera,agent`: router, camera with the synthetic face following
the scripted observer, agent) with `agent.pacing = "realtime"` at each `--pace`, on a setting whose window
spans every trial, and listens to `agent/reaction` as a remote client would. The synthetic face tags each
frame with the move it reacts to (`FaceExpression.move`), so attribution is exact: a paced step was judged
by its own move when its outcome is `face` and the reading's frame was rendered for that very move.
Prints, per pace: the share judged by their own move, the outcomes, the camera path's latency (capture to
the reading's arrival at the agent) and the reading's age at the read, p50/p95/p99, and the load average.

    .venv/bin/python bench/causal_loop.py --pace 1.0 0.5 0.2 --paced-steps 150
"""

from __future__ import annotations

import argparse
import collections
import os
import queue
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

from rig.bus import Bus, BusError
from rig.experiment.gate import free_port

SETTINGS = """
[non-social]
magnitude = 0.0

[always]
magnitude = 2.0
window = [1, 200]
"""


def measure(pace: float, paced_steps: int, out: Path, extra: list[str]) -> dict:
    port, rig_id = free_port(), f"bench{uuid.uuid4().hex[:6]}"
    settings = out / "settings.toml"
    settings.write_text(SETTINGS)
    sets = {
        "rig.rig_id": f"'{rig_id}'",
        "rig.connect": f"'tcp/127.0.0.1:{port}'",
        "router.listen": f"'tcp/127.0.0.1:{port}'",
        "rig.session_dir": f"'{out / f'sessions-{pace}'}'",
        "agent.settings_file": f"'{settings}'",
        "agent.setting": "'always'",
        "agent.pace_seconds": pace,
        "agent.cap": 400,
        "camera.calibration_dir": f"'{out / 'calibration'}'",
    }
    flags = [a for k, v in sets.items() for a in ("--set", f"{k}={v}")] + extra
    up = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rig.cli",
            "up",
            "--headless",
            "--only",
            "camera,agent",
            "--log-dir",
            str(out / f"logs-{pace}"),
            *flags,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    reactions: queue.Queue = queue.Queue()
    loads = []
    try:
        bus = None
        deadline = time.monotonic() + 120
        while bus is None:
            try:
                bus = Bus.connect(f"tcp/127.0.0.1:{port}", process="bench", rig_id=rig_id, log_to_bus=False)
            except BusError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        with bus:
            bus.subscribe("agent/reaction", reactions.put)
            got = []
            last = time.monotonic()
            while len(got) < paced_steps:
                try:
                    r = reactions.get(timeout=1.0)
                except queue.Empty:
                    if time.monotonic() - last > 300:
                        raise RuntimeError(f"no paced reaction for 300 s; logs in {out / f'logs-{pace}'}") from None
                    continue
                if r.paced:
                    got.append(r)
                    last = time.monotonic()
                    loads.append(os.getloadavg()[0])
                    print(f"\rpace {pace}: {len(got)}/{paced_steps} paced steps", end="", file=sys.stderr)
            print(file=sys.stderr)
    finally:
        os.killpg(up.pid, signal.SIGTERM)
        up.wait(60)
    own = [
        r
        for r in got
        if r.outcome == "face"
        and r.face is not None
        and r.face.move is not None
        and tuple(r.face.move) == (r.session, r.trial, r.step)
    ]
    for r in got:
        if r not in own:  # what the exceptions were, for whoever reads the numbers
            move = tuple(r.face.move) if r.face is not None and r.face.move is not None else None
            print(
                f"pace {pace}: trial {r.trial} step {r.step}: {r.outcome}, reading rendered for {move}, "
                f"age {r.face_age_s}",
                file=sys.stderr,
            )
    latency = np.array([r.face_latency_s for r in got if r.face_latency_s is not None]) * 1000
    age = np.array([r.face_age_s for r in got if r.face_age_s is not None and r.outcome == "face"]) * 1000
    return {
        "pace": pace,
        "paced": len(got),
        "own": len(own),
        "outcomes": collections.Counter(r.outcome for r in got),
        "latency": np.percentile(latency, [50, 95, 99]) if latency.size else [np.nan] * 3,
        "age": np.percentile(age, [50, 95, 99]) if age.size else [np.nan] * 3,
        "load": (min(loads), max(loads)) if loads else (np.nan, np.nan),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pace", type=float, nargs="+", default=[1.0, 0.5, 0.2])
    parser.add_argument("--paced-steps", type=int, default=150)
    parser.add_argument("--set", action="append", default=[], help="more config overrides for the rig")
    args = parser.parse_args(argv)
    extra = [a for s in args.set for a in ("--set", s)]
    with tempfile.TemporaryDirectory(prefix="earl-causal-") as tmp:
        rows = [measure(p, args.paced_steps, Path(tmp), extra) for p in args.pace]
    print(
        f"{'pace s':>6} {'paced':>5} {'own move':>9} {'latency ms p50/p95/p99':>24} {'age ms p50/p95/p99':>20} "
        f"{'load':>9}  outcomes"
    )
    for r in rows:
        lat = "/".join(f"{v:.0f}" for v in r["latency"])
        age = "/".join(f"{v:.0f}" for v in r["age"])
        outcomes = ", ".join(f"{k} {v}" for k, v in r["outcomes"].most_common())
        print(
            f"{r['pace']:>6.2f} {r['paced']:>5} {r['own'] / r['paced']:>9.1%} {lat:>24} {age:>20} "
            f"{r['load'][0]:>4.1f}-{r['load'][1]:<4.1f}  {outcomes}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
