"""The numba kernel of the CPU engine (`rig.agent.cpu_engine`): the learner of `rig.agent.reference`, one run
at a time, each run for up to `max_steps` steps per call, runs handed to whichever of the threads is free.

A run touches only its own rows of the state arrays, so its numbers depend on nothing but its seed and
inputs: not on the thread count, the order runs are scheduled in, or how its steps are split into calls.
Weights are kept input-major per run (w1 (24, 12*24): column block k is net k), so that every forward
pass and every SGD update is a loop over 288 contiguous hidden units that the compiler vectorizes
without reordering any sum: z[h] accumulates s[0] w[0, h] + s[1] w[1, h] + ... in the same order on
every path (terms with an input exactly 0, most of the food and wall features, are left out: they add
nothing and change nothing).

The kernel is compiled once per precision of the arrays it is given (float64 or float32 weights, traces and
scratch; positions, rewards and schedules stay float64): every scalar that enters a vector loop is cast to
the weights' type (`_like`), so that a float32 loop is not widened to float64 by a constant.

Compiled code is cached on disk (`cache=True`): in `rig/agent/__pycache__/` beside this file, or under
$NUMBA_CACHE_DIR when that is set. The first call after an install or an edit compiles (about half a
minute); later processes load it.
"""

from __future__ import annotations

import math
import os

import numba
import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.core.codegen import get_host_cpu_features
from numba.extending import intrinsic

# numba's own thread pool, not OpenMP: once numba's OpenMP threads exist, torch's OpenMP ops in the same
# process ran 15 times slower (measured: 29,000 -> 1,800 agent-steps per CPU-second of the torch engine).
# One parallel region per call needs nothing more. Set before the first parallel call; the environment's
# NUMBA_THREADING_LAYER is respected.
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"
# LLVM's tuning for AVX-512 CPUs prefers 256-bit vectors; the kernel's loops over 288 hidden units (12 nets x 24) run about
# a quarter faster in 512-bit ones (measured on this machine's Xeon). Only where the host has AVX-512, only
# unless NUMBA_CPU_NAME / NUMBA_CPU_FEATURES say otherwise, and before anything is compiled. The features
# are part of numba's cache key, so a cache made here is not loaded on a CPU without them.
_HOST_FEATURES = get_host_cpu_features()
if numba.config.CPU_NAME is None and numba.config.CPU_FEATURES is None and "+avx512f" in _HOST_FEATURES.split(","):
    numba.config.CPU_FEATURES = _HOST_FEATURES + ",-prefer-256-bit"

from rig.agent import core
from rig.participants import model as participant_model

INPUTS = core.INPUTS
H = core.HIDDEN
NETS = core.NETS
NH = NETS * H
A = core.ACTIONS
V = core.V
Q0 = core.Q.start  # Q_a is net Q0 + a
N0 = core.N.start  # N_a is net N0 + a
SOCIAL = core.SOCIAL
GAMMA = core.GAMMA
HEADINGS = 16
CELL = 20.0
PAD = 2

# Per-run parameters (float64 row of `params`): the variant's switches, the setting, the emotion hooks.
P_COMPENSATION, P_CLIP, P_VALUE_LR, P_DECAY, P_BETA_GAIN, P_ACTOR_CRITIC, P_TRACE, P_CENTRE = range(8)
P_PTRACE, P_PTRACE_SCALE, P_MAGNITUDE, P_WINDOW_FIRST, P_WINDOW_LAST, P_LEARNS_SOCIAL = range(8, 14)
P_BETA_SCALE, P_LR_SCALE = 14, 15
# The setting's feedback channels (rig.settings): feedback "policy" (else "reward"), how the
# learned model is used after the window, the bias gain, model_training "social-cell" (else "window").
P_POLICY, P_MODEL_USE, P_BIAS_GAIN, P_CELL_ONLY = 16, 17, 18, 19
P_BETA_END, P_LR_END = 20, 21  # the schedules' last values (variant.beta_end, variant.lr_end)
P_CREDIT = 22  # feedback "credit": the credit window W in paced steps (0: another channel)
PARAMS = 23
CREDIT_MAX = 8  # the longest credit window (rig.settings.CREDIT_WINDOW's bound)
USE_REWARD, USE_SHAPING, USE_BIAS, USE_NONE = 0, 1, 2, 3  # P_MODEL_USE values (MODEL_USE's order)
# Per-run integer state (`istate`) and float state (`fstate`).
I_HEADING, I_COUNTER, I_TRIAL, I_STEP, I_EVENTS, I_KEY = range(6)
ISTATE = 6
F_X, F_Y, F_ENV, F_SOCIAL = range(4)
FSTATE = 4
# A finished trial in the record buffers: ints (trial, steps, capped, events), floats (env, social).
R_TRIAL, R_STEPS, R_CAPPED, R_EVENTS = range(4)
R_ENV, R_SOCIAL_REWARD = range(2)
# Per-run participant state (`pstate`): paced steps so far (in `e` inside the window), the participant's key.
PS_PACED, PS_KEY = 0, 1
PSTATE = 2
# Where `human` comes from: none (0 everywhere), the scripted observer's table, a given sequence
# human_seq[run, counter] (tests drive the reference learner with the same sequence), or a virtual
# participant (`rig.participants.model`) reacting to the table's judgement at each paced step.
HUMAN_NONE, HUMAN_TABLE, HUMAN_SEQUENCE, HUMAN_PARTICIPANT = 0, 1, 2, 3

MASK32 = participant_model.MASK32
_hash32 = participant_model.hash32  # lowbias32, as core._hash32_np


@njit(cache=True)
def action_uniform(key, counter):
    """core.action_uniform, compiled."""
    h = _hash32(_hash32(np.uint64(counter) & MASK32) ^ np.uint64(key))
    return float(h >> np.uint64(8)) * 2.0**-24


@njit(cache=True)
def _move(x, y, heading, action, turn, moves, step_dx, step_dy, kind):
    """World.step: turn, then move unless the end point lies in a wall cell. (x, y, heading, the kind of
    the cell entered: 1 path, 2 food; -1 when the agent did not move)."""
    heading = (heading + turn[action]) % HEADINGS
    if moves[action]:
        nx = x + step_dx[heading]
        ny = y + step_dy[heading]
        cell_kind = kind[math.floor(ny / CELL) + PAD, math.floor(nx / CELL) + PAD]
        if cell_kind != 0:  # 0 = WALL
            return nx, ny, heading, cell_kind
    return x, y, heading, -1


@njit(cache=True)
def _percept(x, y, heading, centre, grid, sensor_dx, sensor_dy, out):
    # World.percept: bilinear (path, wall, food) at 8 sensor points, the same operations in the same order.
    for k in range(8):
        u = (x + sensor_dx[heading, k]) / CELL - 0.5 + PAD
        v = (y + sensor_dy[heading, k]) / CELL - 0.5 + PAD
        i0 = math.floor(u)
        j0 = math.floor(v)
        a = u - i0
        b = v - j0
        for f in range(3):
            value = (
                (1 - a) * (1 - b) * grid[f, j0, i0]
                + a * (1 - b) * grid[f, j0, i0 + 1]
                + (1 - a) * b * grid[f, j0 + 1, i0]
                + a * b * grid[f, j0 + 1, i0 + 1]
            )
            out[f * 8 + k] = 2.0 * value - 1.0 if centre else value


# exp(x) = 2**k * e**r, |r| <= ln 2 / 2: Cody-Waite reduction and a degree-13 Taylor polynomial, in a
# form the compiler vectorizes (math.exp stays scalar, and was half of a step's time). Within 1.5 ulp
# of numpy's exp; the equivalence tests hold it to the reference learner.
LOG2E = 1.4426950408889634
LN2_HI = 6.93147180369123816490e-01
LN2_LO = 1.90821492927058770002e-10
FAST = dict(cache=True, error_model="numpy", fastmath={"contract"})


@intrinsic
def _float_from_bits(typingctx, bits):
    """The float64 whose bits are the int64 `bits`, or the float32 of the int32 `bits` (a register move;
    numba has no scalar view)."""
    if bits == types.int64:
        result, llvm_type = types.float64, ir.DoubleType()
    elif bits == types.int32:
        result, llvm_type = types.float32, ir.FloatType()
    else:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_type)

    return result(bits), codegen


@intrinsic
def _bits_of_float(typingctx, value):
    """The int64 bits of a float64, the int32 bits of a float32 (`_float_from_bits` reversed)."""
    if value == types.float64:
        result, llvm_type = types.int64, ir.IntType(64)
    elif value == types.float32:
        result, llvm_type = types.int32, ir.IntType(32)
    else:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_type)

    return result(value), codegen


# 2**k from the float k, in vector registers: k + 2**52 + 1023 holds k + 1023 in its low mantissa bits, which a
# shift moves into the exponent field (x86 before AVX-512 has no vector float64-to-int64 conversion: through
# an integer, every lane went out to a scalar register and back). float32: 2**23 + 127, shifted by 23.
EXP2_SHIFT64 = 2.0**52 + 1023


# The float32 exp: the same reduction with float32's constants (ln 2 split so that k * LN2_HI32 is exact for
# |k| < 2**7) and a degree-7 Taylor polynomial, whose error (r**8 / 8!, under 6e-9) is below float32's ulp.
F32 = np.float32
LOG2E32, LN2_HI32, LN2_LO32 = F32(LOG2E), F32(0.693359375), F32(-2.12194440e-4)
EXP32_COEFFICIENTS = tuple(F32(1.0 / math.factorial(n)) for n in range(7, -1, -1))
ONE32, HALF32, CLAMP32 = F32(1.0), F32(0.5), F32(87.0)  # exp(87) < float32's largest; 2**k stays normal
EXP2_SHIFT32 = F32(2.0**23 + 127)


@njit(**FAST)
def _sigmoid(z, lo, hi, out):
    """out[h] = 1 / (1 + exp(-z[h])) for h in lo..hi-1, in the arrays' precision."""
    if z.itemsize == 4:
        _sigmoid32(z, lo, hi, out)
        return
    # One loop, so that the divisions overlap the polynomials' multiply-adds.
    for h in range(lo, hi):
        x = min(max(-z[h], -700.0), 700.0)
        k = np.floor(x * LOG2E + 0.5)  # an integer-valued float
        r = (x - k * LN2_HI) - k * LN2_LO
        q = 1.0 / 6227020800.0
        q = q * r + 1.0 / 479001600.0
        q = q * r + 1.0 / 39916800.0
        q = q * r + 1.0 / 3628800.0
        q = q * r + 1.0 / 362880.0
        q = q * r + 1.0 / 40320.0
        q = q * r + 1.0 / 5040.0
        q = q * r + 1.0 / 720.0
        q = q * r + 1.0 / 120.0
        q = q * r + 1.0 / 24.0
        q = q * r + 1.0 / 6.0
        q = q * r + 0.5
        q = q * r + 1.0
        q = q * r + 1.0
        out[h] = 1.0 / (1.0 + q * _float_from_bits(_bits_of_float(k + EXP2_SHIFT64) << 52))  # q * 2**k = exp(x)


@njit(**FAST)
def _sigmoid32(z, lo, hi, out):
    c7, c6, c5, c4, c3, c2, c1, c0 = EXP32_COEFFICIENTS
    for h in range(lo, hi):
        x = min(max(-F32(z[h]), -CLAMP32), CLAMP32)
        k = np.floor(x * LOG2E32 + HALF32)
        r = (x - k * LN2_HI32) - k * LN2_LO32
        q = ((((((c7 * r + c6) * r + c5) * r + c4) * r + c3) * r + c2) * r + c1) * r + c0
        out[h] = ONE32 / (ONE32 + q * _float_from_bits(np.int32(_bits_of_float(k + EXP2_SHIFT32) << 23)))


@njit(**FAST)
def _forward(w1, b1, s, first, last, z, hidden):
    # Pre-activations and hidden units of nets first..last-1 on input s (columns first*H .. last*H).
    lo, hi = first * H, last * H
    if last == first + 1:
        # One net (V or R_social): loops of constant length H, which the compiler turns into whole vectors
        # (with a length it cannot see, 24 units fell to its scalar remainder loop). Same sums, same order.
        for j in range(H):
            z[lo + j] = 0.0
        for i in range(INPUTS):
            si = s[i]
            if si != 0.0:  # as in `_update_and_forward`
                for j in range(H):
                    z[lo + j] += si * w1[i, lo + j]
        for j in range(H):
            z[lo + j] += b1[lo + j]
        _sigmoid(z, lo, lo + H, hidden)
        return
    for h in range(lo, hi):
        z[h] = 0.0
    for i in range(INPUTS):  # the order of `_update_and_forward`, so both give the same bits
        si = s[i]
        if si != 0.0:
            for h in range(lo, hi):
                z[h] += si * w1[i, h]
    for h in range(lo, hi):
        z[h] += b1[h]
    _sigmoid(z, lo, hi, hidden)


@njit(**FAST)
def _output(w2, b2, hidden, k):
    total = _like(hidden[0], 0.0)
    for j in range(H):
        total += w2[k, j] * hidden[k * H + j]
    return total + b2[k]


@njit(**FAST)
def _sgd_outputs(w2, b2, hidden, out, goals, rates, first, last, d):
    """The output layer's part of MLP.train for nets first..last-1 at once, given their hidden units and
    outputs on the input with the current weights: net k steps toward goals[k] at rates[k] (0: untouched).
    Leaves in d the hidden-layer step (rate times hidden error) for `_sgd_inputs`."""
    one = _like(hidden[0], 1.0)  # in the weights' precision: a float64 1.0 would widen the loop below
    for k in range(first, last):
        base = k * H
        if rates[k] == 0.0:  # not trained (V under its trace, about half of Q and N): the step is 0
            for j in range(H):
                d[base + j] = 0.0
            continue
        e = rates[k] * (out[k] - goals[k])
        for j in range(H):
            hj = hidden[base + j]
            d[base + j] = e * w2[k, j] * hj * (one - hj)  # with the output weights before this step
        for j in range(H):
            w2[k, j] -= e * hidden[base + j]
        b2[k] -= e


@njit(**FAST)
def _sgd_inputs(w1, b1, s, d, first, last):
    lo, hi = first * H, last * H
    for i in range(INPUTS):
        si = s[i]
        for h in range(lo, hi):
            w1[i, h] -= si * d[h]
    for h in range(lo, hi):
        b1[h] -= d[h]


@njit(**FAST)
def _sgd(w1, b1, w2, b2, s, hidden, out, goals, rates, first, last, d):
    """MLP.train for nets first..last-1 at once on input s: one pass over w1 for all of them."""
    _sgd_outputs(w2, b2, hidden, out, goals, rates, first, last, d)
    _sgd_inputs(w1, b1, s, d, first, last)


@njit(**FAST)
def _update_and_forward(
    w1, b1, s, s_next, d, value_step, tw1, tb1, preference_steps, ptw1, ptb1, traced, preference_traced, z
):
    """The hidden layers of nets V, Q, N in one pass: the SGD step on s (-d s^T), then V's trace step and
    the preference traces' steps, in the reference's order; and, from the new weights as they are
    written, the pre-activations on s' that the next step starts from (one read of w1 instead of two)."""
    hi = SOCIAL * H
    for h in range(hi):
        z[h] = 0.0
    for i in range(INPUTS):
        si, ni = s[i], s_next[i]
        if traced:
            for j in range(H):
                w = (w1[i, j] - si * d[j]) + value_step * tw1[i, j]
                w1[i, j] = w
                z[j] += ni * w
        else:
            for j in range(H):
                w = w1[i, j] - si * d[j]
                w1[i, j] = w
                z[j] += ni * w
        if preference_traced:
            for m in range(2 * A):
                step, base, pbase = preference_steps[m], (Q0 + m) * H, m * H
                for j in range(H):
                    w = (w1[i, base + j] - si * d[base + j]) + step * ptw1[i, pbase + j]
                    w1[i, base + j] = w
                    z[base + j] += ni * w
        elif si != 0.0:
            for h in range(H, hi):
                w = w1[i, h] - si * d[h]
                w1[i, h] = w
                z[h] += ni * w
        elif ni != 0.0:  # the step leaves row i as it is (w - 0 d is w): only the pass on s'
            for h in range(H, hi):
                z[h] += ni * w1[i, h]
        # Both inputs 0 (food and wall features mostly are): row i neither changes nor adds to a sum.
        # Skipping a term that is exactly 0 changes no bit: no weight or sum here is ever -0.0.
    for h in range(hi):
        b = b1[h] - d[h]
        if h < H:
            if traced:
                b += value_step * tb1[h]
        elif preference_traced:
            b += preference_steps[h // H - Q0] * ptb1[h - H]
        b1[h] = b
        z[h] += b


@intrinsic
def _claim(typingctx, counter):
    """counter[0] += 1 atomically (int64 array); the value before: the next index nobody has taken."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64):
        return None

    def codegen(context, builder, signature, args):
        array = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.atomic_rmw("add", array.data, context.get_constant(types.int64, 1), "monotonic")

    return types.int64(counter), codegen


@njit(cache=True)
def _zero_traces(tw1, tb1, tw2, ptw1, ptb1, ptw2, ptb2):
    tw1[:, :] = 0.0
    tb1[:] = 0.0
    tw2[:] = 0.0
    ptw1[:, :] = 0.0
    ptb1[:] = 0.0
    ptw2[:, :] = 0.0
    ptb2[:] = 0.0


@njit(cache=True)
def _human_at(x, y, heading, table, social, resolution):
    # ScriptedObserver.__call__ for one agent: it reads (x, y) in float32; the table holds its reaction per
    # raster cell and heading, ignoring the social cell, which is checked here as the observer does.
    xf, yf = np.float32(x), np.float32(y)
    col = math.floor(xf / np.float32(resolution))
    row = math.floor(yf / np.float32(resolution))
    if col < 0 or row < 0 or row >= table.shape[0] or col >= table.shape[1]:
        return 0.0
    i = math.floor(xf / np.float32(CELL))
    j = math.floor(yf / np.float32(CELL))
    if i < 0 or j < 0 or j >= social.shape[0] or i >= social.shape[1] or not social[j, i]:
        return 0.0
    return float(table[row, col, heading])


# A step is split in two, `_act` (the choice on s and the move) and `_learn` (the human's reading, if any, and
# the updates), so that the live agent can wait for a person between them (`live_act` / `live_learn`); the
# batch loop `_run` calls both. What a step carries from one half to the other: the scratch arrays (s, s',
# the nets' hidden units and outputs on s, the preferences) and `_act`'s return values. What carries over to
# the next step: s (copied from s') and flags[Z_READY] (the update left the pre-activations on s in z).
Z_READY = 0
SCRATCH_FLAGS = 1


def new_scratch(like):
    """The per-run scratch of `_act` / `_learn` in the dtype of the array `like` (a tuple of arrays; `_run`
    makes its own)."""
    return _scratch(like)


# The halves and the scratch are inlined into `_run` (numba IR inlining): as one function, as before the
# split, the compiler sees the scratch arrays as fresh and vectorizes as it did (called apart, the batch
# loop ran 15% slower per CPU-second). The live agent calls the same functions from Python.
INLINE = dict(FAST, inline="always")


@njit(**INLINE)
def _like(scalar, value):
    """`value` as a number of `scalar`'s type (float32 or float64)."""
    return type(scalar)(value)


@njit(**INLINE)
def _scratch(like):
    """In `like`'s dtype (the weights'), so that every vector loop stays in one precision."""
    f = like.dtype
    return (
        np.empty(INPUTS, f),
        np.empty(INPUTS, f),
        np.empty(NH, f),
        np.empty(NH, f),
        np.empty(NH, f),
        np.empty(NH, f),
        np.empty(NETS, f),
        np.empty(NETS, f),
        np.empty(NH, f),
        np.empty(A, f),
        np.empty(A, f),
        np.empty(NETS, f),
        np.empty(NETS, f),
        np.empty(H, f),
        np.empty(2 * A * H, f),
        np.empty(2 * A, f),
        np.empty(NETS, f),
        np.zeros(NETS, f),
        np.zeros(NETS, f),
        np.zeros(SCRATCH_FLAGS, dtype=np.int64),
    )


@njit(**INLINE)
def _begin(r, state, world, scratch):
    """s from run r's pose (at the start of a call, or after a checkpoint): the next step starts from it."""
    (w1, b1, w2, b2, tw1, tb1, tw2, tb2, ptw1, ptb1, ptw2, ptb2, fstate, istate, params, pstate, credit_s, credit_a) = (
        state
    )
    (
        grid,
        kind,
        social_padded,
        step_dx,
        step_dy,
        sensor_dx,
        sensor_dy,
        turn,
        moves,
        start_x,
        start_y,
        start_heading,
    ) = world
    (
        s,
        s_next,
        z,
        hidden,
        z_next,
        hidden_next,
        out,
        out_next,
        d,
        probabilities,
        preferences,
        goals,
        rates,
        grad,
        pgrad,
        psteps,
        credit_out,
        credit_goals,
        credit_rates,
        flags,
    ) = scratch
    p = params[r]
    _percept(fstate[r, F_X], fstate[r, F_Y], istate[r, I_HEADING], p[P_CENTRE] != 0.0, grid, sensor_dx, sensor_dy, s)
    flags[Z_READY] = 0


@njit(**INLINE)
def _act(r, state, world, scratch, trials):
    """The first half of a step of run r: the nets on s, the Boltzmann choice, the move, s'. Returns (action,
    food reached, env reward, counter, trial, lr, in the window, in a social cell, past the window)."""
    (w1, b1, w2, b2, tw1, tb1, tw2, tb2, ptw1, ptb1, ptw2, ptb2, fstate, istate, params, pstate, credit_s, credit_a) = (
        state
    )
    (
        grid,
        kind,
        social_padded,
        step_dx,
        step_dy,
        sensor_dx,
        sensor_dy,
        turn,
        moves,
        start_x,
        start_y,
        start_heading,
    ) = world
    (
        s,
        s_next,
        z,
        hidden,
        z_next,
        hidden_next,
        out,
        out_next,
        d,
        probabilities,
        preferences,
        goals,
        rates,
        grad,
        pgrad,
        psteps,
        credit_out,
        credit_goals,
        credit_rates,
        flags,
    ) = scratch
    p = params[r]
    wr1, br1, wr2, br2 = w1[r], b1[r], w2[r], b2[r]
    clip = p[P_CLIP]
    centre = p[P_CENTRE] != 0.0
    window_first = int(p[P_WINDOW_FIRST])
    window_last = int(p[P_WINDOW_LAST])
    has_window = window_last >= window_first
    learns_social = p[P_LEARNS_SOCIAL] != 0.0
    model_use = int(p[P_MODEL_USE]) if learns_social else USE_NONE
    bias_gain = p[P_BIAS_GAIN]
    key = istate[r, I_KEY]
    x, y = fstate[r, F_X], fstate[r, F_Y]
    heading = istate[r, I_HEADING]
    trial = istate[r, I_TRIAL]
    z_ready = flags[Z_READY] != 0
    counter = istate[r, I_COUNTER]
    t = trial - 1
    beta = (3.0 + (t / trials) * (p[P_BETA_END] - 3.0)) * p[P_BETA_GAIN] * p[P_BETA_SCALE]
    lr = (0.1 - (t / trials) * (0.1 - p[P_LR_END])) * p[P_LR_SCALE]

    # All nets but R_social on s; the Boltzmann choice by the counter's uniform.
    if z_ready:  # the last step's update left the pre-activations on s
        _sigmoid(z, 0, SOCIAL * H, hidden)
    else:
        _forward(wr1, br1, s, 0, SOCIAL, z, hidden)
    for k in range(SOCIAL):
        out[k] = _output(wr2, br2, hidden, k)
    for a in range(A):
        pa = out[Q0 + a] + out[N0 + a]
        if clip > 0.0:
            pa = min(max(pa, -clip), clip)
        preferences[a] = pa
    after_window = has_window and trial > window_last
    if after_window and model_use == USE_BIAS:
        # Action bias from R_social of each action's one-step look-ahead (nobody moves).
        for a in range(A):
            ax, ay, ahead_heading, _ = _move(x, y, heading, a, turn, moves, step_dx, step_dy, kind)
            _percept(ax, ay, ahead_heading, centre, grid, sensor_dx, sensor_dy, s_next)
            _forward(wr1, br1, s_next, SOCIAL, SOCIAL + 1, z_next, hidden_next)
            preferences[a] = preferences[a] + bias_gain * _output(wr2, br2, hidden_next, SOCIAL)
    top = preferences[0]
    for a in range(1, A):
        top = max(top, preferences[a])
    total = 0.0
    for a in range(A):
        probabilities[a] = math.exp(beta * (preferences[a] - top))
        total += probabilities[a]
    for a in range(A):
        probabilities[a] /= total
    for a in range(1, A):
        probabilities[a] += probabilities[a - 1]  # now cumulative
    threshold = action_uniform(key, counter) * probabilities[A - 1]
    action = 0
    for a in range(A - 1):
        if probabilities[a] <= threshold:
            action += 1
    action = min(action, A - 1)

    x, y, heading, entered = _move(x, y, heading, action, turn, moves, step_dx, step_dy, kind)
    food = entered == 2  # FOOD
    env_reward = 10.0 if food else 0.0
    _percept(x, y, heading, centre, grid, sensor_dx, sensor_dy, s_next)
    istate[r, I_COUNTER] = counter + 1
    istate[r, I_STEP] += 1
    fstate[r, F_X], fstate[r, F_Y] = x, y
    istate[r, I_HEADING] = heading
    in_window = has_window and window_first <= trial <= window_last
    in_social_cell = social_padded[math.floor(y / CELL) + PAD, math.floor(x / CELL) + PAD]
    return action, food, env_reward, counter, trial, lr, in_window, in_social_cell, after_window


@njit(**INLINE)
def _learn(
    r,
    state,
    world,
    scratch,
    trials,
    cap,
    action,
    food,
    env_reward,
    trial,
    lr,
    in_window,
    in_social_cell,
    after_window,
    human,
    extra_reward,
    rec_i,
    rec_f,
    n_records,
):
    """The second half of `_act`'s step: `human` (-1, 0, +1) counts when the step is paced (in the window, in
    a social cell), `extra_reward` is added to r (the emotion model's hook). Returns (records in rec_i/rec_f[r]
    now, T, T - V(s), the social reward applied, V(s') before learning)."""
    (w1, b1, w2, b2, tw1, tb1, tw2, tb2, ptw1, ptb1, ptw2, ptb2, fstate, istate, params, pstate, credit_s, credit_a) = (
        state
    )
    (
        grid,
        kind,
        social_padded,
        step_dx,
        step_dy,
        sensor_dx,
        sensor_dy,
        turn,
        moves,
        start_x,
        start_y,
        start_heading,
    ) = world
    (
        s,
        s_next,
        z,
        hidden,
        z_next,
        hidden_next,
        out,
        out_next,
        d,
        probabilities,
        preferences,
        goals,
        rates,
        grad,
        pgrad,
        psteps,
        credit_out,
        credit_goals,
        credit_rates,
        flags,
    ) = scratch
    p = params[r]
    wr1, br1, wr2, br2 = w1[r], b1[r], w2[r], b2[r]
    compensation = p[P_COMPENSATION] != 0.0
    value_lr_scale = p[P_VALUE_LR]
    decay_share = p[P_DECAY]
    actor_critic = p[P_ACTOR_CRITIC] != 0.0
    value_trace = p[P_TRACE]
    centre = p[P_CENTRE] != 0.0
    ptrace = p[P_PTRACE]
    magnitude = p[P_MAGNITUDE]
    learns_social = p[P_LEARNS_SOCIAL] != 0.0
    policy_channel = p[P_POLICY] != 0.0
    model_use = int(p[P_MODEL_USE]) if learns_social else USE_NONE
    cell_only = p[P_CELL_ONLY] != 0.0
    credit_window = int(p[P_CREDIT])
    credit_states = credit_s[r] if credit_window > 0 else credit_s[0]
    credit_actions = credit_a[r] if credit_window > 0 else credit_a[0]
    trace_w1, trace_b1, trace_w2 = tw1[r], tb1[r], tw2[r]
    use_ptrace = ptrace > 0.0
    pr = r if use_ptrace else 0
    ptrace_w1, ptrace_b1, ptrace_w2, ptrace_b2 = ptw1[pr], ptb1[pr], ptw2[pr], ptb2[pr]
    one = _like(wr1[0, 0], 1.0)  # scalars that enter vector loops are cast to the weights' precision
    x, y = fstate[r, F_X], fstate[r, F_Y]
    heading = istate[r, I_HEADING]
    z_ready = False
    paced = in_window and in_social_cell  # the step waits for the human (live); the participant sees it
    paced_index = pstate[r, PS_PACED]
    r_human = 0.0
    if paced:
        r_human = magnitude * human
        pstate[r, PS_PACED] = paced_index + 1
    policy_feedback = (r_human / credit_window if credit_window > 0 else r_human) if policy_channel else 0.0
    reward_social = 0.0 if policy_channel else r_human  # the part that goes into r
    social_reward = r_human  # what the trial records report: the social signal applied this step
    if learns_social and in_window:
        if not cell_only or in_social_cell:
            _forward(wr1, br1, s_next, SOCIAL, SOCIAL + 1, z_next, hidden_next)
            out_next[SOCIAL] = _output(wr2, br2, hidden_next, SOCIAL)
            goals[SOCIAL], rates[SOCIAL] = r_human, lr
            _sgd(wr1, br1, wr2, br2, s_next, hidden_next, out_next, goals, rates, SOCIAL, SOCIAL + 1, d)
    elif after_window and model_use == USE_REWARD:
        _forward(wr1, br1, s_next, SOCIAL, SOCIAL + 1, z_next, hidden_next)
        social_reward = reward_social = _output(wr2, br2, hidden_next, SOCIAL)
    reward = env_reward + reward_social + extra_reward

    if compensation:  # every net's output on s' before learning: the compensation step's targets
        _forward(wr1, br1, s_next, 0, SOCIAL, z_next, hidden_next)
        for k in range(SOCIAL):
            out_next[k] = _output(wr2, br2, hidden_next, k)
        next_value = out_next[V]
    else:  # (at the food too, once a trial: the live agent reports V(s'), the target uses 0)
        _forward(wr1, br1, s_next, V, V + 1, z_next, hidden_next)
        next_value = _output(wr2, br2, hidden_next, V)
    v_next = 0.0 if food else next_value
    target = reward + GAMMA * v_next
    target = min(max(target, min(reward, v_next)), max(reward, v_next))
    if after_window and model_use == USE_SHAPING:  # potential-based, after topping; Phi = 0 at the food
        phi_next = 0.0
        if not food:
            _forward(wr1, br1, s_next, SOCIAL, SOCIAL + 1, z_next, hidden_next)
            phi_next = _output(wr2, br2, hidden_next, SOCIAL)
        _forward(wr1, br1, s, SOCIAL, SOCIAL + 1, z_next, hidden_next)
        social_reward = GAMMA * phi_next - _output(wr2, br2, hidden_next, SOCIAL)
        target += social_reward
    delta = target - out[V]

    # Which nets learn this step, toward what, at which rate (0 = not trained).
    for k in range(SOCIAL):
        rates[k] = 0.0
        goals[k] = 0.0
    value_rate = lr * value_lr_scale
    if value_trace > 0.0:
        # TD(lambda) for V: decay the trace and add this gradient (V's weights before this step).
        decay = _like(one, GAMMA * value_trace)
        for j in range(H):
            hj = hidden[j]
            grad[j] = wr2[V, j] * hj * (one - hj)
        for i in range(INPUTS):
            si = s[i]
            for j in range(H):
                trace_w1[i, j] = decay * trace_w1[i, j] + grad[j] * si
        for j in range(H):
            trace_b1[j] = decay * trace_b1[j] + grad[j]
            trace_w2[j] = decay * trace_w2[j] + hidden[j]
        tb2[r] = decay * tb2[r] + 1.0
    else:
        rates[V] = value_rate
        goals[V] = target
    if use_ptrace:
        # Lambda-return for Q and N: gradients with the weights before this step; traces decay.
        pdecay = _like(one, GAMMA * ptrace)
        for m in range(2 * A):
            k = Q0 + m
            for j in range(H):
                hj = hidden[k * H + j]
                pgrad[m * H + j] = wr2[k, j] * hj * (one - hj)
        for i in range(INPUTS):
            for c in range(2 * A * H):
                ptrace_w1[i, c] = pdecay * ptrace_w1[i, c]
        for c in range(2 * A * H):
            ptrace_b1[c] = pdecay * ptrace_b1[c]
        for m in range(2 * A):
            for j in range(H):
                ptrace_w2[m, j] = pdecay * ptrace_w2[m, j]
            ptrace_b2[m] = pdecay * ptrace_b2[m]
    for b in range(A):
        if actor_critic:
            # Preferences accumulate the TD error instead of regressing onto T.
            if b == action:
                rates[Q0 + b], goals[Q0 + b] = lr, out[Q0 + b] + delta + policy_feedback
            else:
                rates[N0 + b], goals[N0 + b] = lr, out[N0 + b] - delta
        elif b == action:
            rates[Q0 + b], goals[Q0 + b] = lr, target + policy_feedback
        else:
            rates[N0 + b], goals[N0 + b] = lr, -target
    if decay_share > 0.0:
        for b in range(A):
            k = N0 + b if b == action else Q0 + b
            rates[k], goals[k] = lr * decay_share, 0.0
    if compensation:  # each trained net on (s, goal), then on (s', its output on s' before this step)
        _sgd(wr1, br1, wr2, br2, s, hidden, out, goals, rates, 0, SOCIAL, d)
        _forward(wr1, br1, s_next, 0, SOCIAL, z_next, hidden_next)
        for k in range(SOCIAL):
            out[k] = _output(wr2, br2, hidden_next, k)
        _sgd(wr1, br1, wr2, br2, s_next, hidden_next, out, out_next, rates, 0, SOCIAL, d)
        z_ready = False
    else:
        _sgd_outputs(wr2, br2, hidden, out, goals, rates, 0, SOCIAL, d)
        # TD(lambda) for V and the lambda-returns for Q and N step along their traces by +-delta.
        value_step = _like(one, value_rate * delta if value_trace > 0.0 else 0.0)
        trace_rate = lr * p[P_PTRACE_SCALE]
        for m in range(2 * A):
            psteps[m] = trace_rate * (1.0 if m < A else -1.0) * delta
        _update_and_forward(
            wr1,
            br1,
            s,
            s_next,
            d,
            value_step,
            trace_w1,
            trace_b1,
            psteps,
            ptrace_w1,
            ptrace_b1,
            value_trace > 0.0,
            use_ptrace,
            z,
        )
        z_ready = True
    if value_trace > 0.0:
        for j in range(H):
            wr2[V, j] += value_step * trace_w2[j]
        br2[V] += value_step * tb2[r]
    if use_ptrace:
        # Each Q_a / N_b has moved along its decayed trace; it adds this step's gradient to its trace if
        # it was trained toward T / -T now.
        for m in range(2 * A):
            k = Q0 + m
            step = psteps[m]
            base, pbase = k * H, m * H
            for j in range(H):
                wr2[k, j] += step * ptrace_w2[m, j]
            br2[k] += step * ptrace_b2[m]
            trained_now = (m == action) if m < A else (m - A != action)
            if trained_now:
                for i in range(INPUTS):
                    si = s[i]
                    for j in range(H):
                        ptrace_w1[i, pbase + j] = ptrace_w1[i, pbase + j] + pgrad[pbase + j] * si
                for j in range(H):
                    ptrace_b1[pbase + j] = ptrace_b1[pbase + j] + pgrad[pbase + j]
                    ptrace_w2[m, j] = ptrace_w2[m, j] + hidden[base + j]
                ptrace_b2[m] = ptrace_b2[m] + 1.0

    if credit_window > 0 and paced:
        # TAMER-style credit: a reading also judges the W - 1 paced steps before it (the latest first):
        # each taken action's Q moves toward its own output + r_human / W; then this step joins them.
        if r_human != 0.0:
            share = r_human / credit_window
            for back in range(1, min(credit_window, paced_index + 1)):
                slot = (paced_index - back) % CREDIT_MAX
                k = Q0 + credit_actions[slot]
                cs = credit_states[slot]
                _forward(wr1, br1, cs, k, k + 1, z_next, hidden_next)
                credit_out[k] = _output(wr2, br2, hidden_next, k)
                credit_goals[k], credit_rates[k] = credit_out[k] + share, lr
                _sgd(wr1, br1, wr2, br2, cs, hidden_next, credit_out, credit_goals, credit_rates, k, k + 1, d)
                credit_rates[k] = 0.0
                z_ready = False
        slot = paced_index % CREDIT_MAX
        for i in range(INPUTS):
            credit_states[slot, i] = s[i]
        credit_actions[slot] = action

    fstate[r, F_ENV] += env_reward
    fstate[r, F_SOCIAL] += social_reward
    if r_human != 0.0:
        istate[r, I_EVENTS] += 1
    steps = istate[r, I_STEP]
    capped = (not food) and steps >= cap
    if food or capped:
        rec_i[r, n_records, R_TRIAL] = trial
        rec_i[r, n_records, R_STEPS] = steps
        rec_i[r, n_records, R_CAPPED] = 1 if capped else 0
        rec_i[r, n_records, R_EVENTS] = istate[r, I_EVENTS]
        rec_f[r, n_records, R_ENV] = fstate[r, F_ENV]
        rec_f[r, n_records, R_SOCIAL_REWARD] = fstate[r, F_SOCIAL]
        n_records += 1
        istate[r, I_TRIAL] = trial + 1
        istate[r, I_STEP] = 0
        istate[r, I_EVENTS] = 0
        fstate[r, F_ENV] = 0.0
        fstate[r, F_SOCIAL] = 0.0
        x, y, heading = start_x, start_y, start_heading
        _zero_traces(trace_w1, trace_b1, trace_w2, ptrace_w1, ptrace_b1, ptrace_w2, ptrace_b2)
        tb2[r] = 0.0
        _percept(x, y, heading, centre, grid, sensor_dx, sensor_dy, s_next)
        z_ready = False
    for i in range(INPUTS):
        s[i] = s_next[i]
    fstate[r, F_X], fstate[r, F_Y] = x, y
    istate[r, I_HEADING] = heading
    flags[Z_READY] = 1 if z_ready else 0
    return n_records, target, delta, social_reward, next_value


@njit(**FAST)
def _run(
    r,
    w1,
    b1,
    w2,
    b2,
    tw1,
    tb1,
    tw2,
    tb2,
    ptw1,
    ptb1,
    ptw2,
    ptb2,
    fstate,
    istate,
    params,
    grid,
    kind,
    social_padded,
    step_dx,
    step_dy,
    sensor_dx,
    sensor_dy,
    turn,
    moves,
    start_x,
    start_y,
    start_heading,
    human_mode,
    human_table,
    social_cells,
    resolution,
    human_seq,
    prow,
    pstate,
    phistory,
    credit_s,
    credit_a,
    trials,
    last_trial,
    cap,
    max_steps,
    rec_i,
    rec_f,
    rec_n,
    action_log,
    paced_log,
):
    """Advance run r (its rows of every array) by up to max_steps steps, or until its record buffer fills."""
    state = (
        w1,
        b1,
        w2,
        b2,
        tw1,
        tb1,
        tw2,
        tb2,
        ptw1,
        ptb1,
        ptw2,
        ptb2,
        fstate,
        istate,
        params,
        pstate,
        credit_s,
        credit_a,
    )
    world = (
        grid,
        kind,
        social_padded,
        step_dx,
        step_dy,
        sensor_dx,
        sensor_dy,
        turn,
        moves,
        start_x,
        start_y,
        start_heading,
    )
    scratch = _scratch(w1)
    participant = human_mode == HUMAN_PARTICIPANT
    person = prow[r] if participant else prow[0]
    person_history = phistory[r] if participant else phistory[0]
    person_key = pstate[r, PS_KEY]
    _begin(r, state, world, scratch)
    n_records = 0
    buffer = rec_i.shape[1]
    for _ in range(max_steps):
        if istate[r, I_TRIAL] > last_trial or n_records == buffer:
            break
        action, food, env_reward, counter, trial, lr, in_window, in_social_cell, after_window = _act(
            r, state, world, scratch, trials
        )
        if counter < action_log.shape[1]:
            action_log[r, counter] = action
        human = 0.0
        if in_window and in_social_cell:  # paced: the human's reading, from where this run takes it
            x, y, heading = fstate[r, F_X], fstate[r, F_Y], istate[r, I_HEADING]
            paced_index = pstate[r, PS_PACED]
            if human_mode == HUMAN_TABLE:
                human = _human_at(x, y, heading, human_table, social_cells, resolution)
            elif human_mode == HUMAN_SEQUENCE:
                human = human_seq[r, counter]
            elif participant:
                judgement = int(_human_at(x, y, heading, human_table, social_cells, resolution))
                shown, intensity = participant_model.react(person, person_key, paced_index, person_history, judgement)
                human = float(participant_model.dominant(shown, intensity))
                if paced_index < paced_log.shape[1]:
                    paced_log[r, paced_index, 0] = judgement
                    paced_log[r, paced_index, 1] = int(human)
        n_records = _learn(
            r,
            state,
            world,
            scratch,
            trials,
            cap,
            action,
            food,
            env_reward,
            trial,
            lr,
            in_window,
            in_social_cell,
            after_window,
            human,
            0.0,
            rec_i,
            rec_f,
            n_records,
        )[0]
    rec_n[r] = n_records


@njit(parallel=True, **FAST)
def advance(
    active,
    w1,
    b1,
    w2,
    b2,
    tw1,
    tb1,
    tw2,
    tb2,
    ptw1,
    ptb1,
    ptw2,
    ptb2,
    fstate,
    istate,
    params,
    grid,
    kind,
    social_padded,
    step_dx,
    step_dy,
    sensor_dx,
    sensor_dy,
    turn,
    moves,
    start_x,
    start_y,
    start_heading,
    human_mode,
    human_table,
    social_cells,
    resolution,
    human_seq,
    prow,
    pstate,
    phistory,
    credit_s,
    credit_a,
    trials,
    last_trial,
    cap,
    max_steps,
    rec_i,
    rec_f,
    rec_n,
    action_log,
    paced_log,
    threads,
):
    """Runs `active` (indices into the arrays' rows), up to max_steps steps each, each stopping after trial
    `last_trial` (schedules span `trials`); run r's finished trials go to rec_i/rec_f[r, :rec_n[r]].
    action_log[r, counter] gets the action of step `counter` where the log is that long (tests), and with a
    virtual participant paced_log[r, paced step] its (judgement, the reading the learner took). `threads`:
    numba's thread count for this call (passed in: reading it here would keep the function from the cache)."""
    # Runs are handed out one at a time to whichever thread is free, not split in equal shares in advance:
    # runs differ in length (finishing, a full record buffer), and on a shared machine a thread that loses
    # its core would otherwise hold up the whole call while the other waits.
    next_run = np.zeros(1, dtype=np.int64)
    for _ in prange(threads):
        while True:
            q = _claim(next_run)
            if q >= active.shape[0]:
                break
            _run(
                active[q],
                w1,
                b1,
                w2,
                b2,
                tw1,
                tb1,
                tw2,
                tb2,
                ptw1,
                ptb1,
                ptw2,
                ptb2,
                fstate,
                istate,
                params,
                grid,
                kind,
                social_padded,
                step_dx,
                step_dy,
                sensor_dx,
                sensor_dy,
                turn,
                moves,
                start_x,
                start_y,
                start_heading,
                human_mode,
                human_table,
                social_cells,
                resolution,
                human_seq,
                prow,
                pstate,
                phistory,
                credit_s,
                credit_a,
                trials,
                last_trial,
                cap,
                max_steps,
                rec_i,
                rec_f,
                rec_n,
                action_log,
                paced_log,
            )
