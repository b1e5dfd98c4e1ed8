"""EARL rig."""

import os

# OpenMP threads that spin-wait at the end of each parallel op collapse torch with 2 threads on a shared
# 2-core machine: each of the torch engine's ~60 small ops per step waits for a thread whose core another
# process has (measured: 500-950 agent-steps/s, against 44,000 with passive waiting, docs/learner.md).
# The OpenMP runtime reads this once, when torch loads it, so it is set before any module imports torch.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
