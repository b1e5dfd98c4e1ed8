"""What the reference learner and the engines share, so that they start from the same numbers.

- the network layout: 12 nets of 24-24-1 (V, Q_0..Q_4, N_0..N_4 and the social-reward net R_social),
- initial weights from a run's seed (numpy, independent of which batch slot the run lands in),
- the action-selection uniforms: a counter-based hash of (seed, step counter), so a run's random stream
  depends on nothing but its seed and how many steps it has taken (and resumes exactly from a counter),
- the per-trial schedules of docs/design.md section 3.

numpy only: the torch engine's batched hash is `rig.agent.batched.action_uniforms`.
"""

from __future__ import annotations

import numpy as np

INPUTS = 24
HIDDEN = 24
ACTIONS = 5
V = 0
Q = slice(1, 1 + ACTIONS)  # Q_a is net 1 + a
N = slice(1 + ACTIONS, 1 + 2 * ACTIONS)  # N_a is net 6 + a
SOCIAL = 1 + 2 * ACTIONS  # R_social, trained only in setting c
NETS = SOCIAL + 1
INIT_RANGE = 0.3
GAMMA = 0.99

_MASK32 = 0xFFFFFFFF


def run_seed(base_seed: int, run: int) -> int:
    """The seed of run `run` (from 0) under a base seed: `earl reproduce --seed` and the live agent's
    `agent.seed` both use it, so run k is the same run (initial weights, action stream) in every setting."""
    return base_seed * 1_000_003 + run


def initial_weights(seed: int) -> dict[str, np.ndarray]:
    """Weights uniform(-0.3, 0.3), biases 0, for all 12 nets of one run: w1 (12, 24, 24) [net, hidden,
    input], b1 (12, 24), w2 (12, 24), b2 (12,), float64."""
    rng = np.random.default_rng(seed)
    return {
        "w1": rng.uniform(-INIT_RANGE, INIT_RANGE, (NETS, HIDDEN, INPUTS)),
        "b1": np.zeros((NETS, HIDDEN)),
        "w2": rng.uniform(-INIT_RANGE, INIT_RANGE, (NETS, HIDDEN)),
        "b2": np.zeros(NETS),
    }


def _hash32_np(x: np.ndarray) -> np.ndarray:
    # lowbias32 (C. Wellons): a well-mixed 32-bit integer hash, cheap in any array library.
    x = x & _MASK32
    x = x ^ (x >> np.uint64(16))
    x = (x * np.uint64(0x7FEB352D)) & _MASK32
    x = x ^ (x >> np.uint64(15))
    x = (x * np.uint64(0x846CA68B)) & _MASK32
    return x ^ (x >> np.uint64(16))


def seed_key(seed: int) -> int:
    """The per-run key mixed into every action uniform."""
    return int(_hash32_np(np.uint64((seed ^ 0x9E3779B9) & _MASK32)))


def action_uniform(key: int, counter: int) -> float:
    """The uniform in [0, 1) that picks the action at step `counter` (0, 1, ... over the whole run)."""
    h = _hash32_np(_hash32_np(np.uint64(counter & _MASK32)) ^ np.uint64(key))
    return float(h >> np.uint64(8)) * 2.0**-24


def pick_action(probabilities: np.ndarray, u: float) -> int:
    """Inverse-CDF draw: the first action whose cumulative probability exceeds u."""
    cumulative = np.cumsum(probabilities)
    return int(min(np.sum(cumulative[:-1] <= u * cumulative[-1]), ACTIONS - 1))


BETA_END = 6.0  # the schedules' last values in docs/design.md section 3 (a variant may change them)
LR_END = 0.001


def beta_at(trial_index, trials: int, end=BETA_END):
    """Boltzmann inverse temperature for trial index t = 0..trials-1: 3 + (t / trials) * (end - 3), so 3 at
    the first trial and one step short of `end` at the last (5.985 for 200 trials and end 6)."""
    return 3.0 + (trial_index / trials) * (end - 3.0)


def learning_rate_at(trial_index, trials: int, end=LR_END):
    """MLP learning rate for trial index t = 0..trials-1: 0.1 - (t / trials) * (0.1 - end), so 0.1 at the
    first trial and one step short of `end` at the last (0.0015 for 200 trials and end 0.001)."""
    return 0.1 - (trial_index / trials) * (0.1 - end)
