"""Learner speed: agent-steps per second of the reference learner and of the batched engine, plus peak RSS.

    .venv/bin/python bench/learner.py                 # reference, batched R = 1, 15, 200
    .venv/bin/python bench/learner.py --sizes 200 --dtype float64 --threads 2

The batched engine runs through a BatchRunner (200 trials, cap 5000, slots refilled) with the default
variant on the reference maze, for `--seconds` of wall time per size after a short warm-up. The machine's
load average is printed with the figures: other processes on the same cores change them.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time

import torch

from rig.agent.reference import ReferenceLearner
from rig.agent.runner import BatchRunner, RunSpec
from rig.experiment.settings import get_setting
from rig.world.maze import load_maze


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def bench_reference(maze, variant: str, seconds: float) -> float:
    learner = ReferenceLearner(maze, get_setting("non-social"), variant=variant, seed=0)
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(100):
            learner.step()
        steps += 100
    return steps / (time.perf_counter() - start)


def bench_batched(maze, runs: int, variant: str, seconds: float, device: str, dtype, threads: int) -> float:
    setting = get_setting("non-social")
    specs = [RunSpec(setting, run=k, seed=k) for k in range(runs * 3)]  # spare runs keep slots full
    runner = BatchRunner(maze, specs, slots=runs, variant=variant, device=device, dtype=dtype)
    torch.set_num_threads(threads)
    runner.advance(50)  # warm-up
    chunk = max(10, 20_000 // runs)
    lockstep = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        runner.advance(chunk)
        lockstep += chunk
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return lockstep * runs / (time.perf_counter() - start)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 15, 200])
    parser.add_argument("--variant", default="default")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--no-reference", action="store_true")
    args = parser.parse_args(argv)
    maze = load_maze("reference")
    dtype = getattr(torch, args.dtype)
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}; cpus: {os.cpu_count()}; "
          f"torch {torch.__version__}, {args.threads} thread(s), {args.dtype}, variant {args.variant}")
    if not args.no_reference:
        rate = bench_reference(maze, args.variant, args.seconds)
        print(f"reference (numpy, one agent):   {rate:>10,.0f} agent-steps/s   peak RSS {peak_rss_mib():.0f} MiB")
    for runs in args.sizes:
        rate = bench_batched(maze, runs, args.variant, args.seconds, args.device, dtype, args.threads)
        print(f"batched R={runs:<4} ({args.device}):    {rate:>10,.0f} agent-steps/s   "
              f"peak RSS {peak_rss_mib():.0f} MiB")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
