"""The camera process's start with a webcam config: seconds to its readiness, peak memory, whether torch loaded.

Each run starts `python -m processes.camera` with `camera.source = "webcam"` on a device that is not there
(the defined fallback: the process starts, reports the vanished camera as `face_found = false` and retries),
against a router in this process on a free loopback port. Measured per run: seconds from the spawn to its
systemd readiness (`READY=1` on a NOTIFY_SOCKET of ours, as `Type=notify` units see it), seconds to its
first "no face" from the webcam on the bus, its peak resident memory (VmHWM) by then, and whether torch's
library is mapped into it.

    nice -n 5 .venv/bin/python bench/camera_start.py [--runs 5]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from processes.router import open_router
from rig.bus import Bus
from rig.config import build_config
from rig.messages import FaceExpression


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def peak_rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmHWM in /proc/PID/status")


def maps_torch(pid: int) -> bool:
    return "libtorch" in Path(f"/proc/{pid}/maps").read_text()


def one_start(endpoint: str, bus: Bus, reported: threading.Event, folder: Path, timeout: float) -> dict:
    notify_path = folder / "notify"
    notify_path.unlink(missing_ok=True)
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as notify:
        notify.bind(str(notify_path))
        notify.settimeout(timeout)
        reported.clear()
        args = [
            sys.executable,
            "-m",
            "processes.camera",
            "--set",
            f"rig.connect='{endpoint}'",
            "--set",
            "camera.source='webcam'",
            "--set",
            f"camera.device='{folder / 'video9'}'",
            "--set",
            f"camera.calibration_dir='{folder / 'calibration'}'",
            "--set",
            f"rig.session_dir='{folder / 'sessions'}'",
        ]  # its owner lock, apart from any rig's
        env = {**os.environ, "NOTIFY_SOCKET": str(notify_path)}
        start = time.monotonic()
        proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            while notify.recv(256) != b"READY=1":
                pass
            ready = time.monotonic() - start
            if not reported.wait(timeout):
                raise RuntimeError("the camera did not report the vanished webcam")
            result = {
                "ready_s": ready,
                "reported_s": time.monotonic() - start,
                "peak_mib": peak_rss_mib(proc.pid),
                "torch": maps_torch(proc.pid),
            }
        finally:
            proc.terminate()
            proc.wait(30)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--timeout", type=float, default=120.0)
    args = parser.parse_args(argv)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(build_config({"router": {"listen": endpoint}}))
    reported = threading.Event()

    def on_expression(message: FaceExpression) -> None:
        if message.source == "webcam" and not message.face_found:
            reported.set()

    results = []
    try:
        with Bus.connect(endpoint, process="bench", log_to_bus=False) as bus, tempfile.TemporaryDirectory() as folder:
            bus.subscribe("face/expression", on_expression)
            for run in range(args.runs):
                results.append(one_start(endpoint, bus, reported, Path(folder), args.timeout))
                r = results[-1]
                print(
                    f"run {run + 1}: ready {r['ready_s']:.2f} s, vanished webcam reported {r['reported_s']:.2f} s, "
                    f"peak RSS {r['peak_mib']:.0f} MiB, torch loaded: {r['torch']}"
                )
    finally:
        router.close()
    for key, what in (
        ("ready_s", "to READY=1 (s)"),
        ("reported_s", "to the vanished-webcam report (s)"),
        ("peak_mib", "peak RSS (MiB)"),
    ):
        values = [r[key] for r in results]
        print(f"median {what}: {statistics.median(values):.2f} (min {min(values):.2f}, max {max(values):.2f})")
    print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
