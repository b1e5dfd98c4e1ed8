"""Markerless tracking: dlib's face detector and 68-point landmark predictor, no stickers.

The predictor file ships inside the `face-recognition-models` package (no download at run time). The nine
sticker positions are read off the landmarks (`STICKER_LANDMARKS`), so `LandmarkTracker.track(image)`
returns the same `Constellation` as the sticker tracker and calibration, prototypes and the recognizer are
shared. The face detector (tens of milliseconds on a whole frame) runs every `detect_every` frames, first
in a region around the last face (a few times cheaper) and on the whole frame only when the face is not
there; in between the landmarks are predicted (a few milliseconds) in a box carried over from the
previous frame's landmarks, placed the way the detector placed its box around them, so the full-rate
path stays cheap. A detection
that finds no face ends the tracking: no face is reported until a detection finds one again.

Between detections nothing else says the face is still there: the predictor puts 68 landmarks into any
box, so a cut to a frame without a face, or a head that jumped out of the carried box, read as a face (and
as an expression) until the next detection. So every carried frame gets a presence check first: the
box's content, shrunk to PATCH x PATCH grey pixels, is compared with the same box of the previous frame
(normalised cross-correlation). A face in a box moves and changes a little from one frame to the next;
a cut or a jump replaces it. Below PRESENT_CORRELATION the detector runs on this frame at once (around
the face, then the whole frame), so a frame without a face is never reported as one.

dlib is imported here only: the camera imports this module only when `camera.tracker = "landmarks"`.
"""

from __future__ import annotations

import functools
import importlib.util
from pathlib import Path

import cv2
import dlib
import numpy as np

from rig.config import DEFAULTS
from rig.recognition.face_geometry import normalise
from rig.recognition.tracking import Constellation

# 68-point (iBUG 300-W) indices of the sticker positions, in POINT_NAMES order: nose tip; the brows' image
# left outer/inner and image right inner/outer ends; the mouth corners; the top of the upper lip and the
# bottom of the lower lip.
STICKER_LANDMARKS = (30, 17, 21, 22, 26, 48, 54, 51, 57)
PREDICTOR_FILE = "shape_predictor_68_face_landmarks.dat"
PATCH = 24  # pixels a side of the presence check's shrunken box
# Between the two: consecutive frames of one face in the carried box correlated at least 0.81 (median
# 0.997) and cuts and jumps at most 0.31 on bench/landmarks_accuracy.py --cuts (seed 2027). A false
# alarm costs one detection, never a wrong reading.
PRESENT_CORRELATION = 0.7


class LandmarkModelMissing(RuntimeError):
    """The landmark model is not installed (the `face-recognition-models` package)."""


def predictor_path() -> Path:
    # Located without importing the package: its __init__ needs pkg_resources, which new setuptools lack.
    spec = importlib.util.find_spec("face_recognition_models")
    if spec is None or not spec.submodule_search_locations:
        raise LandmarkModelMissing(
            "camera.tracker = 'landmarks' needs the face-recognition-models package "
            "(pip install face-recognition-models)"
        )
    path = Path(spec.submodule_search_locations[0]) / "models" / PREDICTOR_FILE
    if not path.is_file():
        raise LandmarkModelMissing(f"the landmark model {path} is missing; reinstall face-recognition-models")
    return path


@functools.cache
def _models():
    """The detector and the 100 MB predictor, loaded once per process (seconds) and shared by trackers."""
    return dlib.get_frontal_face_detector(), dlib.shape_predictor(str(predictor_path()))


class LandmarkTracker:
    """Stateful: remembers the last landmarks and how the detector's box sat around them."""

    def __init__(self, detect_every: int = DEFAULTS.camera.landmark_detect_every, check_presence: bool = True) -> None:
        if detect_every < 1:
            raise ValueError(f"detect_every must be >= 1, got {detect_every}")
        self.detect_every = detect_every
        self.check_presence = check_presence  # off only to measure what it costs and saves (the bench)
        self._patch: np.ndarray | None = None  # the previous frame's box, shrunk and normalised
        self.presence_detections = 0  # detections the presence check asked for (for benchmarks)
        self._detector, self._predictor = _models()
        self._landmarks: np.ndarray | None = None  # (68, 2) of the last tracked frame
        self._box_in_landmarks: tuple[float, float, float] = (0.0, 0.0, 1.0)  # centre offset x, y; size
        self._frames_since_detection = 0
        self.detections = 0  # how often the detector ran (for benchmarks)

    def reset(self) -> None:
        self._landmarks = self._patch = None

    @property
    def last_landmarks(self) -> np.ndarray | None:
        """The 68 landmarks (image pixels) of the last frame with a face, None after a frame without."""
        return None if self._landmarks is None else self._landmarks.copy()

    def track(self, image: np.ndarray) -> Constellation:
        if image is None or image.ndim != 3 or image.shape[2] != 3 or image.size == 0:
            return Constellation(found=False)
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        detecting = self._landmarks is None or self._frames_since_detection + 1 >= self.detect_every
        if detecting:
            box = self._detect(gray)
        else:
            box = self._carried_box(gray.shape)
            self._frames_since_detection += 1
            if box is not None and self.check_presence and not self._still_there(gray, box):
                self.presence_detections += 1
                detecting, box = True, self._detect(gray)
        if box is None:
            self._landmarks = self._patch = None
            return Constellation(found=False)
        self._patch = _patch(gray, box)
        landmarks = np.array([(p.x, p.y) for p in self._predictor(gray, box).parts()], dtype=float)
        if detecting:
            # Remember where the detector put its box relative to the landmarks, so carried boxes frame
            # the face the way the predictor was trained on.
            centre, size = _landmark_frame(landmarks)
            self._box_in_landmarks = (
                (box.center().x - centre[0]) / size,
                (box.center().y - centre[1]) / size,
                box.width() / size,
            )
        self._landmarks = landmarks
        return constellation_from_landmarks(landmarks)

    def _still_there(self, gray: np.ndarray, box) -> bool:
        """Whether the carried box holds what the previous frame's box held (a face, then)."""
        if self._patch is None:
            return False
        now = _patch(gray, box)
        return now is not None and float(np.mean(now * self._patch)) >= PRESENT_CORRELATION

    def _detect(self, gray: np.ndarray):
        self.detections += 1
        self._frames_since_detection = 0
        if self._landmarks is not None:
            # Look around the face first (a region twice the carried box: a few times cheaper than the
            # whole frame); the whole frame only when it is not there.
            box = self._carried_box(gray.shape)
            if box is not None:
                margin = box.width()
                x0, y0 = max(0, box.left() - margin // 2), max(0, box.top() - margin // 2)
                region = gray[y0 : box.bottom() + margin // 2 + 1, x0 : box.right() + margin // 2 + 1]
                found = self._largest(region)
                if found is not None:
                    return dlib.translate_rect(found, dlib.point(x0, y0))
        return self._largest(gray)

    def _largest(self, gray: np.ndarray):
        boxes = self._detector(np.ascontiguousarray(gray), 0)
        if len(boxes) == 0:
            return None
        return max(boxes, key=lambda b: b.area())  # the participant is the nearest (largest) face

    def _carried_box(self, shape: tuple[int, int]):
        centre, size = _landmark_frame(self._landmarks)
        dx, dy, width = self._box_in_landmarks
        half = width * size / 2
        cx, cy = centre[0] + dx * size, centre[1] + dy * size
        height, width_px = shape
        if not (0 <= cx < width_px and 0 <= cy < height) or half < 4:
            return None  # the face left the image
        return dlib.rectangle(
            int(round(cx - half)), int(round(cy - half)), int(round(cx + half)), int(round(cy + half))
        )


def _patch(gray: np.ndarray, box) -> np.ndarray | None:
    """The box's pixels shrunk to PATCH x PATCH, zero mean and unit variance (None: empty or flat)."""
    height, width = gray.shape
    x0, y0 = max(0, box.left()), max(0, box.top())
    x1, y1 = min(width, box.right() + 1), min(height, box.bottom() + 1)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return None
    small = cv2.resize(gray[y0:y1, x0:x1], (PATCH, PATCH), interpolation=cv2.INTER_AREA).astype(np.float32)
    spread = float(small.std())
    return None if spread < 1e-3 else (small - small.mean()) / spread


def _landmark_frame(landmarks: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and size of a landmark set (size: the larger side of their bounding box)."""
    low, high = landmarks.min(axis=0), landmarks.max(axis=0)
    return (low + high) / 2, float(max(high - low))


def constellation_from_landmarks(landmarks: np.ndarray) -> Constellation:
    image_points = landmarks[list(STICKER_LANDMARKS)]
    left, right = (image_points[1] + image_points[2]) / 2, (image_points[3] + image_points[4]) / 2
    axis = right - left
    scale = float(np.hypot(*axis))
    if scale < 1e-6:
        return Constellation(found=False)
    return Constellation(
        found=True,
        points=normalise(image_points),
        image_points=image_points,
        roll=float(np.arctan2(axis[1], axis[0])),
        scale=scale,
        blobs=0,
    )
