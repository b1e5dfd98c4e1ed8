"""Head benchmarks and fault counts; prints numbers, asserts nothing.

    .venv/bin/python bench/head.py [--commands 1000] [--corrupt 0.01] [--seeds 3] [--impl python c]

1. round-trip latency of a command over the emulator's pty (SetPose -> Ack), p50 / p99;
2. emotion-to-pose mappings per second (rig.head.pad.pad_to_pose);
3. at `--corrupt` per byte (both directions): commands sent, retried, lost, and poses applied that the
   host never sent (must be 0);
4. an unplug (emulator stopped) and replug mid-stream: commands lost, time until the same host-side
   object is talking again.
1, 3 and 4 run for each device core named by --impl: the Python one (firmware_protocol/device.py) and the
C reference (firmware_protocol/c, built with make first).
"""

from __future__ import annotations

import argparse
import logging
import random
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np

from firmware_protocol.codec import SetPose
from firmware_protocol.emulator import CEmulator, Emulator, Faults, build_c_emulator
from rig.head.link import HeadLink, HeadLinkError
from rig.head.pad import pad_to_pose
from rig.head.random_poses import drive, random_pose


EMULATORS = {"python": Emulator, "c": partial(CEmulator, stderr=subprocess.DEVNULL)}


def latency(make, link_path: Path, count: int) -> None:
    with make(link_path), HeadLink(str(link_path), reply_timeout=0.5) as link:
        rng = random.Random(0)
        for _ in range(20):  # warm-up
            link.request(SetPose(random_pose(rng), 100))
        samples = []
        for _ in range(count):
            message = SetPose(random_pose(rng), 100)
            start = time.perf_counter()
            link.request(message)
            samples.append((time.perf_counter() - start) * 1000)
    p50, p99 = np.percentile(samples, [50, 99])
    print(
        f"command round trip over the pty ({count} SetPose->Ack): p50 {p50:.3f} ms, p99 {p99:.3f} ms, "
        f"max {max(samples):.3f} ms"
    )


def mapping_rate(seconds: float = 2.0) -> None:
    rng = np.random.default_rng(0)
    pads = rng.uniform(-1, 1, size=(100_000, 3)).tolist()
    n = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for p, a, d in pads[n % 90_000 : n % 90_000 + 10_000]:
            pad_to_pose(p, a, d)
        n += 10_000
    rate = n / (time.perf_counter() - start)
    print(f"emotion-to-pose mapping: {rate:,.0f} mappings/s (one call per PAD, single thread)")


def faults(make, link_path: Path, count: int, corrupt: float, seed: int) -> None:
    with (
        make(link_path, Faults(corrupt=corrupt, seed=seed)) as emulator,
        HeadLink(str(link_path), reply_timeout=0.05, tries=3) as link,
    ):
        sent, acked = drive(link, count, seed)
        applied = [(a.positions, a.duration_ms) for a in emulator.applied_poses() if a.source == "host"]
        sent_set = set(sent)
        wrong = sum(1 for a in applied if a not in sent_set)
        applied_set = set(applied)
        unacked_but_applied = sum(1 for c in sent if c not in set(acked) and c in applied_set)
        corrupted = emulator.faults_injected()
        stats = link.stats
    print(
        f"fault injection (seed {seed}), {corrupt:.1%} of bytes corrupted both ways ({corrupted} bytes hit): "
        f"{count} commands, {stats.retries} retries, {len(sent) - len(acked)} lost after 3 tries "
        f"({unacked_but_applied} of those applied anyway: ACK lost), {len(applied)} applied, "
        f"{wrong} wrong poses applied, {len(applied) - len(set(applied))} applied twice, "
        f"{stats.bad_frames} corrupt replies seen, {stats.stale_replies} stale replies dropped"
    )


def unplug(make, link_path: Path, count: int) -> None:
    rng = random.Random(2)
    emulator = make(link_path)
    emulator.start()
    link = HeadLink(str(link_path), reply_timeout=0.05, tries=3)
    link.open()
    lost = 0
    unplugged_at = replugged_at = recovered_at = None
    for i in range(count):
        if i == count // 3:
            emulator.stop()
            unplugged_at = time.monotonic()
        if i == count // 3 + 20:  # 20 commands into the outage, plug it back
            emulator = make(link_path)
            emulator.start()
            replugged_at = time.monotonic()
        try:
            if not link.is_open:
                link.open()
            link.request(SetPose(random_pose(rng), 100))
            if replugged_at is not None and recovered_at is None:
                recovered_at = time.monotonic()
        except HeadLinkError:
            lost += 1
            time.sleep(0.01)  # what the head process's reconnect period does, faster
    emulator.stop()
    link.close()
    print(
        f"unplug/replug: {count} commands, {lost} lost while unplugged (20 attempted during the outage), "
        f"recovered {1000 * (recovered_at - replugged_at):.1f} ms after the replug by the same HeadLink "
        f"(outage {1000 * (replugged_at - unplugged_at):.0f} ms)"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="head benchmarks and fault counts")
    parser.add_argument("--commands", type=int, default=1000)
    parser.add_argument("--corrupt", type=float, default=0.01)
    parser.add_argument("--seeds", type=int, default=3, help="fault-injection runs, seeds 1..N")
    parser.add_argument("--impl", nargs="+", choices=sorted(EMULATORS), default=["python", "c"])
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)  # the unplug's "vanished" warning is expected here
    if "c" in args.impl:
        build_c_emulator()
    mapping_rate()
    with tempfile.TemporaryDirectory() as tmp:
        link_path = Path(tmp) / "head"
        for impl in args.impl:
            print(f"--- device core: {impl}")
            make = EMULATORS[impl]
            latency(make, link_path, args.commands)
            for seed in range(1, args.seeds + 1):
                faults(make, link_path, args.commands, args.corrupt, seed)
            unplug(make, link_path, 300)
    return 0


if __name__ == "__main__":
    sys.exit(main())
