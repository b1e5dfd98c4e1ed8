"""PAD (pleasure, arousal, dominance, each in [-1, 1]) -> head pose and eye colour. See docs/head.md.

The mapping is continuous and needs no emotion categories: every joint is a clipped linear blend of
P, A and D, and the eye colour walks a colour wheel with the angle of (P, A) on the affect circumplex,
its saturation growing with how far from neutral the state is. Categories appear only in `EMOTIONS`,
literature PAD values used to check that different emotions look different.
"""

from __future__ import annotations

import bisect
import colorsys
import math
from dataclasses import dataclass

import numpy as np

from firmware_protocol.joints import JOINT_NAMES, NEUTRAL_RGB

# Russell & Mehrabian (1977), "Evidence for a three-factor theory of emotions", J. Res. Personality 11,
# as tabulated by later PAD work (e.g. Gebhard 2005, ALMA; Hoffmann et al. 2012).
EMOTIONS: dict[str, tuple[float, float, float]] = {
    "happy": (0.81, 0.51, 0.46),
    "afraid": (-0.64, 0.60, -0.43),
    "angry": (-0.51, 0.59, 0.25),
    "relaxed": (0.68, -0.46, 0.06),
    "bored": (-0.65, -0.62, -0.33),
    "surprised": (0.40, 0.67, -0.13),
}

# joint -> weights on (P, A, D). Why each: mouth corners follow pleasure (smile/frown); eyelids open
# with arousal and slant up (outer corner) with dominance, droop when bored; ears prick up with arousal
# and dominance and flatten in fear; gaze rises with dominance and arousal, drops when bored or afraid.
WEIGHTS: dict[str, tuple[float, float, float]] = {
    "eyes": (0.0, 0.4, 0.5),
    "left_ear": (0.3, 0.5, 0.5),
    "right_ear": (0.3, 0.5, 0.5),
    "lips": (0.9, 0.0, 0.15),
    "left_eyelid": (-0.1, 0.6, 0.35),
    "right_eyelid": (-0.1, 0.6, 0.35),
}
_ROWS = tuple((name, *WEIGHTS[name]) for name in JOINT_NAMES)

# Colour wheel over the (P, A) angle, degrees -> hue degrees; hue falls steadily (one full turn) so
# the wheel has no seam: content yellow-green, happy yellow, alert orange, angry/afraid red,
# miserable violet, bored blue, sleepy cyan, relaxed green.
_ANGLES = (-180.0, -135.0, -90.0, -45.0, 0.0, 45.0, 90.0, 135.0, 180.0)
_HUES = (270.0, 230.0, 190.0, 140.0, 100.0, 50.0, 30.0, 0.0, -90.0)


@dataclass(frozen=True)
class HeadPose:
    joints: dict[str, float]  # normalised [-1, 1], JOINT_NAMES
    rgb: tuple[int, int, int]

    def vector(self) -> np.ndarray:
        """Joints then colour (each channel / 255): the space in which poses are compared."""
        return np.array([self.joints[n] for n in JOINT_NAMES] + [c / 255 for c in self.rgb])


NEUTRAL_POSE = HeadPose({name: 0.0 for name in JOINT_NAMES}, NEUTRAL_RGB)


def _clip(value: float) -> float:
    return min(1.0, max(-1.0, value))


def _hue(angle: float) -> float:
    """Piecewise-linear colour wheel over the (P, A) angle in degrees [-180, 180]."""
    i = min(max(bisect.bisect_right(_ANGLES, angle) - 1, 0), len(_ANGLES) - 2)
    t = (angle - _ANGLES[i]) / (_ANGLES[i + 1] - _ANGLES[i])
    return (_HUES[i] + t * (_HUES[i + 1] - _HUES[i])) % 360.0


def eye_colour(pleasure: float, arousal: float, dominance: float) -> tuple[int, int, int]:
    strength = min(1.0, math.hypot(pleasure, arousal))
    hue = _hue(math.degrees(math.atan2(arousal, pleasure)))
    # Dominance deepens the colour (anger a full red) and submission pales it (fear goes white).
    saturation = strength * (0.75 + 0.25 * dominance)
    brightness = 0.3 + 0.7 * (arousal + 1) / 2  # calm eyes glow dimly, aroused ones shine
    rgb = colorsys.hsv_to_rgb(hue / 360.0, saturation, brightness)
    # Blend from the neutral dim white so that PAD = 0 gives exactly the firmware's neutral colour.
    r, g, b = (
        int(round(min(1.0, max(0.0, (1 - strength) * n / 255 + strength * c)) * 255)) for n, c in zip(NEUTRAL_RGB, rgb)
    )
    return r, g, b


def pad_to_pose(pleasure: float, arousal: float, dominance: float) -> HeadPose:
    """The head pose for a PAD state; inputs outside [-1, 1] (or NaN) are clipped (NaN counts as 0)."""
    p, a, d = (0.0 if math.isnan(v) else _clip(v) for v in (pleasure, arousal, dominance))
    joints = {name: _clip(wp * p + wa * a + wd * d) for name, wp, wa, wd in _ROWS}
    return HeadPose(joints, eye_colour(p, a, d))
