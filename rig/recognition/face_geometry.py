"""The 9-sticker face model shared by the synthetic renderer, the tracker and the default prototypes.

Points are in a face frame: pixels at scale 1, the nose tip at the origin, x to the image's right, y down
(the rows of the image). "left" and "right" are as the camera sees the face (image left / image right).
The numbers describe an average adult face filmed at about 60 cm by a 640x480 webcam; the expression
offsets follow the facial action units that carry each expression: happy = lip-corner puller (corners up
and out), fear = inner and outer brow raisers plus lip stretcher and jaw drop (brows up and together,
mouth stretched and open).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from rig.messages import EXPRESSIONS

POINT_NAMES = (
    "nose",
    "brow_left_outer",
    "brow_left_inner",
    "brow_right_inner",
    "brow_right_outer",
    "mouth_left",
    "mouth_right",
    "upper_lip",
    "lower_lip",
)
NOSE = 0
BROWS = (1, 2, 3, 4)
MOUTH = (5, 6, 7, 8)
N_POINTS = len(POINT_NAMES)

NEUTRAL_POINTS = np.array(
    [
        (0.0, 0.0),
        (-62.0, -92.0),
        (-24.0, -96.0),
        (24.0, -96.0),
        (62.0, -92.0),
        (-36.0, 52.0),
        (36.0, 52.0),
        (0.0, 42.0),
        (0.0, 64.0),
    ]
)

EXPRESSION_OFFSETS = {
    "neutral": np.zeros((N_POINTS, 2)),
    "happy": np.array(
        [
            (0.0, 0.0),
            (0.0, -2.0),
            (0.0, -2.0),
            (0.0, -2.0),
            (0.0, -2.0),
            (-10.0, -12.0),
            (10.0, -12.0),
            (0.0, -2.0),
            (0.0, 4.0),
        ]
    ),
    "fear": np.array(
        [
            (0.0, 0.0),
            (0.0, -10.0),
            (5.0, -18.0),
            (-5.0, -18.0),
            (0.0, -10.0),
            (-8.0, 6.0),
            (8.0, 6.0),
            (0.0, -2.0),
            (0.0, 16.0),
        ]
    ),
}

# How far each point stands out of the face plane (pixels at scale 1): the nose tip moves most when the
# head turns, which is why nose-relative coordinates shift under yaw and pitch.
DEPTH = np.array([25.0, 0.0, 4.0, 4.0, 0.0, 4.0, 4.0, 8.0, 8.0])


def blend_points(blend: Mapping[str, float], base: np.ndarray = NEUTRAL_POINTS, amplitude: float = 1.0) -> np.ndarray:
    """Face-frame points for an expression blend such as {"happy": 0.7, "neutral": 0.3}.

    Weights are normalised to sum 1 (an all-zero or empty blend is neutral)."""
    weights = {e: max(0.0, float(blend.get(e, 0.0))) for e in EXPRESSIONS}
    total = sum(weights.values())
    if total <= 0:
        return base.copy()
    points = base.copy()
    for expression, w in weights.items():
        points += amplitude * (w / total) * EXPRESSION_OFFSETS[expression]
    return points


def normalise(points: np.ndarray) -> np.ndarray:
    """Nose-relative, roll-removed, scale-normalised coordinates of 9 labelled points (face frame or image).

    The reference axis joins the midpoints of the two brow pairs: for symmetric expressions it is level
    and keeps its length, so it measures roll and scale without depending on the expression."""
    left = (points[1] + points[2]) / 2
    right = (points[3] + points[4]) / 2
    axis = right - left
    scale = float(np.hypot(*axis))
    roll = float(np.arctan2(axis[1], axis[0]))
    return to_face_frame(points, points[NOSE], roll, scale)


def to_face_frame(points: np.ndarray, nose: np.ndarray, roll: float, scale: float) -> np.ndarray:
    c, s = np.cos(-roll), np.sin(-roll)
    rotation = np.array([[c, -s], [s, c]])
    return ((points - nose) @ rotation.T) / scale


def canonical_prototypes() -> dict[str, np.ndarray]:
    """Normalised constellations of the average face: the built-in prototypes used without calibration."""
    return {e: normalise(blend_points({e: 1.0})) for e in EXPRESSIONS}
