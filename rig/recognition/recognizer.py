"""From a tracked constellation to expression intensities (docs/recognition.md has the formula).

    d_e = sqrt( sum_i w_i |p_i - q_e,i|^2 / sum_i w_i )      over the points i tracked in this frame
    I_e = exp(-d_e / T) / sum_f exp(-d_f / T)                  (softmax of -d / temperature)

p are the frame's normalised points, q_e the prototype of expression e, w the per-point weights
(`camera.point_weights`), T the temperature (`camera.temperature`, in normalised units: a distance
difference of T between two prototypes means a factor e in their intensities).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rig.config import DEFAULTS
from rig.messages import EXPRESSIONS
from rig.recognition.face_geometry import N_POINTS
from rig.recognition.prototypes import Prototypes
from rig.recognition.tracking import Constellation

NO_FACE = {"neutral": 1.0, "happy": 0.0, "fear": 0.0}
DEFAULT_WEIGHTS = tuple(DEFAULTS.camera.point_weights)  # camera.point_weights
DEFAULT_TEMPERATURE = DEFAULTS.camera.temperature  # camera.temperature


def weighted_distance(a: np.ndarray, b: np.ndarray, weights) -> float:
    """d between two constellations over the points present in both (the formula above)."""
    both = ~(np.isnan(a[:, 0]) | np.isnan(b[:, 0]))
    w = np.asarray(weights, dtype=float)[both]
    if w.sum() <= 0:
        return float("nan")
    return float(np.sqrt((((a[both] - b[both]) ** 2).sum(axis=1) * w).sum() / w.sum()))


@dataclass(frozen=True)
class Reading:
    found: bool
    intensities: dict[str, float]
    dominant: str
    confidence: float
    distances: dict[str, float]


class Recognizer:
    def __init__(
        self,
        prototypes: Prototypes,
        weights: Sequence[float] = DEFAULT_WEIGHTS,
        temperature: float = DEFAULT_TEMPERATURE,
    ) -> None:
        point_weights = np.asarray(weights, dtype=float)
        if point_weights.shape != (N_POINTS,) or (point_weights < 0).any() or point_weights.sum() <= 0:
            raise ValueError(f"point weights must be {N_POINTS} numbers >= 0 with a positive sum, got {point_weights}")
        if temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        self.prototypes = prototypes
        self.weights = point_weights
        self.temperature = float(temperature)
        self._stack = np.stack([prototypes.points[e] for e in EXPRESSIONS])  # (3, 9, 2)

    def distances(self, constellation: Constellation) -> np.ndarray | None:
        present = constellation.present
        w = self.weights * present
        if not constellation.found or w.sum() <= 0:
            return None
        diff = self._stack[:, present] - constellation.points[present][None]
        squared = (diff**2).sum(axis=2)  # (3, n_present)
        return np.sqrt((squared * w[present]).sum(axis=1) / w.sum())

    def recognise(self, constellation: Constellation) -> Reading:
        d = self.distances(constellation)
        if d is None:
            return Reading(False, dict(NO_FACE), "neutral", 0.0, {})
        logits = -d / self.temperature
        logits -= logits.max()
        p = np.exp(logits)
        p /= p.sum()
        intensities = {e: float(v) for e, v in zip(EXPRESSIONS, p)}
        dominant = EXPRESSIONS[int(np.argmax(p))]
        return Reading(
            True, intensities, dominant, constellation.confidence, {e: float(v) for e, v in zip(EXPRESSIONS, d)}
        )
