"""Which face reading judges a paced move, and what to call it when none can (docs/design.md, the causal
live loop).

A reading can judge a move only if its frame shows the world after the move was published: its
`capture_time` (the moment its pixels show) is at least `min_lag` after the move's publication. A frame
captured earlier shows the face from before the participant saw the move, however fresh it looks on
arrival. `FaceReadings` keeps the newest reading (and, frame per move, the reading of each move) under a
condition, so the agent can wait for the right one instead of sleeping; `judge` is the pure rule.

    readings = FaceReadings()                  # bus thread: readings.put(reading)
    ...                                        # agent: publish the move at time t
    got = readings.wait(lambda r: r.capture_time >= t + lag, timeout=grace, stop=stop)
    reaction = judge(got, move_time=t, ...)
"""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from collections.abc import Callable

from rig.clock import SYSTEM, Clock
from rig.messages import HUMAN_VALUE, PACED_OUTCOMES, FaceExpression, ReactionOutcome

# The shortest agent.pace_seconds at which at least 99% of paced steps were judged by a reading of their own
# move on the 2-core development machine (bench/causal_loop.py; docs/experiments.md, "The live loop");
# `earl check` warns below it.
SHORTEST_ATTRIBUTABLE_PACE_S = 0.05
MOVES_KEPT = 64  # frame per move: readings kept by move, newest last (a move is waited for right away)
WAIT_SLICE_S = 0.2  # how often a wait looks at the stop event


@dataclasses.dataclass(frozen=True)
class Reaction:
    """What a step in `e` got from the human, for the learner and for `agent/reaction`."""

    human: float  # -1, 0 or +1
    source: str  # social_source of agent/step: face, manual or none
    outcome: ReactionOutcome
    face: FaceExpression | None = None
    face_age_s: float | None = None  # read time - capture time
    face_latency_s: float | None = None  # arrival at the agent - capture time
    manual: str | None = None


@dataclasses.dataclass(frozen=True)
class Received:
    """A reading and when it reached the agent (wall clock, as capture_time)."""

    reading: FaceExpression
    arrival: float


class FaceReadings:
    """The newest `face/expression`, a count of arrivals, and frame per move the reading of each move."""

    def __init__(self, clock: Clock = SYSTEM) -> None:
        self._clock = clock
        self._condition = threading.Condition()
        self._latest: Received | None = None
        self._arrivals = 0
        self._by_move: OrderedDict[tuple[str, int, int], Received] = OrderedDict()

    def put(self, reading: FaceExpression) -> None:
        got = Received(reading, self._clock.time())
        with self._condition:
            self._latest = got
            self._arrivals += 1
            if reading.move is not None:
                self._by_move[tuple(reading.move)] = got
                while len(self._by_move) > MOVES_KEPT:
                    self._by_move.popitem(last=False)
            self._condition.notify_all()

    @property
    def latest(self) -> Received | None:
        with self._condition:
            return self._latest

    @property
    def arrivals(self) -> int:
        with self._condition:
            return self._arrivals

    def wait(
        self, wanted: Callable[[FaceExpression], bool], timeout: float, stop: threading.Event | None = None
    ) -> Received | None:
        """The newest reading if `wanted` holds for it, waiting up to `timeout` s for one that does;
        else None (also when `stop` is set meanwhile)."""
        return self._wait(
            lambda: self._latest if self._latest and wanted(self._latest.reading) else None, timeout, stop
        )

    def wait_for_move(
        self, move: tuple[str, int, int], timeout: float, stop: threading.Event | None = None
    ) -> Received | None:
        """The reading of the frame rendered for `move` (frame per move), waiting up to `timeout` s."""
        return self._wait(lambda: self._by_move.get(move), timeout, stop)

    def _wait(
        self, found: Callable[[], Received | None], timeout: float, stop: threading.Event | None
    ) -> Received | None:
        deadline = self._clock.monotonic() + timeout
        with self._condition:
            while True:
                got = found()
                left = deadline - self._clock.monotonic()
                if got is not None or left <= 0 or (stop is not None and stop.is_set()):
                    return got
                self._clock.wait_condition(self._condition, min(left, WAIT_SLICE_S))


def judge(
    got: Received | None, *, move_time: float, read_time: float, min_lag: float, stale_s: float, heard_since_move: bool
) -> Reaction:
    """The reaction a paced move gets from the newest reading `got` at `read_time` (the manual key is
    the caller's: it comes first). `heard_since_move`: a reading arrived after the move was published."""
    if got is None:  # no camera has been heard since the agent started
        return Reaction(0.0, "none", "no_reading")
    face = got.reading
    age, latency = read_time - face.capture_time, got.arrival - face.capture_time
    if face.capture_time < move_time + min_lag:  # its pixels show the face from before the move
        outcome: ReactionOutcome = "before_move" if heard_since_move else "no_fresh_reading"
        return Reaction(0.0, "none", outcome, face, age, latency)
    if not face.face_found:
        return Reaction(0.0, "none", "no_face", face, age, latency)
    if age > stale_s:
        return Reaction(0.0, "none", "stale", face, age, latency)
    return Reaction(float(HUMAN_VALUE[face.dominant]), "face", "face", face, age, latency)


def judge_frame(got: Received | None, *, read_time: float) -> Reaction:
    """Frame per move: the reading of the move's own frame, or no_fresh_reading when it never came."""
    if got is None:
        return Reaction(0.0, "none", "no_fresh_reading")
    face = got.reading
    age, latency = read_time - face.capture_time, got.arrival - face.capture_time
    if not face.face_found:
        return Reaction(0.0, "none", "no_face", face, age, latency)
    return Reaction(float(HUMAN_VALUE[face.dominant]), "face", "face", face, age, latency)


def unusable_share(counts: dict[str, int]) -> tuple[int, int]:
    """(paced steps without the human's judgement, paced steps) of one trial's outcome counts."""
    paced = sum(counts.get(o, 0) for o in PACED_OUTCOMES)
    return paced - counts.get("face", 0) - counts.get("manual", 0), paced


def totals(rows: list[dict]) -> dict[str, int]:
    """{outcome: count} summed over trial rows (AgentTrial rows; rows from before the counts count 0)."""
    return {outcome: sum(int(row.get(f"n_{outcome}") or 0) for row in rows) for outcome in PACED_OUTCOMES}


def describe(counts: dict[str, int]) -> str:
    """'paced 312: face 301, no_fresh_reading 11' (outcomes that occurred), or 'no paced steps'."""
    paced = sum(counts.values())
    if not paced:
        return "no paced steps"
    return f"paced {paced}: " + ", ".join(f"{o} {n}" for o, n in counts.items() if n)
