"""Blue-sticker tracking: HSV threshold, connected components, labelling of the 9 points by face geometry.

`StickerTracker.track(image)` always returns a `Constellation`, never raises on odd input:
- 9 plausible blobs: every point labelled (confidence 1);
- fewer (a sticker hidden by a hand) or more (blue in the background): blobs are matched to the last
  tracked constellation (full or partial) when it is recent, giving partial tracking with confidence =
  points found / 9 and the missing points named. A missing point's position is carried along with the
  head (a similarity transform fitted to the points still seen), so a covered sticker is survived for as
  long as the other points stay consistent with the face;
- when that matching fails (a large head jump, a sticker-sized blue object) and there are at least 9
  blobs: the 9 most sticker-like (round, of the median sticker's size) that form a plausible face;
- otherwise `found` is false (no face).

Labelling: the 4 highest blobs are the brows, the next the nose, the 4 lowest the mouth; after a first
pass the face's roll is measured from the brow axis and the labelling is redone in the face's own frame,
so it holds for heads tilted well beyond what a seated participant does (checked to +-45 degrees).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from itertools import combinations

import cv2
import numpy as np

from rig.config import DEFAULTS
from rig.recognition.face_geometry import (
    EXPRESSION_OFFSETS,
    N_POINTS,
    NOSE,
    POINT_NAMES,
    canonical_prototypes,
    to_face_frame,
)


@dataclass(frozen=True)
class TrackerSettings:
    # The first six are the [camera] keys of the same names (docs/config.md), defaults included.
    sticker_hue: int = DEFAULTS.camera.sticker_hue
    hue_tolerance: int = DEFAULTS.camera.hue_tolerance
    min_saturation: int = DEFAULTS.camera.min_saturation
    min_value: int = DEFAULTS.camera.min_value
    min_blob_area: int = DEFAULTS.camera.min_blob_area
    max_blob_area: int = DEFAULTS.camera.max_blob_area
    track_frames: int = 15  # frames without a face after which blobs are no longer matched to the last one
    min_points: int = 6  # fewer tracked points than this is "no face"
    max_deviation: float = 0.6  # a labelled constellation this far (normalised) from every average-face
    # expression is not a face (nine blue dots on a poster); 0.6 brow spans leaves room for odd faces


@dataclass
class Constellation:
    """One frame's tracked stickers. `points` is normalised (nose-relative, roll removed, divided by the brow
    span); missing points are NaN in both `points` and `image_points`."""

    found: bool
    points: np.ndarray = field(default_factory=lambda: np.full((N_POINTS, 2), np.nan))
    image_points: np.ndarray = field(default_factory=lambda: np.full((N_POINTS, 2), np.nan))
    roll: float = 0.0
    scale: float = 0.0
    blobs: int = 0

    @property
    def present(self) -> np.ndarray:
        return ~np.isnan(self.points[:, 0])

    @property
    def confidence(self) -> float:
        return float(self.present.sum()) / N_POINTS if self.found else 0.0

    @property
    def complete(self) -> bool:
        return self.found and bool(self.present.all())

    @property
    def missing(self) -> list[str]:
        """Names of the points not tracked in this frame (empty when complete or when no face was found)."""
        return [name for name, p in zip(POINT_NAMES, self.present) if not p] if self.found else []


def detect_blobs(image: np.ndarray, settings: TrackerSettings) -> tuple[np.ndarray, np.ndarray]:
    """Centroids (n, 2) and areas (n,) of sticker-coloured blobs in a BGR image."""
    centroids, areas, _ = detect_blob_shapes(image, settings)
    return centroids, areas


def detect_blob_shapes(image: np.ndarray, settings: TrackerSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroids, areas and roundness (area over that of the bounding box's inscribed ellipse: about 1
    for a sticker, less for a stripe or a corner of something blue) of sticker-coloured blobs."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    lo, hi = settings.sticker_hue - settings.hue_tolerance, settings.sticker_hue + settings.hue_tolerance
    low_sv, high_sv = (settings.min_saturation, settings.min_value), (255, 255)
    mask = cv2.inRange(hsv, (max(lo, 0), *low_sv), (min(hi, 179), *high_sv))
    if lo < 0:  # red-ish hues wrap around 0/180
        mask |= cv2.inRange(hsv, (180 + lo, *low_sv), (179, *high_sv))
    if hi > 179:
        mask |= cv2.inRange(hsv, (0, *low_sv), (hi - 180, *high_sv))
    count, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    stats = stats[1:]
    areas = stats[:, cv2.CC_STAT_AREA]
    keep = (areas >= settings.min_blob_area) & (areas <= settings.max_blob_area)
    width, height = stats[keep, cv2.CC_STAT_WIDTH], stats[keep, cv2.CC_STAT_HEIGHT]
    ellipse = np.pi / 4 * width * height
    roundness = np.minimum(areas[keep] / ellipse, ellipse / np.maximum(areas[keep], 1)) * (
        np.minimum(width, height) / np.maximum(width, height)
    )
    return centroids[1:][keep], areas[keep], roundness


def label_nine(blobs: np.ndarray) -> np.ndarray:
    """Order 9 blob centroids as POINT_NAMES by geometry (plausibility is checked by the caller)."""
    labelled = _label_in_frame(blobs, 0.0)
    left, right = (labelled[1] + labelled[2]) / 2, (labelled[3] + labelled[4]) / 2
    roll = float(np.arctan2(*(right - left)[::-1]))
    return _label_in_frame(blobs, roll)


def _label_in_frame(blobs: np.ndarray, roll: float) -> np.ndarray:
    c, s = np.cos(-roll), np.sin(-roll)
    local = (blobs - blobs.mean(axis=0)) @ np.array([[c, -s], [s, c]]).T
    order = np.argsort(local[:, 1])
    brows, nose, mouth = order[:4], order[4], order[5:]
    brows = brows[np.argsort(local[brows, 0])]  # left outer, left inner, right inner, right outer
    by_x = mouth[np.argsort(local[mouth, 0])]
    corners, middle = (by_x[0], by_x[3]), by_x[1:3]
    upper, lower = middle[np.argsort(local[middle, 1])]
    index = [nose, *brows, corners[0], corners[1], upper, lower]
    return blobs[index]


class StickerTracker:
    """Stateful tracker: remembers the last tracked constellation to carry partial frames."""

    def __init__(self, settings: TrackerSettings | None = None) -> None:
        self.settings = settings or TrackerSettings()
        self._canonical = list(canonical_prototypes().values())
        # The last tracked frame's image points, with the points it missed carried along with the head.
        self._reference: Constellation | None = None
        self._frames_since_tracked = 0

    def reset(self) -> None:
        self._reference = None

    def track(self, image: np.ndarray) -> Constellation:
        if image is None or image.ndim != 3 or image.shape[2] != 3 or image.size == 0:
            return Constellation(found=False)
        blobs, areas, roundness = detect_blob_shapes(image, self.settings)
        result = self._track_blobs(blobs, areas, roundness)
        result.blobs = len(blobs)
        if result.found:
            self._reference = result if result.complete else self._carried(result)
            self._frames_since_tracked = 0
        else:
            self._frames_since_tracked += 1
        return result

    def _track_blobs(self, blobs: np.ndarray, areas: np.ndarray, roundness: np.ndarray) -> Constellation:
        candidates = blobs
        if len(blobs) > N_POINTS:
            # A sticker is about as big as the others; keep blobs of a sticker's size first.
            median = np.median(areas)
            similar = (areas >= median / 4) & (areas <= median * 4)
            candidates = blobs[similar]
        if len(candidates) == N_POINTS:
            full = self._constellation(label_nine(candidates))
            if full.found:
                return full
        recent = self._reference is not None and self._frames_since_tracked < self.settings.track_frames
        if recent and len(blobs) >= self.settings.min_points:
            matched = self._match_to_reference(blobs)
            if matched.found:
                return matched
        if len(blobs) >= N_POINTS:
            return self._most_sticker_like(blobs, areas, roundness)
        return Constellation(found=False)

    def _most_sticker_like(self, blobs: np.ndarray, areas: np.ndarray, roundness: np.ndarray) -> Constellation:
        """The most face-like labelling of 9 of the most sticker-like blobs (round, of the median size)."""
        size_error = np.abs(np.log(areas / np.median(areas)))
        order = np.argsort(size_error - roundness)[:MAX_FALLBACK_BLOBS]
        best, best_deviation = Constellation(found=False), np.inf
        for subset in combinations(order, N_POINTS):
            candidate = self._constellation(label_nine(blobs[list(subset)]))
            if candidate.found:
                deviation = self._deviation(candidate.points)
                if deviation < best_deviation:
                    best, best_deviation = candidate, deviation
        return best

    def _constellation(self, image_points: np.ndarray) -> Constellation:
        left = (image_points[1] + image_points[2]) / 2
        right = (image_points[3] + image_points[4]) / 2
        axis = right - left
        scale = float(np.hypot(*axis))
        if scale < 1e-6:
            return Constellation(found=False)
        roll = float(np.arctan2(axis[1], axis[0]))
        points = to_face_frame(image_points, image_points[NOSE], roll, scale)
        if not self._plausible(points):
            return Constellation(found=False)
        return Constellation(found=True, points=points, image_points=image_points, roll=roll, scale=scale)

    def _deviation(self, points: np.ndarray) -> float:
        """Largest point distance (normalised) to the nearest of the average face's expressions."""
        return min(float(np.nanmax(np.hypot(*(points - p).T))) for p in self._canonical)

    def _plausible(self, points: np.ndarray) -> bool:
        """Close enough to one of the average face's expressions that these blobs are a face."""
        return self._deviation(points) <= self.settings.max_deviation

    def _carried(self, partial: Constellation) -> Constellation:
        """`partial` with its missing image points moved from the reference with the head (as when it
        was matched), so the next frame can match them."""
        previous = self._reference.image_points
        present = partial.present
        head = similarity(previous[present], partial.image_points[present], RIGIDITY[present])
        image_points = partial.image_points.copy()
        image_points[~present] = apply(head, previous[~present])
        return replace(partial, image_points=image_points)

    def _match_to_reference(self, blobs: np.ndarray) -> Constellation:
        """Assign blobs to the reference frame's points (after following the head's shift)."""
        last = self._reference
        previous = last.image_points
        # The head moved since: estimate the shift from a first matching (median, so a stray blob
        # cannot drag it), then match again around the shifted points.
        from scipy.optimize import linear_sum_assignment  # here: the camera process starts without scipy

        cost = np.hypot(*(blobs[:, None, :] - previous[None, :, :]).transpose(2, 0, 1))
        rows, cols = linear_sum_assignment(cost)
        shift = np.median(blobs[rows] - previous[cols], axis=0)
        cost = np.hypot(*(blobs[:, None, :] - (previous + shift)[None, :, :]).transpose(2, 0, 1))
        rows, cols = linear_sum_assignment(cost)
        gate = 0.25 * last.scale
        image_points = np.full((N_POINTS, 2), np.nan)
        for r, c in zip(rows, cols):
            if cost[r, c] <= gate:
                image_points[c] = blobs[r]
        present = ~np.isnan(image_points[:, 0])
        if present.sum() < self.settings.min_points:
            return Constellation(found=False)
        if present.all():
            return self._constellation(image_points)
        # Missing points follow the head: the reference's points moved by the similarity transform that
        # best takes the points seen in both onto this frame, weighted towards the points that
        # expressions move least (the nose, the upper lip), so a smile is not mistaken for a head turn.
        head = similarity(previous[present], image_points[present], RIGIDITY[present])
        filled = image_points.copy()
        filled[~present] = apply(head, previous[~present])
        left, right = (filled[1] + filled[2]) / 2, (filled[3] + filled[4]) / 2
        roll, scale = float(np.arctan2(*(right - left)[::-1])), float(np.hypot(*(right - left)))
        points = to_face_frame(image_points, filled[NOSE], roll, scale)
        if scale < 1e-6 or not self._plausible(points):
            return Constellation(found=False)
        return Constellation(found=True, points=points, image_points=image_points, roll=roll, scale=scale)


# How little each point moves with the expressions (1 / (1 + largest offset / 4 px) of face_geometry's
# offsets): the weights of the head-motion fit for partial frames.
RIGIDITY = 1.0 / (1.0 + np.hypot(*np.array(list(EXPRESSION_OFFSETS.values())).transpose(2, 0, 1)).max(axis=0) / 4)
MAX_FALLBACK_BLOBS = 11  # C(11, 9) = 55 labellings at most when matching to the last frame failed


@dataclass(frozen=True)
class Similarity:
    """x -> scale * R(angle) x + shift."""

    scale: float
    angle: float
    shift: np.ndarray


def similarity(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> Similarity:
    """Weighted least-squares similarity transform taking `source` points onto `target` (Umeyama, 2D)."""
    w = np.ones(len(source)) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    mu_s, mu_t = w @ source, w @ target
    a, b = source - mu_s, target - mu_t
    variance = float((w * (a**2).sum(axis=1)).sum())
    if len(source) < 2 or variance < 1e-9:
        return Similarity(1.0, 0.0, mu_t - mu_s)
    # Complex-number form: b ~ z * a with z = scale * exp(i angle).
    za, zb = a[:, 0] + 1j * a[:, 1], b[:, 0] + 1j * b[:, 1]
    z = (w * np.conj(za) * zb).sum() / variance
    scale, angle = float(abs(z)), float(np.angle(z))
    c, s = np.cos(angle), np.sin(angle)
    shift = mu_t - scale * (np.array([[c, -s], [s, c]]) @ mu_s)
    return Similarity(scale, angle, shift)


def apply(transform: Similarity, points: np.ndarray) -> np.ndarray:
    c, s = np.cos(transform.angle), np.sin(transform.angle)
    return transform.scale * points @ np.array([[c, -s], [s, c]]).T + transform.shift


def sticker_hue(
    image: np.ndarray, constellation: Constellation, settings: TrackerSettings, search: int = 45
) -> float | None:
    """Median hue of the saturated pixels on the tracked stickers (within `search` of the configured hue),
    or None when there are too few: what this user's stickers look like through this camera."""
    if not constellation.found:
        return None
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    radius = max(2, int(round(0.06 * constellation.scale)))
    hues = []
    for x, y in constellation.image_points[constellation.present]:
        x0, y0 = int(round(x)), int(round(y))
        patch = hsv[max(0, y0 - radius) : y0 + radius + 1, max(0, x0 - radius) : x0 + radius + 1].reshape(-1, 3)
        patch = patch[(patch[:, 1] >= settings.min_saturation) & (patch[:, 2] >= settings.min_value)]
        offset = (patch[:, 0].astype(int) - settings.sticker_hue + 90) % 180 - 90  # wraps around 0/180
        hues.extend(offset[np.abs(offset) <= search])
    if len(hues) < 10:
        return None
    return float((settings.sticker_hue + np.median(hues)) % 180)
