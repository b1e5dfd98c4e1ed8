"""A whole study end to end on simulated participants, through the `earl study` commands only.

12 virtual participants (camera.participant_population, the synthetic face, agent.pacing =
"frame_per_move"), within design, 2 conditions (control = non-social, social = a short critical window),
each participant's visit on real headless rigs (`earl study run --headless --only camera,agent,recorder`).
One participant's visit is interrupted mid-condition (SIGTERM, as Ctrl-C) and resumed; one finished
participant withdraws and a replacement takes their slot; then `earl study status`, `analyse`, `export`.

The trial counts are small so that 26 rigs run in well under an hour on 2 cores (agent.trials, agent.cap
and the social window are overrides below, printed at the start). Run on demand:

    .venv/bin/python bench/study_simulated.py --out /tmp/earl-study [--participants 12] [--population typical]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

SETTINGS = """[non-social]
magnitude = 0.0

[social-short]
magnitude = {magnitude}
window = [{first}, {last}]
"""

STUDY = """[study]
name = "simulated"
design = "within"
participants = {participants}
seed = 0
data_dir = "data"

[[conditions]]
name = "control"
setting = "non-social"

[[conditions]]
name = "social"
setting = "social-short"

[plan]
calibrate = true
break_minutes = 5

[consent]
version = "sim-1"
text_file = "consent.txt"

[analysis]
window = [{first}, {last}]

[config.agent]
trials = {trials}
cap = {cap}
pacing = "frame_per_move"
settings_file = "{settings}"

[config.camera]
source = "synthetic"
synthetic_driver = "observer"
participant_population = "{population}"
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def earl(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    out = subprocess.run([sys.executable, "-m", "rig.cli", "study", *args], capture_output=True, text=True)
    if check and out.returncode != 0:
        raise SystemExit(f"earl study {' '.join(args)} failed ({out.returncode}):\n{out.stdout}\n{out.stderr}")
    return out


def rig_flags(rig_id: str) -> list[str]:
    port = free_port()
    return [
        "--set",
        f'rig.rig_id="{rig_id}"',
        "--set",
        f'rig.connect="tcp/127.0.0.1:{port}"',
        "--set",
        f'router.listen="tcp/127.0.0.1:{port}"',
    ]


def run_visit(study: Path, pid: str, *, face_video: str, interrupt_after: int = 0, log=None) -> float:
    """`earl study run --all` for one participant; with interrupt_after, SIGTERM once their first condition
    has that many trials, then run again (it resumes). Returns the seconds taken."""
    started = time.monotonic()
    command = [
        sys.executable,
        "-m",
        "rig.cli",
        "study",
        "run",
        str(study),
        pid,
        "--consent",
        "yes",
        "--face-video",
        face_video,
        "--all",
        "--headless",
        "--only",
        "camera,agent,recorder",
        "--stall-seconds",
        "300",
        *rig_flags(f"sim{pid.lower()}"),
    ]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    interrupted = False
    for line in proc.stdout:
        log.write(line)
        log.flush()
        if interrupt_after and not interrupted and f": trial {interrupt_after}/" in line:
            print(f"  {pid}: interrupting at trial {interrupt_after} (SIGTERM)", flush=True)
            proc.send_signal(signal.SIGTERM)
            interrupted = True
    code = proc.wait()
    if interrupted:
        print(f"  {pid}: interrupted run exited {code}; running again to resume", flush=True)
        again = subprocess.run(command, capture_output=True, text=True)
        log.write(again.stdout + again.stderr)
        resumed = [line for line in again.stdout.splitlines() if "resuming condition" in line]
        print(
            f"  {pid}: {resumed[0].split('earl study: ')[-1] if resumed else 'NO RESUME LINE'}; exit "
            f"{again.returncode}",
            flush=True,
        )
        code = again.returncode
    if code != 0:
        raise SystemExit(f"{pid}: earl study run exited {code}; see {log.name}")
    return time.monotonic() - started


def preview_frames(data: Path) -> dict[str, tuple[bool, int]]:
    """participant -> (consented to keep face video, camera/preview frames in their recordings)."""
    from mcap.reader import make_reader

    out = {}
    for consent in sorted(data.glob("participants/*/consent.json")):
        frames = 0
        for part in consent.parent.glob("sessions/*/*/recording-*.mcap"):
            with open(part, "rb") as f:
                summary = make_reader(f).get_summary()
            topics = {c.id: c.topic for c in summary.channels.values()} if summary else {}
            counts = summary.statistics.channel_message_counts if summary and summary.statistics else {}
            frames += sum(n for cid, n in counts.items() if topics.get(cid) == "/camera/preview")
        out[consent.parent.name] = (json.loads(consent.read_text())["face_video"], frames)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--participants", type=int, default=12)
    parser.add_argument("--population", default="typical")
    parser.add_argument("--trials", type=int, default=12)
    parser.add_argument("--cap", type=int, default=500)
    parser.add_argument("--window", default="4-9", help="the social condition's critical window (trials)")
    parser.add_argument("--magnitude", type=float, default=2.0)
    args = parser.parse_args()
    first, last = (int(v) for v in args.window.split("-"))
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    settings = args.out / "settings.toml"
    settings.write_text(SETTINGS.format(magnitude=args.magnitude, first=first, last=last))
    (args.out / "consent.txt").write_text("Simulated participants: virtual, nobody's data.\n")
    study = args.out / "study.toml"
    study.write_text(
        STUDY.format(
            participants=args.participants,
            trials=args.trials,
            cap=args.cap,
            first=first,
            last=last,
            settings=settings,
            population=args.population,
        )
    )
    print(earl("check", str(study)).stdout, end="")
    print(
        f"load {os.getloadavg()[0]:.1f}; {args.participants} participants, trials {args.trials}, cap {args.cap}, "
        f"social window {first}-{last} magnitude {args.magnitude}, population {args.population}",
        flush=True,
    )
    started = time.monotonic()
    log = open(args.out / "runs.log", "w")
    ids = [earl("next", str(study)).stdout.split(":")[0] for _ in range(args.participants)]
    interrupt, withdraw = ids[4], ids[7]
    for k, pid in enumerate(ids):
        seconds = run_visit(
            study,
            pid,
            face_video="no" if k % 2 else "yes",
            interrupt_after=max(2, args.trials // 2) if pid == interrupt else 0,
            log=log,
        )
        print(f"{pid} done in {seconds:.0f} s (load {os.getloadavg()[0]:.1f})", flush=True)
    print(earl("withdraw", str(study), withdraw, "--yes").stdout, end="")
    replacement = earl("next", str(study)).stdout
    print(f"replacement: {replacement}", end="")
    pid = replacement.split(":")[0]
    seconds = run_visit(study, pid, face_video="no", log=log)
    print(f"{pid} done in {seconds:.0f} s", flush=True)
    print(earl("status", str(study)).stdout, end="")
    print(earl("analyse", str(study)).stdout, end="")
    print(earl("export", str(study)).stdout, end="")
    # names, and the text files (JSON, CSV, TOML, logs): a compressed recording's bytes can hold any 3 letters
    leftovers = [
        str(p)
        for p in (args.out / "data").rglob("*")
        if withdraw in str(p.relative_to(args.out))
        or (
            p.is_file()
            and p.suffix not in (".mcap", ".bin", ".parquet", ".png")
            and withdraw.encode() in p.read_bytes()
        )
    ]
    print(f"files naming or holding {withdraw} after the withdrawal: {len(leftovers)} {leftovers[:3]}")
    frames = preview_frames(args.out / "data")
    print(
        "camera/preview frames recorded, by face-video consent: "
        + ", ".join(f"{pid} {'yes' if kept else 'no'}:{n}" for pid, (kept, n) in frames.items())
    )
    print(f"total {time.monotonic() - started:.0f} s, load now {os.getloadavg()[0]:.1f}")
    summary = json.loads((args.out / "data" / "analysis" / "summary.json").read_text())
    print(json.dumps(summary["model"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
