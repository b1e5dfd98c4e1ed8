"""`VirtualParticipant`: one virtual participant as the live rig drives it (the synthetic or photo face).

    person = VirtualParticipant(load_population("typical").participant(3, seed=0), pace_seconds=1.0)
    expression, intensity = person.react(judgement)   # once per paced step: +1 happy, -1 fear, 0 neutral

`react` runs the same compiled model (`rig.participants.model.react`) as the CPU engine's kernel, so a live
run with participant k shows the face that the offline run with participant k would have read.
"""

from __future__ import annotations

import numpy as np

from rig.participants import model as M
from rig.participants.population import ParticipantParams

EXPRESSIONS = {M.NEUTRAL: "neutral", M.HAPPY: "happy", M.FEAR: "fear"}


def dominant_expression(expression: str, intensity: float) -> str:
    """What the learner takes from a face: `expression` when its intensity is above 0.5, else neutral
    (`rig.participants.model.dominant`, the one rule)."""
    code = {name: code for code, name in EXPRESSIONS.items()}[expression]
    return EXPRESSIONS[int(M.dominant(code, float(intensity)))]


class VirtualParticipant:
    """A participant's face, one paced step at a time. `index_seed` (participant index, population seed)
    defaults to the one `params` was drawn with: it keys the random stream."""

    def __init__(
        self, params: ParticipantParams, index_seed: tuple[int, int] | None = None, pace_seconds: float = 1.0
    ) -> None:
        index, seed = index_seed if index_seed is not None else (params.index, params.seed)
        self.params = params
        self.pace_seconds = pace_seconds
        self._row = params.row(pace_seconds)
        self._key = np.int64(M.participant_key(seed, index))
        self._history = np.zeros(M.HISTORY, dtype=np.int64)
        self.step = 0  # paced steps seen so far

    def reset(self) -> None:
        """A new session: no judgements seen, paced time back to 0 (fatigue too)."""
        self._history[:] = 0
        self.step = 0

    def react(self, judgement: int) -> tuple[str, float]:
        """The face at this paced step's readout, given the ideal observer's judgement of its move (+1, -1
        or 0): ('neutral' | 'happy' | 'fear', intensity in [0, 1])."""
        if judgement not in (-1, 0, 1):
            raise ValueError(f"judgement must be -1 (fear), 0 (neutral) or +1 (happy); got {judgement!r}")
        expression, intensity = M.react(self._row, self._key, np.int64(self.step), self._history, np.int64(judgement))
        self.step += 1
        return EXPRESSIONS[int(expression)], float(intensity)

    def dominant(self, judgement: int) -> int:
        """`react`, then the learner's reading of it: +1, -1 or 0 (what the CPU engine's kernel applies)."""
        expression, intensity = self.react(judgement)
        return {"neutral": 0, "happy": 1, "fear": -1}[dominant_expression(expression, intensity)]
