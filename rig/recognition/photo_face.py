"""A real photograph made to look happy or fearful, for testing the landmarks tracker without a person.

The face is scikit-image's `data.astronaut()` (a public-domain NASA portrait of Eileen Collins that ships
inside the package). Its 68 landmarks are found once; an expression moves them by action-unit-like
offsets in units of the brow span (happy: lip corners up and out; fear: brows up and together, mouth
stretched, jaw dropped) and the photograph is warped smoothly (thin-plate spline) so they land there.
A `FaceScene` then places the face in a 640x480 frame with head motion (translation, roll, scale, yaw as
horizontal foreshortening), light, blur and noise, exactly as for the rendered sticker face.

This measures whether landmarks + calibration + recognizer read these geometric changes through head
motion and camera noise. It does not measure accuracy on real people's expressions: a warped photograph
is not a smiling person. scikit-image is a test/bench dependency, imported only here.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping

import cv2
import numpy as np
from scipy.interpolate import RBFInterpolator

from rig.messages import EXPRESSIONS
from rig.recognition.synthetic import FaceScene, film

FACE_ZOOM = 1.8  # the photograph's face is ~90 px wide; a webcam at 60 cm sees ~160 px
BROW_LEFT, BROW_RIGHT = range(17, 22), range(22, 27)
MOUTH = range(48, 68)
LOWER_LIP = (55, 56, 57, 58, 59, 65, 66, 67)
CHIN = range(4, 13)
STILL = (*range(0, 4), *range(13, 17), *range(27, 48))  # jaw sides, nose and eyes do not move


@functools.cache
def photograph() -> tuple[np.ndarray, np.ndarray]:
    """The astronaut photograph (BGR, 512x512) and its 68 landmarks (found once with the real tracker)."""
    from skimage import data

    from rig.recognition.landmarks import LandmarkTracker

    image = cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR)
    tracker = LandmarkTracker(detect_every=1)
    if not tracker.track(image).found or tracker.last_landmarks is None:
        raise RuntimeError("no face found in skimage.data.astronaut()")
    return image, tracker.last_landmarks


def expression_offsets(landmarks: np.ndarray, expression: str, amplitude: float = 1.0) -> np.ndarray:
    """(68, 2) pixel offsets of the landmarks for one pure expression."""
    left = landmarks[list(BROW_LEFT)].mean(axis=0)
    right = landmarks[list(BROW_RIGHT)].mean(axis=0)
    span = float(np.hypot(*(right - left)))
    offsets = np.zeros_like(landmarks)
    mouth = landmarks[list(MOUTH)]
    centre_x, half_width = (mouth[:, 0].min() + mouth[:, 0].max()) / 2, np.ptp(mouth[:, 0]) / 2
    for i in MOUTH:
        u = (landmarks[i, 0] - centre_x) / half_width  # -1 left corner .. 1 right corner
        if expression == "happy":
            offsets[i] = (0.12 * u, -0.14 * u * u)
        elif expression == "fear":
            offsets[i] = (0.09 * u, 0.07 * u * u + (0.19 * (1 - u * u) if i in LOWER_LIP else -0.02))
    if expression == "fear":
        for brow, towards in ((BROW_LEFT, 1.0), (BROW_RIGHT, -1.0)):
            for k, i in enumerate(brow):
                inner = k / 4 if towards > 0 else 1 - k / 4  # 0 at the outer end, 1 at the inner end
                offsets[i] = (towards * 0.06 * inner, -(0.12 + 0.08 * inner))
        for i in CHIN:
            offsets[i] = (0.0, 0.15 * (1 - abs(i - 8) / 5))
    elif expression == "happy":
        offsets[list(BROW_LEFT) + list(BROW_RIGHT)] = (0.0, -0.02)
    return offsets * span * amplitude


def warp(image: np.ndarray, landmarks: np.ndarray, offsets: np.ndarray, step: int = 8) -> np.ndarray:
    """The image warped so that each landmark moves by its offset (the border stays put)."""
    height, width = image.shape[:2]
    border = np.array(
        [(x, y) for x in np.linspace(0, width - 1, 9) for y in (0, height - 1)]
        + [(x, y) for y in np.linspace(0, height - 1, 9)[1:-1] for x in (0, width - 1)]
    )
    moved = [i for i in range(len(landmarks)) if i not in STILL or np.any(offsets[i])]
    targets = np.vstack([landmarks[moved] + offsets[moved], landmarks[list(STILL)], border])
    shifts = np.vstack([offsets[moved], np.zeros((len(STILL) + len(border), 2))])
    field = RBFInterpolator(targets, shifts, kernel="thin_plate_spline")
    gy, gx = np.mgrid[0:height:step, 0:width:step]
    coarse = field(np.column_stack([gx.ravel(), gy.ravel()])).reshape(*gx.shape, 2).astype(np.float32)
    fine = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_LINEAR)
    xs, ys = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
    # Inverse mapping: the output pixel at x shows the source pixel at x - shift(x).
    return cv2.remap(image, xs - fine[..., 0], ys - fine[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


@functools.cache
def expression_photograph(expression: str, amplitude: float = 1.0) -> np.ndarray:
    image, landmarks = photograph()
    if expression == "neutral":
        return image
    return warp(image, landmarks, expression_offsets(landmarks, expression, amplitude))


def render_photo(
    blend: Mapping[str, float],
    scene: FaceScene | None = None,
    rng: np.random.Generator | None = None,
    amplitude: float = 1.0,
) -> np.ndarray:
    """One BGR frame of the photographed face showing the blend's dominant expression (at `amplitude`
    times the full offsets), filmed in `scene`."""
    scene = scene or FaceScene()
    rng = rng or np.random.default_rng()
    expression = max(EXPRESSIONS, key=lambda e: blend.get(e, 0.0))
    source = expression_photograph(expression, amplitude)
    _, landmarks = photograph()
    face_centre = (landmarks.min(axis=0) + landmarks.max(axis=0)) / 2
    zoom = FACE_ZOOM * scene.scale * scene.height / 480
    roll, squeeze = np.radians(scene.roll_deg), np.cos(np.radians(scene.yaw_deg))
    c, s = np.cos(roll), np.sin(roll)
    linear = zoom * np.array([[c, -s], [s, c]]) @ np.diag([squeeze, np.cos(np.radians(scene.pitch_deg))])
    matrix = np.hstack([linear, (np.asarray(scene.center) - linear @ face_centre)[:, None]])
    image = cv2.warpAffine(
        source, matrix, (scene.width, scene.height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    return film(image, scene, rng)


def no_face_frame(rng: np.random.Generator, width: int = 640, height: int = 480) -> np.ndarray:
    """A frame of the same photograph without a face: its lower part (the suit, a flag), with pixel noise;
    what a camera shows when the participant has left (a cut, in a test video)."""
    image, _ = photograph()
    frame = cv2.resize(image[330:, :], (width, height), interpolation=cv2.INTER_LINEAR).astype(np.float32)
    return np.clip(frame + rng.normal(0, 3, frame.shape), 0, 255).astype(np.uint8)
