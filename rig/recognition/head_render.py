"""The robot head drawn as a camera sees it: its measured joints and eye colour, with 9 blue markers.

The head carries stickers where the sticker tracker expects a face's (rig/recognition/face_geometry.py):
a marker on the nose nub, two on each eyelid (outer and inner end, where a face's brows are), one on each
mouth corner and one on the middle of each lip. So the tracker, the calibration wizard and the recogniser
work on the head unchanged, and a child robot can be calibrated on its parent's own poses
(`earl calibrate --user head`). The markers move with the joints (firmware_protocol/joints.py): an eyelid's
+1 lifts its outer end (and opens the lid a little), the lips' +1 lifts the mouth corners (a smile). The
ears and the gaze are drawn but carry no marker (the tracker reads 9 points); the eye colour is the
LEDs' light on the irises. The irises are far bigger than a marker, so a blue eye colour is never taken
for one (the tracker keeps blobs of a marker's size).

The scene (position, scale, roll, light, blur, noise) is the synthetic face's `FaceScene`, drawn by the
same projection and camera model, so everything measured on the synthetic face holds here too.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

from firmware_protocol.joints import JOINT_NAMES, NEUTRAL_RGB
from rig.head.pad import HeadPose
from rig.recognition.synthetic import SUBPIXEL_BITS, FaceScene, _ellipse, _fixed, film, project

SHELL_BGR = (205, 205, 200)  # light grey plastic: no hue the tracker looks for
SHELL_EDGE_BGR = (150, 150, 148)
EAR_BGR = (90, 90, 95)
LID_BGR = (70, 70, 75)
SOCKET_BGR = (30, 30, 30)
PUPIL_BGR = (15, 15, 15)
MOUTH_BGR = (60, 60, 150)
BACKGROUND_BGR = (120, 125, 130)
MARKER_RADIUS = 6.0  # pixels at scale 1, as the synthetic face's stickers
MARKER_HUE = 110  # OpenCV hue of the markers: the tracker's default blue

# Where the 9 markers sit with every joint at 0 (face frame: pixels at scale 1, nose at the origin, y down),
# in the tracker's order: nose, left lid outer, left lid inner, right lid inner, right lid outer,
# mouth left, mouth right, upper lip, lower lip. Close to the average face, so the tracker's plausibility
# check (within 0.6 brow spans of the average face's expressions) accepts every pose.
NEUTRAL_MARKERS = np.array(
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
EYE_CENTRES = ((-43.0, -55.0), (43.0, -55.0))
IRIS_RADIUS = 16.0  # area ~800 px: more than 4 markers' worth, so never a marker candidate
LID_LIFT_OUTER = 10.0  # pixels the outer end of an eyelid rises at +1
LID_LIFT_INNER = 3.0  # ... and its inner end (the lid opens a little as it slants)
CORNER_LIFT = 12.0  # pixels the mouth corners rise at lips +1
CORNER_OUT = 4.0  # ... and move outwards (a smile widens the mouth)
LOWER_LIP_DROP = 4.0  # the lower lip's middle drops as the corners rise (the mouth opens into a smile)
GAZE_TRAVEL = 7.0  # pupil travel at eyes +-1
EAR_SWING_DEG = 35.0  # ear rotation at +-1


def _joint(joints: Mapping[str, float], name: str) -> float:
    value = float(joints.get(name, 0.0))
    return 0.0 if not np.isfinite(value) else min(1.0, max(-1.0, value))


def head_markers(joints: Mapping[str, float]) -> np.ndarray:
    """The 9 markers' face-frame positions for a joint pose (normalised, missing joints neutral)."""
    points = NEUTRAL_MARKERS.copy()
    left, right = _joint(joints, "left_eyelid"), _joint(joints, "right_eyelid")
    points[1, 1] -= LID_LIFT_OUTER * left
    points[2, 1] -= LID_LIFT_INNER * left
    points[3, 1] -= LID_LIFT_INNER * right
    points[4, 1] -= LID_LIFT_OUTER * right
    lips = _joint(joints, "lips")
    points[5] += (-CORNER_OUT * lips, -CORNER_LIFT * lips)
    points[6] += (CORNER_OUT * lips, -CORNER_LIFT * lips)
    points[8, 1] += LOWER_LIP_DROP * max(lips, 0.0)
    return points


def _lit_iris(rgb: tuple[int, int, int]) -> tuple[int, int, int]:
    r, g, b = (int(c) for c in rgb)
    return (b, g, r)


def render_head(
    joints: Mapping[str, float],
    rgb: tuple[int, int, int] = NEUTRAL_RGB,
    scene: FaceScene | None = None,
    rng: np.random.Generator | None = None,
    marker_hue: int = MARKER_HUE,
) -> tuple[np.ndarray, np.ndarray]:
    """One BGR frame of the head; returns (image, true marker centres in image pixels, shape (9, 2))."""
    scene = scene or FaceScene()
    rng = rng or np.random.default_rng()
    markers = head_markers(joints)
    image = np.empty((scene.height, scene.width, 3), np.uint8)
    image[:] = BACKGROUND_BGR

    def poly(points: np.ndarray, color, depth: float = 0.0) -> None:
        projected = project(np.asarray(points, float), scene)
        cv2.fillPoly(image, [_fixed(projected)], color, cv2.LINE_AA, SUBPIXEL_BITS)

    # Ears first (behind the shell): flaps hinged at the shell's top corners, +1 lifts the outer edge.
    for side, name in ((-1, "left_ear"), (1, "right_ear")):
        angle = np.radians(side * -EAR_SWING_DEG * _joint(joints, name))
        flap = np.array([(0.0, 0.0), (side * 70.0, -30.0), (side * 78.0, -10.0), (side * 10.0, 18.0)])
        c, s = np.cos(angle), np.sin(angle)
        hinge = np.array((side * 95.0, -120.0))
        poly(flap @ np.array([[c, -s], [s, c]]).T + hinge, EAR_BGR)
    poly(_ellipse(0, -20, 132, 150), SHELL_EDGE_BGR)
    poly(_ellipse(0, -20, 126, 144), SHELL_BGR)
    gaze = -GAZE_TRAVEL * _joint(joints, "eyes")
    iris = _lit_iris(rgb)
    for ex, ey in EYE_CENTRES:
        poly(_ellipse(ex, ey, IRIS_RADIUS + 4, IRIS_RADIUS + 4), SOCKET_BGR)
        poly(_ellipse(ex, ey, IRIS_RADIUS, IRIS_RADIUS), iris)
        poly(_ellipse(ex, ey + gaze, 6, 6), PUPIL_BGR)
    for outer, inner in ((markers[1], markers[2]), (markers[4], markers[3])):
        direction = (inner - outer) / np.hypot(*(inner - outer))
        normal = np.array((direction[1], -direction[0]))
        normal *= np.sign(-normal[1]) or 1.0  # pointing up
        ends = (outer - 8 * direction, inner + 8 * direction)
        poly(
            np.array([ends[0] + 8 * normal, ends[1] + 8 * normal, ends[1] - 8 * normal, ends[0] - 8 * normal]), LID_BGR
        )
    poly(np.array([(0, -30), (-10, 4), (10, 4)], float), SHELL_EDGE_BGR)  # the nose nub
    left, right, upper, lower = markers[5], markers[6], markers[7], markers[8]
    mouth = np.array(
        [
            left,
            (left + upper) / 2 + (0, -4),
            upper + (0, -4),
            (right + upper) / 2 + (0, -4),
            right,
            (right + lower) / 2 + (0, 4),
            lower + (0, 4),
            (left + lower) / 2 + (0, 4),
        ]
    )
    poly(mouth, MOUTH_BGR)

    centres = project(markers, scene)
    marker_bgr = cv2.cvtColor(np.uint8([[[marker_hue, 220, 230]]]), cv2.COLOR_HSV2BGR)[0, 0]
    radius = int(round(MARKER_RADIUS * scene.scale * (1 << SUBPIXEL_BITS)))
    for cx, cy in _fixed(centres).reshape(-1, 2):
        cv2.circle(image, (int(cx), int(cy)), radius, tuple(int(v) for v in marker_bgr), -1, cv2.LINE_AA, SUBPIXEL_BITS)
    return film(image, scene, rng), centres


def render_pose(pose: HeadPose, scene: FaceScene | None = None, rng: np.random.Generator | None = None) -> np.ndarray:
    """The image of a commanded pose (settled: the head reached it)."""
    return render_head(pose.joints, pose.rgb, scene, rng)[0]


def measured_joints(measured: Mapping[str, float], commanded: Mapping[str, float]) -> dict[str, float]:
    """What `head/state` says the joints are: measured where reported, else commanded, else neutral."""
    return {name: float(measured.get(name, commanded.get(name, 0.0))) for name in JOINT_NAMES}
