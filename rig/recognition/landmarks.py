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


class LandmarkModelMissing(RuntimeError):
    """The landmark model is not installed (the `face-recognition-models` package)."""


def predictor_path() -> Path:
    # Located without importing the package: its __init__ needs pkg_resources, which new setuptools lack.
    spec = importlib.util.find_spec("face_recognition_models")
    if spec is None or not spec.submodule_search_locations:
        raise LandmarkModelMissing("camera.tracker = 'landmarks' needs the face-recognition-models package "
                                   "(pip install face-recognition-models)")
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

    def __init__(self, detect_every: int = DEFAULTS.camera.landmark_detect_every) -> None:
        if detect_every < 1:
            raise ValueError(f"detect_every must be >= 1, got {detect_every}")
        self.detect_every = detect_every
        self._detector, self._predictor = _models()
        self._landmarks: np.ndarray | None = None  # (68, 2) of the last tracked frame
        self._box_in_landmarks: tuple[float, float, float] = (0.0, 0.0, 1.0)  # centre offset x, y; size
        self._frames_since_detection = 0
        self.detections = 0  # how often the detector ran (for benchmarks)

    def reset(self) -> None:
        self._landmarks = None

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
        if box is None:
            self._landmarks = None
            return Constellation(found=False)
        landmarks = np.array([(p.x, p.y) for p in self._predictor(gray, box).parts()], dtype=float)
        if detecting:
            # Remember where the detector put its box relative to the landmarks, so carried boxes frame
            # the face the way the predictor was trained on.
            centre, size = _landmark_frame(landmarks)
            self._box_in_landmarks = ((box.center().x - centre[0]) / size, (box.center().y - centre[1]) / size,
                                      box.width() / size)
        self._landmarks = landmarks
        return constellation_from_landmarks(landmarks)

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
                region = gray[y0:box.bottom() + margin // 2 + 1, x0:box.right() + margin // 2 + 1]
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
        return dlib.rectangle(int(round(cx - half)), int(round(cy - half)), int(round(cx + half)),
                              int(round(cy + half)))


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
    return Constellation(found=True, points=normalise(image_points), image_points=image_points,
                         roll=float(np.arctan2(axis[1], axis[0])), scale=scale, blobs=0)
