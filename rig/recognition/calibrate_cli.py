"""`earl calibrate --user NAME`: calibrate a user's expression prototypes from the terminal.

For each expression (neutral, happy, fear) the prompt says what to do; hold the expression and press
space (or enter; from a pipe, each line counts as one press); `camera.calibration_frames` tracked frames
are averaged into the prototype. A capture that fails the checks (rig/recognition/capture_quality.py) is
refused with the reason and prompted again; nothing is saved until all three pass. `q`, escape or
Ctrl-C cancels and keeps the previous file. The camera is opened directly; when another process holds
the webcam (the rig's `earl-camera`) it says so and what to do: calibrate from the dashboard, which goes
through the running camera process, or stop that process first. With the synthetic source
the rendered face does what each prompt asks, and `--auto` captures without waiting for keys.

`earl calibrate --user NAME --from-video FILE --neutral A-B --happy C-D --fear E-F` calibrates from a
recorded video instead: each range (frame numbers from 0 as `earl recognise` prints them, or seconds
such as 4-6s) holds one expression; every frame is tracked, the same checks apply, and a refused range
is named with the command to run again.
"""

from __future__ import annotations

import argparse
import os
import select
import shlex
import sys
import termios
import time
import tty
from contextlib import contextmanager
from pathlib import Path

import cv2

from rig.config import ConfigError, add_config_arguments
from rig.messages import EXPRESSIONS
from rig.recognition.calibration import PROMPTS, CalibrationSession
from rig.recognition.from_config import (
    capture_limits,
    config_for_user,
    make_calibration,
    make_source,
    make_tracker,
    tracker_settings,
)
from rig.recognition.offline import VideoError, calibrate_from_video
from rig.recognition.grabber import LatestFrameGrabber
from rig.recognition.prototypes import CalibrationFileError, CalibrationStore
from rig.recognition.sources import SyntheticFaceSource

AUTO_TRIES = 3  # --auto gives up after this many refused captures
CANCEL_KEYS = {"q", "Q", "\x1b", "\x03"}
CAPTURE_KEYS = {" ", "\n", "\r"}


class Cancelled(Exception):
    pass


@contextmanager
def keys_mode(stream):
    """Single key presses when `stream` is a terminal (restored afterwards); lines otherwise."""
    if not stream.isatty():
        yield
        return
    fd = stream.fileno()
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def read_key(stream, timeout: float) -> str | None:
    """One key (terminal) or one line's first character (pipe, '\n' for an empty line); None if none yet."""
    ready, _, _ = select.select([stream], [], [], timeout)
    if not ready:
        return None
    if stream.isatty():
        return os.read(stream.fileno(), 1).decode(errors="replace")
    line = stream.readline()
    if line == "":
        raise Cancelled("input closed")
    return line[0] if line.strip() else "\n"


def webcam_path(device: str) -> Path:
    """The device file of `camera.device` ("0" is /dev/video0)."""
    return Path(f"/dev/video{device}") if device.isdigit() else Path(device)


def device_holders(path: Path) -> list[tuple[int, str]]:
    """(pid, command line) of every other process that has `path` open, from /proc (Linux)."""
    try:
        target = path.resolve(strict=True)
    except OSError:
        return []
    found = []
    for proc in Path("/proc").glob("[0-9]*"):
        if int(proc.name) == os.getpid():
            continue
        try:
            if any(Path(os.readlink(fd)) == target for fd in (proc / "fd").iterdir()):
                found.append((int(proc.name), (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode().strip()))
        except OSError:  # gone, or another user's process: not ours to see
            continue
    return found


def holding_message(path: Path, holders: list[tuple[int, str]]) -> str:
    """What to do when the webcam is held, rather than retrying for ever behind OpenCV's warnings."""
    who = "; ".join(f"pid {pid}: {cmd or '?'}" for pid, cmd in holders)
    if any("earl-camera" in cmd or "processes.camera" in cmd for _, cmd in holders):
        return (
            f"the rig's camera process holds {path} ({who}). Calibrate through it instead: "
            "`c` in the dashboard (`earl dashboard`), which runs the same wizard; or stop it first "
            "(`sudo systemctl stop earl-camera`, or quit `earl up`) and run earl calibrate again."
        )
    return f"{path} is in use by another program ({who}); close it and run earl calibrate again."


def run_live(
    session: CalibrationSession, grabber: LatestFrameGrabber, source, tracker, *, auto: bool, keys, out, timeout: float
) -> int:
    sequence = 0
    while session.active:
        expression = session.expression
        if isinstance(source, SyntheticFaceSource) and expression is not None:
            source.set_expression({expression: 1.0})
        print(f"\n[{expression}] {session.prompt}" + ("" if auto else "  (q cancels)"), file=out, flush=True)
        waiting, found, last_status = not auto, None, 0.0
        deadline = time.monotonic() + timeout
        if auto:
            session.capture()
        refusals = session.refusals
        while session.active and session.expression == expression:
            if session.refusals > refusals:  # the capture was refused: say why, then wait for a new press
                refusals = session.refusals
                print(f"  {session.error}", file=out, flush=True)
                if auto and refusals >= AUTO_TRIES:
                    return 1
                print(f"  {PROMPTS[expression]} to capture {expression} again", file=out, flush=True)
                waiting = not auto
                if auto:
                    session.capture()
            if waiting:
                key = read_key(keys, 0.0)
                if key in CANCEL_KEYS:
                    raise Cancelled("cancelled by the user")
                if key in CAPTURE_KEYS:
                    session.capture()
                    waiting = False
                    deadline = time.monotonic() + timeout
            got = grabber.next_frame(sequence, timeout=0.1)
            if got is None:
                if grabber.problem and time.monotonic() - last_status > 2:
                    print(f"  waiting for the camera: {grabber.problem}", file=out, flush=True)
                    last_status = time.monotonic()
            else:
                sequence, frame = got
                constellation = tracker.track(frame.image)
                session.feed(constellation, frame.capture_time, frame.image)
                found = constellation.confidence
            if not waiting and time.monotonic() > deadline:
                print(
                    f"  no complete face for {timeout:.0f} s (stickers tracked: {found or 0:.0%}); check the "
                    "light and that all 9 stickers are visible",
                    file=out,
                    flush=True,
                )
                if auto:
                    return 1
                deadline = time.monotonic() + timeout
        print(f"  captured {expression}", file=out, flush=True)
    if session.saved is None:
        print(f"calibration not saved: {session.error}", file=out, flush=True)
        return 1
    print(f"\nCalibration for {session.user} saved to {session.saved}", file=out, flush=True)
    return 0


def run_video(args, cfg, user: str, store: CalibrationStore) -> int:
    ranges = {e: getattr(args, e) for e in EXPRESSIONS}
    if None in ranges.values():
        print(
            "earl calibrate: --from-video needs --neutral, --happy and --fear ranges (e.g. --neutral 0-90 or "
            "--neutral 0-3s)",
            file=sys.stderr,
        )
        return 2
    stickers = tracker_settings(cfg.camera) if cfg.camera.tracker == "stickers" else None
    try:
        result = calibrate_from_video(
            args.from_video,
            ranges,
            make_tracker(cfg.camera),
            user,
            capture_limits(cfg.camera),
            cfg.camera.point_weights,
            stickers,
        )
    except VideoError as e:
        print(f"earl calibrate: {e}", file=sys.stderr)
        return 2
    for expression, capture in result.captures.items():
        print(
            f"  {expression:8} frames {ranges[expression]}: {capture.frames} tracked ({capture.tracked:.0%}), "
            f"spread {capture.spread:.3f}, drift {capture.drift:.3f}",
            flush=True,
        )
    if result.problems:
        for expression, problem in result.problems.items():
            print(f"refused: --{expression} {ranges[expression]}: {problem}", flush=True)
        # a placeholder per refused range, and every range that was not refused kept as it was given
        blanks = iter(["A-B", "C-D", "E-F"])
        redo = {e: (next(blanks) if e in result.problems else ranges[e]) for e in EXPRESSIONS}
        named = " and ".join(redo[e] for e in EXPRESSIONS if e in result.problems)
        print(
            f"Nothing was saved. Choose a range where each refused expression is held (replace {named}) "
            "and run:\n"
            f"  earl calibrate --user {user} --from-video {shlex.quote(str(args.from_video))} "
            + " ".join(f"--{e} {r}" for e, r in redo.items()),
            flush=True,
        )
        return 1
    try:
        path = store.save(result.prototypes)
    except OSError as e:
        print(f"earl calibrate: could not save the calibration to {store.path_for(user)}: {e}", file=sys.stderr)
        return 1
    print(f"Calibration for {user} saved to {path}", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="earl calibrate", description=__doc__.split("\n\n")[0])
    parser.add_argument("--user", help="whose prototypes (default: camera.user)")
    parser.add_argument("--auto", action="store_true", help="capture without key presses (for the synthetic face)")
    parser.add_argument(
        "--timeout",
        type=float,
        default=20.0,
        help="seconds without a complete face before complaining (--auto: giving up)",
    )
    parser.add_argument("--from-video", metavar="FILE", help="calibrate from a recorded video, not the camera")
    for expression in EXPRESSIONS:
        parser.add_argument(
            f"--{expression}",
            metavar="RANGE",
            help=f"with --from-video: the frames showing {expression} (120-180 or 4-6s)",
        )
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    try:
        cfg, user = config_for_user(args)
    except (ConfigError, ValueError) as e:
        print(f"earl calibrate: {e}", file=sys.stderr)
        return 2
    cv2.setNumThreads(1)
    store = CalibrationStore(cfg.camera.calibration_dir)
    try:
        store.load(user)
    except CalibrationFileError as e:
        print(
            f"warning: {e}\n  It will be moved aside (timestamped) when the new calibration is saved.", file=sys.stderr
        )
    if args.from_video:
        return run_video(args, cfg, user, store)
    if cfg.camera.source == "webcam":
        holders = device_holders(webcam_path(cfg.camera.device))
        if holders:
            print(f"earl calibrate: {holding_message(webcam_path(cfg.camera.device), holders)}", file=sys.stderr)
            return 2
    source = make_source(cfg.camera)
    if args.auto and not isinstance(source, SyntheticFaceSource):
        print(
            "earl calibrate: --auto needs camera.source = 'synthetic' (a person has to hold each expression)",
            file=sys.stderr,
        )
        return 2
    session = make_calibration(cfg.camera, user, store)
    print(
        f"Calibrating {user} with the {source.name} camera; {cfg.camera.calibration_frames} frames per "
        f"expression, saved to {store.path_for(user)}",
        flush=True,
    )
    with LatestFrameGrabber(source, retry_max_s=cfg.camera.retry_max_seconds) as grabber:
        try:
            with keys_mode(sys.stdin):
                return run_live(
                    session,
                    grabber,
                    source,
                    make_tracker(cfg.camera),
                    auto=args.auto,
                    keys=sys.stdin,
                    out=sys.stdout,
                    timeout=args.timeout,
                )
        except (Cancelled, KeyboardInterrupt) as e:
            session.cancel()
            print(f"\nCalibration cancelled ({e or 'Ctrl-C'}); nothing was saved.", flush=True)
            return 1
