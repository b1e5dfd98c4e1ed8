"""Recording benchmark: how big an hour of recording is, and what the recorder costs at full step rate.

    .venv/bin/python bench/recording.py [--seconds 120] [--only unpaced,paced,flood] [--rate 2000]

For each scenario it runs the rig with `earl up --headless` on a port and session directory of its own,
waits until the agent steps and the camera sends face readings (the camera can take many seconds to
start on a loaded machine), records `--seconds`, stops the rig and reads the session's recording.
Scenarios:
- unpaced: the whole rig (router, emulator, recorder, agent, camera, emotion, head), `non-social`
  setting: the agent runs at its full step rate all the time;
- paced: the same with a social window over every trial and the real pace, `agent.pace_seconds = 1`:
  the agent waits a second in `e` for the human's reaction, and runs at full rate elsewhere;
- flood: router and recorder only; this script publishes `agent/step` and `emotion/state` at `--rate`
  each per second (what the agent and emotion send at that step rate), so the recorder's cost at a
  given step rate is measured even where a loaded machine keeps the real agent slower.
Prints per scenario: agent steps per second, the file's bytes per second and the extrapolated size of an
hour (MB/h, 1 MB = 1e6 bytes), the payload bytes before compression, messages and payload bytes per
second per key, and the recorder's CPU over the measured window (user + system seconds per wall second,
from /proc: 1.0 = one core).
"""

from __future__ import annotations

import argparse
import collections
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rig import messages
from rig.bus import Bus, BusError
from rig.recording.reader import read_recording

SETTINGS = """
[non-social]
magnitude = 0.0

[paced]
magnitude = 2.0
window = [1, 100000]
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def find_recorder(session_dir: Path, timeout: float = 60.0) -> int:
    """The pid of the earl-recorder whose command line names our session directory."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            try:
                cmdline = (entry / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            recorder = (any(part.endswith(b"earl-recorder") for part in cmdline[:2])
                        or b"processes.recorder" in cmdline[:3])
            if recorder and str(session_dir).encode() in b" ".join(cmdline):
                return int(entry.name)
        time.sleep(0.2)
    raise RuntimeError("no earl-recorder process appeared")


def wait_for_traffic(endpoint: str, rig_id: str, keys: list[str], timeout: float = 300.0) -> None:
    """Until every key in `keys` has been seen once (the rig is up and running)."""
    deadline = time.monotonic() + timeout
    bus = None
    while bus is None:
        try:
            bus = Bus.connect(endpoint, process="bench", rig_id=rig_id, announce=False, log_to_bus=False)
        except BusError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)
    seen: set[str] = set()
    with bus:
        for key in keys:
            bus.subscribe_raw(key, lambda k, _payload: seen.add(k))
        while not set(keys) <= seen:
            if time.monotonic() > deadline:
                raise RuntimeError(f"only {sorted(seen)} of {keys} arrived in {timeout} s")
            time.sleep(0.2)


def flood(endpoint: str, rig_id: str, seconds: float, rate: float) -> None:
    """Publish agent/step and emotion/state at `rate` per second each, after an agent/status naming a session."""
    step = messages.AgentStep(session="flood", setting="non-social", run=0, trial=1, step=1, x=1.5, y=2.5,
                              heading=3, cell=(1, 2), action=0, env_reward=0.0, social_reward=0.0, value=0.1234,
                              next_value=0.1235, td_error=-0.0001, preferences=[0.21, 0.19, 0.2, 0.2, 0.2],
                              in_social_cell=False, paced=False)
    with Bus.connect(endpoint, process="bench", rig_id=rig_id, log_to_bus=False) as bus:
        while "recorder" not in bus.alive(timeout=1.0):
            pass
        status = messages.AgentStatus(session="flood", setting="non-social", run=0, trial=1, state="running",
                                      paced=False)
        start, sent, statuses = time.monotonic(), 0, 0
        while (elapsed := time.monotonic() - start) < seconds:
            if elapsed >= statuses:  # once a second, as the agent does
                bus.publish("agent/status", status)
                statuses += 1
            due = int(elapsed * rate)
            while sent < due:
                step.step, step.time = sent + 1, time.time()
                step.x = 1.5 + (sent % 97) * 0.01
                bus.publish("agent/step", step)
                bus.publish("emotion/state", messages.EmotionState(
                    model="tdrl", pleasure=0.1, arousal=0.2, dominance=0.3, step=sent + 1, time=time.time(),
                    intensities={"joy": 0.1, "distress": 0.0, "hope": 0.2, "fear": 0.0}))
                sent += 1
            time.sleep(0.002)


def run(name: str, seconds: float, work: Path, rate: float) -> dict:
    port = free_port()
    rig_id, endpoint = f"bench{port}", f"tcp/127.0.0.1:{port}"
    sessions = work / name / "sessions"
    settings = work / "settings.toml"
    settings.write_text(SETTINGS)
    sets = {"rig.rig_id": rig_id, "rig.connect": endpoint, "router.listen": endpoint,
            "rig.session_dir": str(sessions), "agent.settings_file": f"'{settings}'",
            "agent.setting": "paced" if name == "paced" else "non-social", "agent.pace_seconds": "1.0"}
    args = [a for key, value in sets.items() for a in ("--set", f"{key}={value}")]
    if name == "flood":
        args += ["--only", "recorder"]
    up = subprocess.Popen([sys.executable, "-m", "rig.up", "--headless", "--log-dir", str(work / name / "logs"),
                           *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        pid = find_recorder(sessions)
        if name != "flood":
            wait_for_traffic(endpoint, rig_id, ["agent/step", "face/expression", "emotion/state", "head/state"])
        cpu0, wall0 = cpu_seconds(pid), time.monotonic()
        if name == "flood":
            flood(endpoint, rig_id, seconds, rate)
        else:
            time.sleep(seconds)  # the measured window
        cpu1, wall1 = cpu_seconds(pid), time.monotonic()
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(timeout=120)
    (session,) = [p for p in sessions.iterdir() if p.is_dir()]
    recorded = list(read_recording(session))
    span = (recorded[-1].log_time_ns - recorded[0].log_time_ns) / 1e9
    size = sum(p.stat().st_size for p in session.glob("recording-*.mcap"))
    per_key = collections.Counter(m.key for m in recorded)
    payload_bytes = collections.Counter()
    for m in recorded:
        payload_bytes[m.key] += len(m.payload)
    steps = per_key.get("agent/step", 0)
    return {"name": name, "span_s": span, "bytes": size, "per_key": per_key, "steps_per_s": steps / span,
            "payload_bytes": payload_bytes,
            "cpu": (cpu1 - cpu0) / (wall1 - wall0), "mb_per_hour": size / span * 3600 / 1e6}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=120.0, help="measured seconds per scenario (default 120)")
    parser.add_argument("--only", default="unpaced,paced,flood", help="scenarios, comma-separated")
    parser.add_argument("--rate", type=float, default=2000.0, help="flood: steps per second (default 2000)")
    args = parser.parse_args(argv)
    print(f"load average before: {os.getloadavg()}")
    with tempfile.TemporaryDirectory(prefix="earl-bench-recording-") as tmp:
        for name in args.only.split(","):
            r = run(name, args.seconds, Path(tmp), args.rate)
            print(f"\n== {name}: {r['span_s']:.0f} s recorded, {r['bytes'] / 1e6:.1f} MB, "
                  f"{r['bytes'] / r['span_s'] / 1e3:.1f} kB/s -> {r['mb_per_hour']:.0f} MB per hour")
            print(f"   agent steps recorded: {r['steps_per_s']:.0f}/s; recorder CPU {r['cpu']:.2f} core(s)")
            raw = sum(r["payload_bytes"].values())
            print(f"   payloads {raw / r['span_s'] / 1e3:.1f} kB/s before compression (file/payloads "
                  f"{r['bytes'] / raw:.2f})")
            for key, count in sorted(r["per_key"].items(), key=lambda kv: -kv[1]):
                rate = r["payload_bytes"][key] / r["span_s"] / 1e3
                print(f"   {key:<18} {count / r['span_s']:8.1f} msg/s {rate:8.1f} kB/s")
    print(f"\nload average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
