"""Blue-sticker tracking: HSV threshold, connected components, labelling of the 9 points by face geometry.

`StickerTracker.track(image)` always returns a `Constellation`, never raises on odd input:
- 9 plausible blobs: every point labelled (confidence 1);
- fewer (a sticker hidden by a hand) or more (blue in the background): blobs are matched to the last full
  constellation when it is recent, giving partial tracking with confidence = points found / 9;
- otherwise `found` is false (no face).

Labelling: the 4 highest blobs are the brows, the next the nose, the 4 lowest the mouth; after a first
pass the face's roll is measured from the brow axis and the labelling is redone in the face's own frame,
so it holds for heads tilted well beyond what a seated participant does (checked to +-45 degrees).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from rig.recognition.face_geometry import BROWS, N_POINTS, NOSE, canonical_prototypes, to_face_frame


@dataclass(frozen=True)
class TrackerSettings:
    sticker_hue: int = 110  # OpenCV hue 0..179 of the stickers
    hue_tolerance: int = 15
    min_saturation: int = 100
    min_value: int = 60
    min_blob_area: int = 6  # pixels; smaller specks are noise
    max_blob_area: int = 2500  # pixels; larger blue regions are not stickers (a shirt, a mug)
    track_frames: int = 15  # a partial frame is matched to a full one at most this many frames old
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


def detect_blobs(image: np.ndarray, settings: TrackerSettings) -> tuple[np.ndarray, np.ndarray]:
    """Centroids (n, 2) and areas (n,) of sticker-coloured blobs in a BGR image."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    lo, hi = settings.sticker_hue - settings.hue_tolerance, settings.sticker_hue + settings.hue_tolerance
    low_sv, high_sv = (settings.min_saturation, settings.min_value), (255, 255)
    mask = cv2.inRange(hsv, (max(lo, 0), *low_sv), (min(hi, 179), *high_sv))
    if lo < 0:  # red-ish hues wrap around 0/180
        mask |= cv2.inRange(hsv, (180 + lo, *low_sv), (179, *high_sv))
    if hi > 179:
        mask |= cv2.inRange(hsv, (0, *low_sv), (hi - 180, *high_sv))
    count, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = (areas >= settings.min_blob_area) & (areas <= settings.max_blob_area)
    return centroids[1:][keep], areas[keep]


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
    """Stateful tracker: remembers the last full constellation to carry partial frames."""

    def __init__(self, settings: TrackerSettings | None = None) -> None:
        self.settings = settings or TrackerSettings()
        self._canonical = list(canonical_prototypes().values())
        self._last_full: Constellation | None = None
        self._frames_since_full = 0

    def reset(self) -> None:
        self._last_full = None

    def track(self, image: np.ndarray) -> Constellation:
        if image is None or image.ndim != 3 or image.shape[2] != 3 or image.size == 0:
            return Constellation(found=False)
        blobs, areas = detect_blobs(image, self.settings)
        result = self._track_blobs(blobs, areas)
        result.blobs = len(blobs)
        if result.complete:
            self._last_full, self._frames_since_full = result, 0
        else:
            self._frames_since_full += 1
        return result

    def _track_blobs(self, blobs: np.ndarray, areas: np.ndarray) -> Constellation:
        if len(blobs) > N_POINTS:
            # A sticker is about as big as the others; keep blobs of a sticker's size first.
            median = np.median(areas)
            similar = (areas >= median / 4) & (areas <= median * 4)
            blobs, areas = blobs[similar], areas[similar]
        if len(blobs) == N_POINTS:
            labelled = label_nine(blobs)
            full = self._constellation(labelled)
            if full.found:
                return full
        recent = self._last_full is not None and self._frames_since_full < self.settings.track_frames
        if recent and len(blobs) >= self.settings.min_points:
            return self._match_to_last(blobs)
        if len(blobs) > N_POINTS:
            # No recent face to match against: take the 9 blobs closest in size to the median sticker.
            closest = np.argsort(np.abs(areas - np.median(areas)))[:N_POINTS]
            return self._constellation(label_nine(blobs[closest]))
        return Constellation(found=False)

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

    def _plausible(self, points: np.ndarray) -> bool:
        """Close enough to one of the average face's expressions that these blobs are a face."""
        deviation = min(np.nanmax(np.hypot(*(points - p).T)) for p in self._canonical)
        return deviation <= self.settings.max_deviation

    def _match_to_last(self, blobs: np.ndarray) -> Constellation:
        """Assign blobs to the last full frame's points (after following the head's shift)."""
        last = self._last_full
        previous = last.image_points
        # The head moved since: estimate the shift from a first matching (median, so a stray blob
        # cannot drag it), then match again around the shifted points.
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
        if present[list(BROWS)].all():
            left = (image_points[1] + image_points[2]) / 2
            right = (image_points[3] + image_points[4]) / 2
            roll, scale = float(np.arctan2(*(right - left)[::-1])), float(np.hypot(*(right - left)))
        else:
            roll, scale = last.roll, last.scale
        if present[NOSE]:
            nose = image_points[NOSE]
        else:  # follow the head: the old nose moved with the points that are still seen
            nose = previous[NOSE] + np.mean(image_points[present] - previous[present], axis=0)
        points = to_face_frame(image_points, nose, roll, scale)
        if not self._plausible(points):
            return Constellation(found=False)
        return Constellation(found=True, points=points, image_points=image_points, roll=roll, scale=scale)
