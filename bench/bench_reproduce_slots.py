"""Milliseconds per lockstep step of the batch runner (scripted observer on) by slot count and torch threads.

    .venv/bin/python bench/bench_reproduce_slots.py [--slots 16 48 100 200 245] [--threads 1 2] [--steps 300]

What `earl reproduce` costs is (lockstep steps of its slowest slot) x (ms per step at that batch size):
these numbers size `--slots` and `--threads`. Runs are non-social from the start of a run (the longest
trials), as in the protocol's first wave.
"""

from __future__ import annotations

import argparse
import time

import torch

from rig.agent.runner import BatchRunner, RunSpec
from rig.world.scripted_observer import ScriptedObserver
from rig.settings import load_settings
from rig.world.maze import load_maze


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--slots", type=int, nargs="+", default=[16, 48, 100, 200, 245])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    maze = load_maze("reference")
    settings = load_settings()
    observer = ScriptedObserver(maze)
    print(f"{'threads':>7} {'slots':>5} {'ms/step':>8} {'agent steps/s':>13}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        for slots in args.slots:
            specs = [RunSpec(settings["a"], k, k) for k in range(slots)]
            runner = BatchRunner(maze, specs, slots=slots, trials=200, cap=5000, observer=observer)
            runner.advance(20)  # warm-up
            started = time.perf_counter()
            runner.advance(args.steps)
            ms = (time.perf_counter() - started) / args.steps * 1000
            print(f"{threads:>7} {slots:>5} {ms:>8.3f} {slots / ms * 1000:>13.0f}")


if __name__ == "__main__":
    main()
