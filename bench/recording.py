"""Recording benchmark: how big an hour of recording is, what the recorder costs at full step rate, its
headroom, and whether it loses anything (beside a CPU-heavy job, across a `kill -9` of the recorder).

    .venv/bin/python bench/recording.py [--seconds 120] [--only unpaced,paced,flood,witness] [--rate 2000]
                                        [--burn 1] [--kill-at 30]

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
- witness: router, recorder, agent (`non-social`, full step rate) and emotion, with `--burn` CPU-heavy
  processes beside them and an independent subscriber on `earl/<rig>/**`; with `--kill-at S` the recorder
  is killed (SIGKILL) S seconds into the window and `earl up` restarts it. Prints what the recording lacks
  of what the subscriber received while a recorder ran, of the steps the emotion process received (its
  `emotion/state` messages name them), of the trials in `trials.jsonl`, whether the last agent message of
  the run is in the file, the gaps recorded, and the restart time (kill to the new recorder's first live
  message); tests/test_recording_lossless.py runs the same check for a few seconds.
Prints per scenario: agent steps per second, the file's bytes per second and the extrapolated size of an
hour (MB/h, 1 MB = 1e6 bytes), the payload bytes before compression, messages and payload bytes per
second per key, the recorder's CPU over the measured window (user + system seconds per wall second,
from /proc: 1.0 = one core) and its headroom: messages recorded per CPU second of the recorder (the rate
one core would keep up with).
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
import threading
import time
from pathlib import Path

from rig import messages
from rig.bus import Bus, BusError
from rig.config import DEFAULTS
from rig.recording.check import check_recording
from rig.recording.reader import read_metadata, read_part, read_recording, subscribed_ns
from rig.recording.writer import part_paths
from rig.up import started_pids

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
            recorder = (
                any(part.endswith(b"earl-recorder") for part in cmdline[:2]) or b"processes.recorder" in cmdline[:3]
            )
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


def flood(endpoint: str, rig_id: str, seconds: float, rate: float) -> tuple[int, int]:
    """Publish agent/step and emotion/state at `rate` per second each, after an agent/status naming a session;
    returns the steps (numbered 1..N on both keys) and statuses sent."""
    step = messages.AgentStep(
        session="flood",
        setting="non-social",
        run=0,
        trial=1,
        step=1,
        x=1.5,
        y=2.5,
        heading=3,
        cell=(1, 2),
        action=0,
        env_reward=0.0,
        social_reward=0.0,
        value=0.1234,
        next_value=0.1235,
        td_error=-0.0001,
        preferences=[0.21, 0.19, 0.2, 0.2, 0.2],
        in_social_cell=False,
        paced=False,
    )
    with Bus.connect(endpoint, process="bench", rig_id=rig_id, log_to_bus=False) as bus:
        bus.publisher("agent/step", history=DEFAULTS.agent.step_cache)  # as the agent and emotion declare them
        bus.publisher("emotion/state", history=1)
        while "recorder" not in bus.alive(timeout=1.0):
            pass
        time.sleep(2.0)  # the recorder announces itself, then waits up to 1 s for a cached status, then subscribes
        status = messages.AgentStatus(
            session="flood", setting="non-social", run=0, trial=1, state="running", paced=False
        )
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
                bus.publish(
                    "emotion/state",
                    messages.EmotionState(
                        model="tdrl",
                        pleasure=0.1,
                        arousal=0.2,
                        dominance=0.3,
                        step=sent + 1,
                        time=time.time(),
                        intensities={"joy": 0.1, "distress": 0.0, "hope": 0.2, "fear": 0.0},
                    ),
                )
                sent += 1
            time.sleep(0.002)
        return sent, statuses


class Witness:
    """An independent subscriber on earl/<rig>/**: every (key, payload, publish time in ns) it received."""

    def __init__(self, endpoint: str, rig_id: str) -> None:
        self.bus = Bus.connect(endpoint, process="witness", rig_id=rig_id, announce=False, log_to_bus=False)
        self._lock = threading.Lock()
        self.received: list[tuple[str, bytes, int]] = []
        self.bus.subscribe_raw("**", self._on_sample, stamped=True)

    def _on_sample(self, key: str, payload: bytes, publish_ns: int | None) -> None:
        with self._lock:
            self.received.append((key, payload, publish_ns or 0))

    def count(self, key: str) -> int:
        with self._lock:
            return sum(1 for k, _, _ in self.received if k == key)

    def close(self) -> list[tuple[str, bytes, int]]:
        self.bus.close()
        return self.received


def compare(session: Path, received: list[tuple[str, bytes, int]]) -> dict:
    """What the session's recording lacks of what a witness received (see the witness scenario)."""
    parts = part_paths(session)
    recorded: set[tuple[str, int, bytes]] = set()
    # per part and key: from its first live message (published after the recorder subscribed: Zenoh
    # takes a moment to tell the publishers of a new subscriber, and what they sent meanwhile reaches it
    # only from a cache) to its last
    windows = []
    for part in parts:
        subscribed = subscribed_ns(read_metadata(part)) or 0
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        for m in read_part(part):
            recorded.add((m.key, m.publish_time_ns, m.payload))
            last[m.key] = max(last.get(m.key, 0), m.publish_time_ns)
            if m.publish_time_ns >= subscribed:
                first[m.key] = min(first.get(m.key, m.publish_time_ns), m.publish_time_ns)
        windows.append({key: (first[key], last[key]) for key in first})
    live_missing: collections.Counter = collections.Counter()
    downtime: collections.Counter = collections.Counter()
    downtime_refilled: collections.Counter = collections.Counter()
    for key, payload, t in received:
        if key == "recorder/gap":
            continue  # the recorder's own: written into the file directly, the bus copy is not recorded
        here = (key, t, payload) in recorded
        if any(window[key][0] <= t <= window[key][1] for window in windows if key in window):
            live_missing[key] += not here
        else:
            downtime[key] += 1
            downtime_refilled[key] += here

    def complete_steps(recorded_messages) -> set[tuple[int, int, int]]:
        found = set()
        for m in recorded_messages:
            if m.key == "agent/step":
                step = messages.decode(m.payload, messages.AgentStep)
                if not step.provisional:
                    found.add((step.run, step.trial, step.step))
        return found

    steps = complete_steps(read_recording(session))  # as readers see it: refill repeats left out
    in_parts = complete_steps(read_recording(session, repeats=True))
    witnessed: dict[tuple[int, int, int], int] = {}  # step -> when the emotion process's state on it went out
    for key, payload, t in received:
        if key == "emotion/state":
            state = messages.decode(payload, messages.EmotionState)
            if state.step > 0:
                witnessed.setdefault((state.run, state.trial, state.step), t)
    times = sorted(witnessed.values())
    step_rate = (len(times) - 1) / ((times[-1] - times[0]) / 1e9) if len(times) > 1 and times[-1] > times[0] else 0.0
    missing = sorted(witnessed.keys() - steps)
    agent = [(key, payload, t) for key, payload, t in received if key.startswith("agent/")]
    check = check_recording(session)
    return {
        "parts": len(parts),
        "received": len(received),
        "live_missing": live_missing,
        "downtime": downtime,
        "downtime_refilled": downtime_refilled,
        "steps_recorded": len(steps),
        "steps_witnessed": len(witnessed),
        "steps_missing": missing,
        "steps_missing_from_parts": sorted(witnessed.keys() - in_parts),
        "step_rate": step_rate,
        "steps_missing_times_ns": sorted(witnessed[s] for s in missing),
        "trials": len(check.trials_expected or ()),
        "trials_missing": check.trials_missing,
        "last_agent_message_recorded": bool(agent) and (agent[-1][0], agent[-1][2], agent[-1][1]) in recorded,
        "gaps": check.gaps,
        "backwards": check.backwards,
        "torn": [p.torn for p in check.parts],
    }


def burn(n: int) -> list[subprocess.Popen]:
    """`n` processes that keep a core busy each (the CPU-heavy job beside the rig)."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def started(up_log: Path) -> dict[str, list[int]]:
    """The pids `earl up` started each process with, in order, from its output file."""
    return started_pids(up_log.read_text(errors="replace") if up_log.exists() else "")


def recorder_pids(up_log: Path) -> list[int]:
    """The pids `earl up` started the recorder with, in order."""
    return started(up_log).get("recorder", [])


def process_cpu(pids: dict[str, int]) -> dict[str, float]:
    """CPU seconds so far of each named process (0 for one that is gone)."""
    out = {}
    for name, pid in pids.items():
        try:
            out[name] = cpu_seconds(pid)
        except OSError:
            out[name] = 0.0
    return out


def run(name: str, seconds: float, work: Path, rate: float, burners: int = 0, kill_at: float | None = None) -> dict:
    port = free_port()
    rig_id, endpoint = f"bench{port}", f"tcp/127.0.0.1:{port}"
    sessions = work / name / "sessions"
    settings = work / "settings.toml"
    settings.write_text(SETTINGS)
    sets = {
        "rig.rig_id": rig_id,
        "rig.connect": endpoint,
        "router.listen": endpoint,
        "rig.session_dir": str(sessions),
        "agent.settings_file": f"'{settings}'",
        "agent.setting": "paced" if name == "paced" else "non-social",
        "agent.pace_seconds": "1.0",
    }
    args = [a for key, value in sets.items() for a in ("--set", f"{key}={value}")]
    if name == "flood":
        args += ["--only", "recorder"]
        (sessions / "flood").mkdir(parents=True)  # the recorder follows only a session the agent made
        (sessions / "flood" / "session.json").write_text("{}")
    if name == "witness":
        args += ["--only", "recorder,agent,emotion", "--set", "agent.trials=100000"]
    up_log = work / name / "up.log"
    up_log.parent.mkdir(parents=True, exist_ok=True)
    heavy = burn(burners)
    witness = None
    killed = sent = None
    with open(up_log, "wb") as out:
        up = subprocess.Popen(
            [sys.executable, "-m", "rig.up", "--headless", "--log-dir", str(work / name / "logs"), *args],
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        pid = find_recorder(sessions)
        if name == "flood":
            witness = Witness(endpoint, rig_id)  # did anyone else get what the recorder lacks?
        if name == "witness":
            witness = Witness(endpoint, rig_id)
            wait_for_traffic(endpoint, rig_id, ["agent/step", "emotion/state"])
        elif name != "flood":
            wait_for_traffic(endpoint, rig_id, ["agent/step", "face/expression", "emotion/state", "head/state"])
        pids = {name: ps[-1] for name, ps in started(up_log).items()}
        cpu0, wall0, each0 = cpu_seconds(pid), time.monotonic(), process_cpu(pids)
        if name == "flood":
            steps_sent, statuses_sent = flood(endpoint, rig_id, seconds, rate)
            sent = 2 * steps_sent + statuses_sent
        elif kill_at is not None and kill_at < seconds:
            time.sleep(kill_at)
            cpu1, wall1 = cpu_seconds(pid), time.monotonic()  # the CPU share is the first recorder's
            os.kill(pid, signal.SIGKILL)
            killed = time.time_ns()
            time.sleep(seconds - kill_at)
        else:
            time.sleep(seconds)  # the measured window
        if killed is None:
            cpu1, wall1 = cpu_seconds(pid), time.monotonic()
        each1, wall_each1 = process_cpu(pids), time.monotonic()
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(timeout=120)
        for p in heavy:
            p.kill()
            p.wait()
    received = witness.close() if witness is not None else []
    (session,) = [p for p in sessions.iterdir() if p.is_dir()]
    recorded = list(read_recording(session))
    span = (recorded[-1].log_time_ns - recorded[0].log_time_ns) / 1e9
    size = sum(p.stat().st_size for p in session.glob("recording-*.mcap"))
    per_key = collections.Counter(m.key for m in recorded)
    payload_bytes = collections.Counter()
    for m in recorded:
        payload_bytes[m.key] += len(m.payload)
    steps = per_key.get("agent/step", 0)
    result = {
        "name": name,
        "span_s": span,
        "bytes": size,
        "per_key": per_key,
        "steps_per_s": steps / span,
        "payload_bytes": payload_bytes,
        "messages_per_s": len(recorded) / span,
        "cpu": (cpu1 - cpu0) / (wall1 - wall0),
        "cpu_by_process": {n: (each1[n] - each0[n]) / (wall_each1 - wall0) for n in pids if each1[n]},
        "mb_per_hour": size / span * 3600 / 1e6,
    }
    if sent is not None:
        result["sent"] = sent
        result["flood_witness"] = compare(session, received)
        numbers: dict[str, set[int]] = {"agent/step": set(), "emotion/state": set()}
        for m in recorded:
            if m.key in numbers:
                numbers[m.key].add(messages.decode(m.payload, messages.KEYS[m.key]).step)
        result["missing_numbers"] = {k: sorted(set(range(1, steps_sent + 1)) - v) for k, v in numbers.items()}
    if name == "witness":
        result["witness"] = compare(session, received)
        if killed is not None:
            parts = part_paths(session)
            later = [m for m in read_part(parts[-1]) if m.publish_time_ns >= killed] if len(parts) > 1 else []
            result["restart_s"] = (later[0].log_time_ns - killed) / 1e9 if later else None
            result["restarts"] = len(recorder_pids(up_log)) - 1
    return result


def len_recorded(r: dict) -> int:
    return sum(n for key, n in r["per_key"].items() if key in ("agent/step", "emotion/state", "agent/status"))


def print_witness(r: dict) -> None:
    w = r["witness"]
    live = sum(w["live_missing"].values())
    print(
        f"   witness: {w['received']} messages received; missing from the recording while a recorder ran: "
        f"{live} {dict(w['live_missing']) if live else ''}"
    )
    if w["downtime"]:
        print(
            f"   while no recorder ran (kill to restart): {sum(w['downtime'].values())} received, "
            f"{sum(w['downtime_refilled'].values())} refilled from caches; per key (received, refilled): "
            + ", ".join(f"{k} {n} {w['downtime_refilled'][k]}" for k, n in sorted(w["downtime"].items()))
        )
    print(
        f"   steps the emotion process received: {w['steps_witnessed']}, missing from the recording: "
        f"{len(w['steps_missing'])} (= {len(w['steps_missing']) / max(r['steps_per_s'], 1e-6):.2f} s at "
        f"{r['steps_per_s']:.0f} steps/s)"
    )
    print(f"   trials in trials.jsonl: {w['trials']}, missing from the recording: {len(w['trials_missing'])}")
    print(
        f"   last agent message of the run in the file: {w['last_agent_message_recorded']}; parts {w['parts']} "
        f"(torn: {[t for t in w['torn'] if t]}); log times going backwards: {w['backwards']}"
    )
    print(f"   gap records: {len(w['gaps'])} " + "; ".join(f"{g.reason} {g.count} {g.key}" for g in w["gaps"][:10]))
    if "restart_s" in r:
        print(
            f"   recorder restarts: {r['restarts']}; kill to the new recorder's first live message: {r['restart_s']} s"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=120.0, help="measured seconds per scenario (default 120)")
    parser.add_argument("--only", default="unpaced,paced,flood", help="scenarios, comma-separated")
    parser.add_argument("--rate", type=float, default=2000.0, help="flood: steps per second (default 2000)")
    parser.add_argument("--burn", type=int, default=0, help="CPU-heavy processes beside the rig (default 0)")
    parser.add_argument("--kill-at", type=float, help="witness: SIGKILL the recorder this many seconds in")
    parser.add_argument("--work", help="keep sessions and logs in this (new) directory instead of a temporary one")
    args = parser.parse_args(argv)
    print(f"load average before: {os.getloadavg()}; {args.burn} CPU-heavy process(es) beside the rig")
    with tempfile.TemporaryDirectory(prefix="earl-bench-recording-") as tmp:
        tmp = args.work or tmp
        Path(tmp).mkdir(parents=True, exist_ok=True)
        for name in args.only.split(","):
            r = run(name, args.seconds, Path(tmp), args.rate, args.burn, args.kill_at if name == "witness" else None)
            print(
                f"\n== {name}: {r['span_s']:.0f} s recorded, {r['bytes'] / 1e6:.1f} MB, "
                f"{r['bytes'] / r['span_s'] / 1e3:.1f} kB/s -> {r['mb_per_hour']:.0f} MB per hour"
            )
            print(
                f"   agent steps recorded: {r['steps_per_s']:.0f}/s; recorder CPU {r['cpu']:.2f} core(s) for "
                f"{r['messages_per_s']:.0f} messages/s: headroom {r['messages_per_s'] / max(r['cpu'], 1e-6):.0f} "
                "messages/s per core"
            )
            if r["cpu_by_process"]:
                print(
                    "   CPU of each process over the window (cores): "
                    + ", ".join(f"{n} {c:.2f}" for n, c in sorted(r["cpu_by_process"].items(), key=lambda kv: -kv[1]))
                    + f"; all {sum(r['cpu_by_process'].values()):.2f}"
                )
            if "sent" in r:
                print(
                    f"   flood: {r['sent']} messages sent, {len_recorded(r)} recorded (gap records: "
                    f"{r['per_key'].get('recorder/gap', 0)})"
                )
                for key, missing in r["missing_numbers"].items():
                    where = f" (first {missing[:5]}, last {missing[-5:]})" if missing else ""
                    print(f"   {key}: {len(missing)} step numbers missing{where}")
                w = r["flood_witness"]
                print(
                    f"   an independent subscriber received {w['received']}; of those, missing from the recording: "
                    f"{sum(w['live_missing'].values())} {dict(w['live_missing'])}"
                )
            if "witness" in r:
                print_witness(r)
            raw = sum(r["payload_bytes"].values())
            print(
                f"   payloads {raw / r['span_s'] / 1e3:.1f} kB/s before compression (file/payloads "
                f"{r['bytes'] / raw:.2f})"
            )
            for key, count in sorted(r["per_key"].items(), key=lambda kv: -kv[1]):
                rate = r["payload_bytes"][key] / r["span_s"] / 1e3
                print(f"   {key:<18} {count / r['span_s']:8.1f} msg/s {rate:8.1f} kB/s")
    print(f"\nload average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
