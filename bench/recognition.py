"""Recognition speed: tracking + recognition frames per second on one core, and capture-to-subscriber
latency through the bus.

    .venv/bin/python bench/recognition.py --fps-seconds 5          # fps only
    .venv/bin/python bench/recognition.py --latency-seconds 10     # also latency through a router
    .venv/bin/python bench/recognition.py --tracker landmarks --latency-seconds 20   # markerless

With `--tracker landmarks` the frames are the astronaut photograph (rig/recognition/photo_face.py) in
a slowly swaying head sequence, the detector runs every --detect-every frames (the camera's
`camera.landmark_detect_every`), and the latency run plays a recorded video of it (MJPG, 30 fps,
`camera.source = "file"`, `camera.file_pace = "fps"`) through the camera process with
`camera.tracker = "landmarks"`.

fps: 60 pre-rendered 640x480 faces (head motion, noise) are tracked and recognised in a loop, with
`cv2.setNumThreads(1)` and the process pinned to one CPU; rendering is not timed, torch is not involved.
latency: a router in this process, the real camera process (`python -m processes.camera`, synthetic
source at 30 fps) as a subprocess, and a subscriber here; latency = arrival time here minus the frame's
`capture_time` (same machine, same clock). The camera's own `latency_ms` (capture to publish) is shown too.
"""

from __future__ import annotations

import argparse
import os
import queue
import socket
import subprocess
import sys
import time

import cv2
import numpy as np

from processes.router import open_router
from rig.bus import Bus
from rig.config import build_config
from rig.messages import FaceExpression
from rig.recognition.landmarks import LandmarkTracker
from rig.recognition.photo_face import render_photo
from rig.recognition.prototypes import Prototypes
from rig.recognition.recognizer import Recognizer
from rig.recognition.synthetic import FaceIdentity, FaceScene, random_scene, render
from rig.recognition.tracking import StickerTracker


def sticker_frames(rng, width: int, height: int, count: int = 60) -> list[np.ndarray]:
    identity = FaceIdentity.random(1)
    base = random_scene(rng, motion=0).with_(width=width, height=height, center=(width / 2, height / 2))
    return [
        render({("neutral", "happy", "fear")[i % 3]: 1.0}, random_scene(rng, base=base).with_(identity=identity), rng)[
            0
        ]
        for i in range(count)
    ]


def photo_frames(rng, width: int, height: int, count: int = 90) -> list[np.ndarray]:
    """A head that sways and changes expression every second, as a participant would (the landmarks are
    carried from frame to frame, so the frames must follow each other)."""
    frames = []
    for i in range(count):
        t = i / 30
        scene = FaceScene(
            width=width,
            height=height,
            center=(width / 2 + 30 * np.sin(t), height / 2 + 10 * np.sin(2 * t)),
            roll_deg=6 * np.sin(0.7 * t),
            scale=1 + 0.05 * np.sin(t),
            noise_sigma=3,
        )
        frames.append(render_photo({("neutral", "happy", "fear")[(i // 30) % 3]: 1.0}, scene, rng))
    return frames


def frames_per_second(
    seconds: float, width: int, height: int, tracker_name: str, detect_every: int, check_presence: bool = True
) -> None:
    cv2.setNumThreads(1)
    cpu = sorted(os.sched_getaffinity(0))[-1]
    os.sched_setaffinity(0, {cpu})
    rng = np.random.default_rng(0)
    if tracker_name == "landmarks":
        images, tracker = photo_frames(rng, width, height), LandmarkTracker(detect_every, check_presence)
    else:
        images, tracker = sticker_frames(rng, width, height), StickerTracker()
    recognizer = Recognizer(Prototypes.built_in())
    for image in images:  # warm-up
        recognizer.recognise(tracker.track(image))
    times = []
    cpu_start = time.process_time()
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for image in images:
            t0 = time.perf_counter()
            recognizer.recognise(tracker.track(image))
            times.append(time.perf_counter() - t0)
    elapsed = time.perf_counter() - start
    cpu_ms = (time.process_time() - cpu_start) * 1000 / len(times)
    ms = np.array(times) * 1000
    what = f"{tracker_name} tracker" + (
        f" (detector every {detect_every} frames, presence check {'on' if check_presence else 'off'})"
        if tracker_name == "landmarks"
        else ""
    )
    print(
        f"{what} + recognition at {width}x{height}, one core (cpu {cpu}), cv2 threads 1: "
        f"{len(times) / elapsed:.0f} fps over {len(times)} frames; per frame mean {ms.mean():.2f} ms, "
        f"p50 {np.percentile(ms, 50):.2f} ms, p99 {np.percentile(ms, 99):.2f} ms, max {ms.max():.2f} ms; "
        f"CPU {cpu_ms:.2f} ms a frame"
    )


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bus_latency(seconds: float, calibration_dir: str, tracker_name: str, detect_every: int) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    if tracker_name == "landmarks":
        video = os.path.join(calibration_dir, "landmarks-bench.avi")
        os.makedirs(calibration_dir, exist_ok=True)
        writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"MJPG"), 30, (640, 480))
        for image in photo_frames(np.random.default_rng(1), 640, 480, count=180):
            writer.write(image)
        writer.release()
        source = [
            "--set",
            'camera.source="file"',
            "--set",
            f'camera.file="{video}"',
            "--set",
            'camera.file_pace="fps"',
            "--set",
            "camera.fps=30",
            "--set",
            'camera.tracker="landmarks"',
            "--set",
            f"camera.landmark_detect_every={detect_every}",
        ]
    else:
        source = [
            "--set",
            'camera.synthetic_driver="script"',
            "--set",
            'camera.synthetic_script="neutral:1,happy:1,fear:1"',
        ]
    router = open_router(build_config({"router": {"listen": endpoint}}))
    camera = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "processes.camera",
            "--set",
            f'rig.connect="{endpoint}"',
            *source,
            "--set",
            f'camera.calibration_dir="{calibration_dir}"',
            "--set",
            'rig.log_level="WARNING"',
        ]
    )
    arrivals: queue.Queue = queue.Queue()
    try:
        with Bus.connect(endpoint, process="bench", announce=False, log_to_bus=False) as bus:
            bus.subscribe("face/expression", lambda m: arrivals.put((time.time(), m)))
            first = arrivals.get(timeout=60)  # the camera process is up and tracking
            samples: list[tuple[float, FaceExpression]] = [first]
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                try:
                    samples.append(arrivals.get(timeout=1.0))
                except queue.Empty:
                    pass
    finally:
        camera.terminate()
        camera.wait(10)
        router.close()
    samples = samples[5:]  # the first frames after start-up include connection set-up
    total = np.array([(arrived - m.capture_time) * 1000 for arrived, m in samples])
    own = np.array([m.latency_ms for _, m in samples])
    found = sum(m.face_found for _, m in samples)
    print(
        f"{tracker_name}: capture -> camera -> router -> subscriber over {len(samples)} frames "
        f"({len(samples) / seconds:.1f} per second, face found in {found}): "
        f"p50 {np.percentile(total, 50):.1f} ms, p99 {np.percentile(total, 99):.1f} ms, max {total.max():.1f} ms"
    )
    print(
        f"  of which in the camera process (capture -> publish): p50 {np.percentile(own, 50):.1f} ms, "
        f"p99 {np.percentile(own, 99):.1f} ms"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fps-seconds", type=float, default=5.0)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--latency-seconds", type=float, default=0.0, help="0 skips the bus measurement")
    parser.add_argument(
        "--calibration-dir",
        default="/tmp/earl-bench-calibration",
        help="an empty directory, so the built-in prototypes are used",
    )
    parser.add_argument("--tracker", choices=("stickers", "landmarks"), default="stickers")
    parser.add_argument("--detect-every", type=int, default=10, help="landmarks: detector every N frames")
    parser.add_argument(
        "--no-presence-check",
        action="store_true",
        help="landmarks: without the per-frame presence check (what it costs)",
    )
    args = parser.parse_args(argv)
    if args.fps_seconds > 0:
        frames_per_second(
            args.fps_seconds, args.width, args.height, args.tracker, args.detect_every, not args.no_presence_check
        )
    if args.latency_seconds > 0:
        bus_latency(args.latency_seconds, args.calibration_dir, args.tracker, args.detect_every)
    return 0


if __name__ == "__main__":
    sys.exit(main())
