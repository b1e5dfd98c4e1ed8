"""The virtual participant's behaviour, compiled: one function, `react`, called once per paced step.

A participant sees only paced steps (the agent in a social cell `e` inside the critical window, each
step waiting `pace` seconds; docs/experiments.md, "Virtual participants"). At paced step k the ideal
scripted observer's judgement j_k (+1 happy, -1 fear, 0 neutral) goes in; the expression the face
shows when step k is read out (at the end of its wait, time (k + 1) * pace) comes out, with its
intensity in [0, 1]. Everything random about how participant p reacts to the judgement of step t
(attention, consistency, positivity bias, delay, intensity, a spontaneous expression) is drawn from a
counter-based stream keyed by (p's key, t): it depends on neither the trajectory nor on what was asked
before, so the same code gives the same face in the CPU engine's kernel (`rig.agent.cpu_kernel`) and
in Python (`rig.participants.VirtualParticipant`). The one piece of state is a ring buffer of the last
judgements; which of their reactions is on the face now is worked out from it afresh each step.

Parameters are one float64 row (`P_*` below; `rig.participants.population` fills it from a
population file). Numba caches this module's code beside it; the CPU kernel that compiles it in is cached
separately, keyed by its own file only, so `rig.agent.cpu_engine` drops that cache when this file has
changed since (`drop_stale_kernel_cache`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# One participant's parameters (a float64 row).
(
    P_ATTENTION,
    P_CONSISTENCY,
    P_FATIGUE_HALF_LIFE,
    P_DELAY_MEDIAN,
    P_DELAY_SIGMA,
    P_DELAY_MAX,
    P_ONSET,
    P_HOLD,
    P_OFFSET,
    P_INTENSITY_MEAN,
    P_INTENSITY_SPREAD,
    P_SPONTANEOUS,
    P_SPONTANEOUS_HAPPY,
    P_POSITIVITY,
    P_PACE,
) = range(15)
PARAMS = 15
HISTORY = 32  # judgements kept: a participant's reaction must be over within HISTORY - 1 paced steps
NEUTRAL, HAPPY, FEAR = 0, 1, -1  # expression codes, the judgement's values
DOMINANT_ABOVE = 0.5  # the learner takes the shown expression when its intensity is above this, else neutral

# Slots of the random stream at one paced step (one uniform each).
(
    S_ATTEND,
    S_CONSISTENT,
    S_POSITIVITY,
    S_DELAY_1,
    S_DELAY_2,
    S_INTENSITY,
    S_SPONTANEOUS,
    S_SPONTANEOUS_HAPPY,
    S_SPONTANEOUS_TIME,
    S_SPONTANEOUS_INTENSITY,
) = range(10)
MASK32 = np.uint64(0xFFFFFFFF)


@njit(cache=True, inline="always")
def hash32(x):
    # lowbias32, as rig.agent.core's action stream (the CPU kernel's compiled stream uses this one too).
    x = x & MASK32
    x = x ^ (x >> np.uint64(16))
    x = (x * np.uint64(0x7FEB352D)) & MASK32
    x = x ^ (x >> np.uint64(15))
    x = (x * np.uint64(0x846CA68B)) & MASK32
    return x ^ (x >> np.uint64(16))


@njit(cache=True)
def participant_key(seed, index):
    """The stream key of participant `index` of a population drawn with `seed` (both >= 0)."""
    return np.int64(hash32(hash32(np.uint64(seed) & MASK32) ^ hash32(np.uint64(index) + np.uint64(0x9E3779B9))))


@njit(cache=True)
def uniform(key, step, slot):
    """A uniform in (0, 1), a function of (key, paced step, slot) only."""
    h = hash32(hash32(hash32(np.uint64(step) & MASK32) ^ np.uint64(key)) ^ np.uint64(slot + 1))
    return (float(h >> np.uint64(8)) + 0.5) * 2.0**-24


@njit(cache=True)
def dominant(expression, intensity):
    """What the learner takes from a face: the shown expression when its intensity is above 0.5, else
    neutral (the rule of a recogniser's dominant expression; used offline and live alike)."""
    return expression if intensity > DOMINANT_ABOVE else NEUTRAL


@njit(cache=True)
def history_steps(p):
    """How many of the latest paced steps can still have a reaction on the face (<= HISTORY is checked
    when the parameters are made)."""
    pace = p[P_PACE]
    longest = max(p[P_DELAY_MAX], pace) + p[P_ONSET] + p[P_HOLD] + p[P_OFFSET]
    return min(HISTORY, int(math.ceil(longest / pace)) + 1)


@njit(cache=True)
def _fade(p, step):
    # Fatigue: attention and consistency's distance from chance halve every half-life of session time.
    half_life = p[P_FATIGUE_HALF_LIFE]
    if not (half_life > 0.0) or math.isinf(half_life):
        return 1.0
    return 0.5 ** (step * p[P_PACE] / 60.0 / half_life)


@njit(cache=True)
def _intensity(p, u):
    return min(max(p[P_INTENSITY_MEAN] + p[P_INTENSITY_SPREAD] * (2.0 * u - 1.0), 0.0), 1.0)


@njit(cache=True)
def _level(p, since):
    """The expression's envelope `since` seconds after its onset began: a linear rise over the onset, the
    hold at 1, a linear fall over the offset; 0 before it starts and once it is over."""
    onset, hold, offset = p[P_ONSET], p[P_HOLD], p[P_OFFSET]
    if since <= 0.0:
        return 0.0
    if since < onset:
        return since / onset
    if since <= onset + hold:
        return 1.0
    if offset > 0.0 and since < onset + hold + offset:
        return 1.0 - (since - onset - hold) / offset
    return 0.0


@njit(cache=True)
def _reaction(p, key, step, judgement):
    """(valence, onset time in s, peak intensity) of the reaction to step `step`'s judgement; valence 0:
    none (a neutral judgement, not attended, or a fear face held back)."""
    if judgement == NEUTRAL:
        return NEUTRAL, 0.0, 0.0
    fade = _fade(p, step)
    if uniform(key, step, S_ATTEND) >= p[P_ATTENTION] * fade:
        return NEUTRAL, 0.0, 0.0
    valence = judgement
    if uniform(key, step, S_CONSISTENT) >= 0.5 + (p[P_CONSISTENCY] - 0.5) * fade:
        valence = -judgement
    if valence == FEAR and uniform(key, step, S_POSITIVITY) < p[P_POSITIVITY]:
        return NEUTRAL, 0.0, 0.0
    delay = 0.0
    if p[P_DELAY_MEDIAN] > 0.0:  # log-normal: median * exp(sigma * z), cut at the longest delay
        z = math.sqrt(-2.0 * math.log(uniform(key, step, S_DELAY_1))) * math.cos(
            2.0 * math.pi * uniform(key, step, S_DELAY_2)
        )
        delay = min(p[P_DELAY_MEDIAN] * math.exp(p[P_DELAY_SIGMA] * z), p[P_DELAY_MAX])
    return valence, step * p[P_PACE] + delay, _intensity(p, uniform(key, step, S_INTENSITY))


@njit(cache=True)
def _spontaneous(p, key, step):
    """(valence, onset time, peak intensity) of an expression made at step `step` for no reason; 0: none."""
    pace = p[P_PACE]
    if uniform(key, step, S_SPONTANEOUS) >= 1.0 - math.exp(-p[P_SPONTANEOUS] * pace / 60.0):
        return NEUTRAL, 0.0, 0.0
    valence = HAPPY if uniform(key, step, S_SPONTANEOUS_HAPPY) < p[P_SPONTANEOUS_HAPPY] else FEAR
    return (
        valence,
        (step + uniform(key, step, S_SPONTANEOUS_TIME)) * pace,
        _intensity(p, uniform(key, step, S_SPONTANEOUS_INTENSITY)),
    )


@njit(cache=True)
def react(p, key, step, history, judgement):
    """Paced step `step` (0, 1, 2, ... in the order they come) with judgement `judgement`: stores it in
    `history` (int64 ring buffer of HISTORY) and returns (expression, intensity) on the face when the step
    is read out. Of the reactions and spontaneous expressions still on the face, the one that began last
    sets the expression (a new one replaces the one before it); its intensity is the strongest of those
    with that valence (a smile that goes on while another begins stays a smile), each its envelope times
    its peak intensity."""
    history[step % HISTORY] = judgement
    reading = (step + 1) * p[P_PACE]
    first = max(0, step - history_steps(p) + 1)
    shown, shown_start = NEUTRAL, -1.0
    happy, fear = 0.0, 0.0  # the strongest of each valence on the face
    for t in range(first, step + 1):
        for kind in range(2):  # the spontaneous expression first: at an equal start the reaction wins
            if kind == 0:
                valence, start, peak = _spontaneous(p, key, t)
            else:
                valence, start, peak = _reaction(p, key, t, history[t % HISTORY])
            if valence == NEUTRAL:
                continue
            level = _level(p, reading - start)
            if level <= 0.0:
                continue
            if start >= shown_start:
                shown, shown_start = valence, start
            if valence == HAPPY:
                happy = max(happy, peak * level)
            else:
                fear = max(fear, peak * level)
    if shown == NEUTRAL:
        return NEUTRAL, 0.0
    return shown, happy if shown == HAPPY else fear
