"""Frame sources behind one small interface: a webcam, a video file, and the synthetic face.

A source is opened, read frame by frame, and closed. `read()` raises `SourceLost` when the device or
file goes away (the grabber reopens it with backoff) and `SourceEnded` when a non-looping file is done.
A source with `every_frame = True` (a video file with `camera.file_pace = "every_frame"`) must not lose
frames: the grabber hands each one over instead of keeping only the newest.
The synthetic face is a real source, not a fake: it renders frames at the configured rate.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from rig.config import DEFAULTS
from rig.messages import EXPRESSIONS
from rig.recognition.synthetic import FaceIdentity, FaceScene, render


class SourceLost(RuntimeError):
    """The camera or file cannot deliver frames now (unplugged, deleted, truncated); retry later."""


class SourceEnded(RuntimeError):
    """A video file reached its end and is not looping."""


@dataclass(frozen=True)
class Frame:
    image: np.ndarray  # BGR, uint8
    # wall clock (Unix seconds) of the moment the pixels show: a webcam's grab, a file frame's read, the
    # synthetic face's choice of expression (it is rendered from that choice at once)
    capture_time: float
    index: int  # counts frames delivered by this source since it was created
    video_time: float | None = None  # a video file's position of this frame, seconds from its start
    video_frame: int | None = None  # a video file's frame number, from 0
    move: tuple[str, int, int] | None = None  # the paced move the synthetic face was reacting to, if any


@runtime_checkable
class FrameSource(Protocol):
    name: str  # "webcam", "file" or "synthetic": what face/expression reports as its source
    every_frame: bool  # True: no frame may be dropped (recognition waits for none, capture waits for it)

    def open(self) -> None: ...

    def read(self) -> Frame: ...

    def close(self) -> None: ...


class _Pacer:
    """Sleeps so that frames come at most `fps` a second, like a camera's shutter."""

    def __init__(self, fps: float) -> None:
        self.period = 1.0 / fps
        self._next = time.monotonic()

    def wait(self) -> None:
        now = time.monotonic()
        if self._next > now:
            time.sleep(self._next - now)
        self._next = max(self._next + self.period, time.monotonic() - self.period)


class WebcamSource:
    name = "webcam"
    every_frame = False

    def __init__(
        self,
        device: str = DEFAULTS.camera.device,
        width: int = DEFAULTS.camera.width,
        height: int = DEFAULTS.camera.height,
        fps: float = DEFAULTS.camera.fps,
    ) -> None:
        self.device = int(device) if device.isdigit() else device
        self.width, self.height, self.fps = width, height, fps
        self._capture: cv2.VideoCapture | None = None
        self._count = 0

    def open(self) -> None:
        self.close()
        capture = cv2.VideoCapture(self.device)
        if not capture.isOpened():
            capture.release()
            raise SourceLost(f"cannot open webcam {self.device!r} (unplugged, or used by another program?)")
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        capture.set(cv2.CAP_PROP_FPS, self.fps)
        self._capture = capture

    def read(self) -> Frame:
        if self._capture is None:
            raise SourceLost(f"webcam {self.device!r} is not open")
        # grab, stamp, then decode: the stamp is the exposure's, not the end of the JPEG/YUV conversion
        grabbed = self._capture.grab()
        stamp = time.time()
        ok, image = self._capture.retrieve() if grabbed else (False, None)
        if not ok or image is None:
            raise SourceLost(f"webcam {self.device!r} stopped delivering frames")
        self._count += 1
        return Frame(image, stamp, self._count)

    def close(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None


class VideoFileSource:
    """A recorded video, looping or ending. `pace` is "file" (its own frame rate, as it was filmed), a
    number of frames per second, or None: as fast as it is read, every frame (`every_frame`)."""

    name = "file"

    def __init__(self, path: str, loop: bool = True, pace: str | float | None = "file") -> None:
        self.path = Path(path).expanduser()
        self.loop = loop
        self.pace = pace
        self.every_frame = pace is None
        self.fps = 30.0  # the file's frame rate once opened (30 when it does not say)
        self._capture: cv2.VideoCapture | None = None
        self._pacer: _Pacer | None = None
        self._count = 0
        self._position = 0

    def open(self) -> None:
        self.close()
        if not self.path.is_file():
            raise SourceLost(f"video file {self.path} does not exist")
        capture = cv2.VideoCapture(str(self.path))
        if not capture.isOpened():
            capture.release()
            raise SourceLost(f"cannot open video file {self.path} (not a video OpenCV can decode?)")
        self._capture = capture
        self._position = 0
        file_fps = capture.get(cv2.CAP_PROP_FPS)
        self.fps = file_fps if 0 < file_fps <= 240 else 30.0
        rate = self.fps if self.pace == "file" else self.pace
        self._pacer = _Pacer(float(rate)) if rate is not None else None

    def read(self) -> Frame:
        if self._capture is None:
            raise SourceLost(f"video file {self.path} is not open")
        ok, image = self._capture.read()
        if not ok:
            if not self.loop:
                raise SourceEnded(f"video file {self.path} ended (camera.loop = false)")
            self.open()  # rewind by reopening: it also notices a file deleted or replaced meanwhile
            ok, image = self._capture.read()
            if not ok:
                raise SourceLost(f"video file {self.path} yields no frames (truncated or not a video?)")
        if self._pacer is not None:
            self._pacer.wait()
        self._count += 1
        # The frame number counts decoded frames (exact, unlike seeking); time = number / frame rate.
        position, self._position = self._position, self._position + 1
        return Frame(image, time.time(), self._count, video_time=position / self.fps, video_frame=position)

    def close(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None


def parse_script(text: str) -> list[tuple[dict[str, float], float]]:
    """'neutral:2,happy=0.7+fear=0.3:1.5' -> [({'neutral': 1}, 2.0), ({'happy': .7, 'fear': .3}, 1.5)]."""
    segments = []
    for item in filter(None, (part.strip() for part in text.split(","))):
        what, sep, seconds = item.rpartition(":")
        if not sep:
            raise ValueError(f"script segment {item!r} must be EXPRESSION:SECONDS or BLEND:SECONDS")
        blend: dict[str, float] = {}
        for term in what.split("+"):
            name, eq, weight = term.strip().partition("=")
            if name not in EXPRESSIONS:
                raise ValueError(
                    f"script segment {item!r}: unknown expression {name!r}; allowed: {', '.join(EXPRESSIONS)}"
                )
            blend[name] = float(weight) if eq else 1.0
        duration = float(seconds)
        if duration <= 0 or sum(blend.values()) <= 0:
            raise ValueError(f"script segment {item!r}: needs seconds > 0 and a positive weight")
        segments.append((blend, duration))
    if not segments:
        raise ValueError("an expression script needs at least one segment, e.g. 'neutral:2,happy:2'")
    return segments


class ExpressionScript:
    """Expression over time, looped: what the synthetic face shows at each moment."""

    def __init__(self, segments: list[tuple[dict[str, float], float]]) -> None:
        self.segments = segments
        self.period = sum(d for _, d in segments)

    def at(self, t: float) -> dict[str, float]:
        t %= self.period
        for blend, duration in self.segments:
            if t < duration:
                return blend
            t -= duration
        return self.segments[-1][0]


class SyntheticFaceSource:
    """Renders the sticker face live. What it shows comes from `set_expression` (the scripted observer, a
    calibration prompt) or, when nothing was set, from an `ExpressionScript`. The head sways slowly and the
    light drifts, scaled by `motion` and `noise` (0 = a still, clean face; 1 = the accuracy benchmark's range)."""

    name = "synthetic"
    every_frame = False

    def __init__(
        self,
        width: int = DEFAULTS.camera.width,
        height: int = DEFAULTS.camera.height,
        fps: float = DEFAULTS.camera.fps,
        sticker_hue: int = DEFAULTS.camera.synthetic_hue,
        noise: float = DEFAULTS.camera.synthetic_noise,
        motion: float = DEFAULTS.camera.synthetic_motion,
        script: ExpressionScript | None = None,
        identity: FaceIdentity | None = None,
        seed: int = 0,
        look: str = "stickers",
    ) -> None:
        """`look`: "stickers" (the rendered face with 9 blue stickers) or "photo" (a real photograph warped
        to the expression, for the markerless tracker; `rig.recognition.photo_face`, needs scikit-image)."""
        self.width, self.height = width, height
        self.look = look
        self.sticker_hue = sticker_hue
        self.noise, self.motion = noise, motion
        self.script = script
        self.identity = identity or FaceIdentity()
        self._rng = np.random.default_rng(seed)
        self._pacer = _Pacer(fps)
        self._override: dict[str, float] | None = None
        self._move: tuple[str, int, int] | None = None
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        self._count = 0
        self.last_blend: dict[str, float] = {"neutral": 1.0}

    def set_expression(self, blend: Mapping[str, float] | None, move: tuple[str, int, int] | None = None) -> None:
        """Show `blend` from the next frame on (a reaction to paced `move`, if given); None goes back to the
        script (or neutral)."""
        with self._lock:
            self._override = dict(blend) if blend is not None else None
            self._move = move if blend is not None else None

    def _choice(self, t: float) -> tuple[dict[str, float], tuple[str, int, int] | None]:
        with self._lock:
            if self._override is not None:
                return self._override, self._move
        return (self.script.at(t) if self.script is not None else {"neutral": 1.0}), None

    def scene_at(self, t: float) -> FaceScene:
        m, n = self.motion, self.noise
        two_pi = 2 * np.pi
        cx, cy = self.width / 2, self.height * 0.52
        return FaceScene(
            width=self.width,
            height=self.height,
            center=(cx + m * 50 * np.sin(two_pi * 0.13 * t), cy + m * 30 * np.sin(two_pi * 0.07 * t + 1)),
            scale=(self.height / 480) * float(np.exp(m * 0.15 * np.sin(two_pi * 0.05 * t))),
            roll_deg=m * 12 * np.sin(two_pi * 0.11 * t + 2),
            yaw_deg=m * 8 * np.sin(two_pi * 0.09 * t),
            pitch_deg=m * 6 * np.sin(two_pi * 0.06 * t + 0.5),
            gain=1.0 - n * 0.25 * (1 + np.sin(two_pi * 0.03 * t)) / 2,
            gradient=n * 0.4 * np.sin(two_pi * 0.02 * t),
            blur_sigma=n * 0.8,
            noise_sigma=1.0 + n * 5.0,
            sticker_hue=self.sticker_hue,
            identity=self.identity,
        )

    def open(self) -> None:
        self._pacer = _Pacer(1.0 / self._pacer.period)

    def read(self) -> Frame:
        self._pacer.wait()
        return self.render_now()

    def render_now(self, blend: Mapping[str, float] | None = None, move: tuple[str, int, int] | None = None) -> Frame:
        """One frame, unpaced: of `blend` (a reaction to `move`) when given, else of what the face shows now
        (frame per move renders one for each move this way)."""
        # One stamp for the choice and the pixels: the expression is read, then rendered from that reading,
        # so a frame stamped after a move never shows the face from before it.
        stamp = time.time()
        t = time.monotonic() - self._t0
        if blend is None:
            blend, move = self._choice(t)
        blend = dict(blend)
        if self.look == "photo":
            from rig.recognition.photo_face import render_photo  # scikit-image: only for this look

            image = render_photo(blend, self.scene_at(t), self._rng)
        else:
            image, _ = render(blend, self.scene_at(t), self._rng)
        self.last_blend = blend
        self._count += 1
        return Frame(image, stamp, self._count, move=move)

    def close(self) -> None:
        pass


class HeadFilmSource(SyntheticFaceSource):
    """A camera filming the robot head (rig/recognition/head_render.py): renders the newest pose given to `show` (from
    `head/state`: the measured joints and eye colour), swaying and lit as the synthetic face is. The child
    robot of docs/teaching.md looks at its parent's head through this source."""

    name = "head"

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        from firmware_protocol.joints import NEUTRAL_RGB

        self._joints: dict[str, float] = {}
        self._rgb: tuple[int, int, int] = NEUTRAL_RGB

    def set_expression(self, blend: Mapping[str, float] | None, move: tuple[str, int, int] | None = None) -> None:
        """A calibration prompt without a head process (`earl calibrate --user head`): show the head's own
        pose for the prompted expression (neutral, its joy, its fear; rig/teach/valence.py)."""
        if blend:
            from rig.head.pad import pad_to_pose
            from rig.emotion.tdrl import calibration_pads

            pose = pad_to_pose(*calibration_pads()[max(blend, key=blend.get)])
            self.show(pose.joints, pose.rgb)

    def show(self, joints: Mapping[str, float], rgb: tuple[int, int, int]) -> None:
        """The head's pose from now on (the newest head/state)."""
        with self._lock:
            self._joints, self._rgb = dict(joints), tuple(rgb)

    def render_now(self, blend: Mapping[str, float] | None = None, move: tuple[str, int, int] | None = None) -> Frame:
        """One frame of the head as it is now (`blend` is ignored: the head shows what it shows)."""
        stamp = time.time()
        with self._lock:
            joints, rgb = self._joints, self._rgb
        return self.film(joints, rgb, time.monotonic() - self._t0, stamp, move)

    def film(
        self,
        joints: Mapping[str, float],
        rgb: tuple[int, int, int],
        t: float,
        stamp: float | None = None,
        move: tuple[str, int, int] | None = None,
    ) -> Frame:
        """The frame of a given pose at scene time `t` (seconds: the sway and light follow it)."""
        from rig.recognition.head_render import render_head

        image, _ = render_head(joints, rgb, self.scene_at(t), self._rng, marker_hue=self.sticker_hue)
        self._count += 1
        return Frame(image, time.time() if stamp is None else stamp, self._count, move=move)
