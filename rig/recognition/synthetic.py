"""A synthetic face with the 9 blue stickers, rendered with OpenCV for any blend of neutral, happy and fear.

The renderer is a real frame source for the whole chain (tracking, calibration, the bus, the agent): it
draws a face, not points. Head pose (translation, roll, yaw, pitch, scale), lighting (gain and a
side-light gradient), blur, pixel noise and the sticker hue are parameters; a `FaceIdentity` gives each
simulated user a slightly different face shape and expression amplitude, so calibration has something to
learn. `render` also returns where each sticker centre really is, for tests.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from rig.messages import EXPRESSIONS
from rig.recognition.face_geometry import DEPTH, N_POINTS, NEUTRAL_POINTS, blend_points

SKIN_BGR = (150, 180, 225)
HAIR_BGR = (25, 30, 40)
BROW_BGR = (45, 60, 80)
LIP_BGR = (110, 100, 190)
EYE_WHITE_BGR = (235, 235, 235)
IRIS_BGR = (60, 70, 40)
BACKGROUND_BGR = (120, 125, 130)
STICKER_RADIUS = 6.0  # pixels at scale 1 (a 6 mm dot at 60 cm)
SUBPIXEL_BITS = 4
MIN_STICKER_GAP = 18.0  # pixels at scale 1 between sticker centres (radius 6, plus blur and head turns)


def _min_gap(points: np.ndarray) -> float:
    d = np.hypot(*(points[:, None, :] - points[None, :, :]).transpose(2, 0, 1))
    return float(d[np.triu_indices(len(points), 1)].min())


@dataclass(frozen=True)
class FaceIdentity:
    """One simulated user's face: shape offsets of the 9 points and how strongly they express."""

    offsets: np.ndarray = field(default_factory=lambda: np.zeros((N_POINTS, 2)))
    amplitude: float = 1.0

    @classmethod
    def random(cls, seed: int, shape_sigma: float = 4.0) -> FaceIdentity:
        """A random plausible face: stickers never closer than MIN_STICKER_GAP in any expression (real
        stickers cannot overlap; drawn ones would merge into one blob)."""
        rng = np.random.default_rng(seed)
        while True:
            offsets = rng.normal(0.0, shape_sigma, (N_POINTS, 2))
            offsets[0] = 0.0  # the nose defines the origin
            identity = cls(offsets=offsets, amplitude=float(rng.uniform(0.8, 1.25)))
            if all(
                _min_gap(blend_points({e: 1.0}, identity.base, identity.amplitude)) >= MIN_STICKER_GAP
                for e in EXPRESSIONS
            ):
                return identity

    @property
    def base(self) -> np.ndarray:
        return NEUTRAL_POINTS + self.offsets


@dataclass(frozen=True)
class FaceScene:
    """Everything that decides one rendered frame besides the expression."""

    width: int = 640
    height: int = 480
    center: tuple[float, float] = (320.0, 250.0)  # image position of the nose tip
    scale: float = 1.0
    roll_deg: float = 0.0  # in-plane rotation, positive = clockwise on screen
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    gain: float = 1.0  # overall illumination
    gradient: float = 0.0  # side light: -1 dark left .. 1 dark right
    blur_sigma: float = 0.0
    noise_sigma: float = 0.0  # pixel noise, 0..255 units
    sticker_hue: int = 110  # OpenCV hue 0..179; 110-120 is blue
    identity: FaceIdentity = field(default_factory=FaceIdentity)

    def with_(self, **changes) -> FaceScene:
        return replace(self, **changes)


def random_scene(
    rng: np.random.Generator, base: FaceScene | None = None, motion: float = 1.0, noise: float = 1.0
) -> FaceScene:
    """A scene with head motion, lighting, blur and noise drawn around `base` (scaled by motion/noise)."""
    base = base or FaceScene()
    return base.with_(
        center=(base.center[0] + motion * rng.uniform(-60, 60), base.center[1] + motion * rng.uniform(-40, 40)),
        scale=base.scale * float(np.exp(motion * rng.uniform(-0.2, 0.2))),
        roll_deg=base.roll_deg + motion * rng.uniform(-15, 15),
        yaw_deg=base.yaw_deg + motion * rng.uniform(-10, 10),
        pitch_deg=base.pitch_deg + motion * rng.uniform(-10, 10),
        gain=base.gain * rng.uniform(1 - 0.35 * noise, 1 + 0.25 * noise),
        gradient=float(np.clip(base.gradient + noise * rng.uniform(-0.4, 0.4), -1, 1)),
        blur_sigma=base.blur_sigma + noise * rng.uniform(0.0, 1.2),
        noise_sigma=base.noise_sigma + noise * rng.uniform(2.0, 8.0),
    )


def project(points: np.ndarray, scene: FaceScene) -> np.ndarray:
    """Face-frame points (with their depth) to image pixels: foreshortening by yaw/pitch, roll, scale."""
    yaw, pitch, roll = np.radians([scene.yaw_deg, scene.pitch_deg, scene.roll_deg])
    depth = DEPTH if len(points) == N_POINTS else np.zeros(len(points))
    x = points[:, 0] * np.cos(yaw) + depth * np.sin(yaw)
    y = points[:, 1] * np.cos(pitch) + depth * np.sin(pitch)
    c, s = np.cos(roll), np.sin(roll)
    xr, yr = c * x - s * y, s * x + c * y
    return np.column_stack([xr, yr]) * scene.scale + np.asarray(scene.center)


def _ellipse(cx: float, cy: float, ax: float, ay: float, n: int = 48) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([cx + ax * np.cos(t), cy + ay * np.sin(t)])


def _fixed(points: np.ndarray) -> np.ndarray:
    return np.round(points * (1 << SUBPIXEL_BITS)).astype(np.int32).reshape(-1, 1, 2)


def render(
    blend: Mapping[str, float], scene: FaceScene | None = None, rng: np.random.Generator | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Render one BGR frame; return (image, true sticker centres in image pixels, shape (9, 2))."""
    scene = scene or FaceScene()
    rng = rng or np.random.default_rng()
    identity = scene.identity
    stickers = blend_points(blend, base=identity.base, amplitude=identity.amplitude)
    image = np.empty((scene.height, scene.width, 3), np.uint8)
    image[:] = BACKGROUND_BGR

    def poly(points: np.ndarray, color) -> None:
        cv2.fillPoly(image, [_fixed(project(points, scene))], color, cv2.LINE_AA, SUBPIXEL_BITS)

    poly(_ellipse(0, -40, 150, 190), HAIR_BGR)
    poly(_ellipse(0, -10, 125, 165), SKIN_BGR)
    brow_y = (stickers[1, 1] + stickers[2, 1]) / 2 + 16
    for side in (-1, 1):
        outer, inner = (stickers[1], stickers[2]) if side < 0 else (stickers[4], stickers[3])
        brow = np.array([outer + (0, 14), inner + (side * 4, 14), inner + (side * 4, 20), outer + (0, 20)])
        poly(brow, BROW_BGR)
        poly(_ellipse(side * 42, brow_y + 30, 20, 9), EYE_WHITE_BGR)
        poly(_ellipse(side * 42, brow_y + 30, 7, 7), IRIS_BGR)
    left, right, upper, lower = stickers[5], stickers[6], stickers[7], stickers[8]
    lips = np.array(
        [
            left,
            (left + upper) / 2 + (0, -3),
            upper + (0, 4),
            (right + upper) / 2 + (0, -3),
            right,
            (right + lower) / 2 + (0, 3),
            lower + (0, -4),
            (left + lower) / 2 + (0, 3),
        ]
    )
    poly(lips, LIP_BGR)
    poly(np.array([(0, -45), (-8, -5), (0, 4), (8, -5)], float), (135, 165, 210))  # nose ridge shading

    centres = project(stickers, scene)
    sticker_bgr = cv2.cvtColor(np.uint8([[[scene.sticker_hue, 220, 230]]]), cv2.COLOR_HSV2BGR)[0, 0]
    radius = int(round(STICKER_RADIUS * scene.scale * (1 << SUBPIXEL_BITS)))
    for cx, cy in _fixed(centres).reshape(-1, 2):
        cv2.circle(
            image, (int(cx), int(cy)), radius, tuple(int(v) for v in sticker_bgr), -1, cv2.LINE_AA, SUBPIXEL_BITS
        )

    return film(image, scene, rng), centres


def film(image: np.ndarray, scene: FaceScene, rng: np.random.Generator) -> np.ndarray:
    """What the camera adds to a lit scene: the scene's light, blur and pixel noise (in place when it can)."""
    _light(image, scene)
    if scene.blur_sigma > 0.05:
        cv2.GaussianBlur(image, (0, 0), scene.blur_sigma, dst=image)
    if scene.noise_sigma > 0:
        # cv2.randn draws from OpenCV's global RNG: seed it from rng so a seeded render is reproducible.
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        noise = np.empty(image.shape, np.int16)
        cv2.randn(noise, 0, scene.noise_sigma)
        image = np.clip(image.astype(np.int16) + noise, 0, 255).astype(np.uint8)
    return image


def _light(image: np.ndarray, scene: FaceScene) -> None:
    """Overall gain times a left-right gradient (a lamp to one side)."""
    if scene.gain == 1.0 and scene.gradient == 0.0:
        return
    ramp = np.linspace(-1.0, 1.0, scene.width, dtype=np.float32)
    factor = scene.gain * (1.0 - 0.4 * scene.gradient * ramp)
    lit = image.astype(np.float32) * factor[None, :, None]
    np.clip(lit, 0, 255, out=lit)
    image[:] = lit.astype(np.uint8)
