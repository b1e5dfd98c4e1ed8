"""The small pieces every model is built from: appraisal squashing, decaying intensities, PAD mixing.

All functions are pure and keep their outputs in range for any finite input (and for inf), which is
what lets the hypothesis tests hold PAD inside [-1, 1]^3 whatever the learner sends.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

PAD = tuple[float, float, float]

# PAD centres of the OCC emotions, from Gebhard (2005), "ALMA: a layered model of affect", Table 2.
GEBHARD_PAD: dict[str, PAD] = {
    "joy": (0.40, 0.20, 0.10),
    "distress": (-0.40, -0.20, -0.50),
    "hope": (0.20, 0.20, -0.10),
    "fear": (-0.64, 0.60, -0.43),
    "relief": (0.20, -0.30, 0.40),
    "disappointment": (-0.30, 0.10, -0.40),
    "anger": (-0.51, 0.59, 0.25),
    "satisfaction": (0.30, -0.20, 0.40),
}


def squash(magnitude: float, scale: float) -> float:
    """Map a non-negative appraisal (a reward size, a TD error) into [0, 1): 1 - exp(-x / scale).

    `scale` is the size that gives 0.63; it keeps small surprises small and large ones below 1.
    """
    if magnitude <= 0.0:
        return 0.0
    return -math.expm1(-magnitude / scale)


def accumulate(previous: float, impulse: float, decay: float) -> float:
    """An event emotion: decay what was felt, then add the new impulse with saturation.

    I' = d*I + (1 - d*I) * u, the probabilistic OR of the decayed intensity and the impulse u in [0, 1]:
    repeated events build up, the result never leaves [0, 1], and with no impulse I decays as d^k.
    """
    kept = decay * previous
    return kept + (1.0 - kept) * impulse


def follow(previous: float, target: float, decay: float) -> float:
    """A state emotion (hope, fear of what is to come): exponential smoothing toward the target in [0, 1]."""
    return decay * previous + (1.0 - decay) * target


def pad_from_intensities(intensities: Mapping[str, float], vectors: Mapping[str, PAD], gain: float) -> PAD:
    """PAD = tanh(gain * sum_i I_i * v_i): a continuous blend of each emotion's PAD centre.

    tanh keeps every axis inside (-1, 1) and is near-linear for one mild emotion, so the head moves
    smoothly and never saturates on a blend.
    """
    total = [0.0, 0.0, 0.0]
    for name, intensity in intensities.items():
        vector = vectors[name]
        for axis in range(3):
            total[axis] += intensity * vector[axis]
    p, a, d = (math.tanh(gain * x) for x in total)
    return (p, a, d)
