"""The torch engine at thousands of runs in lockstep: agent-steps per second and memory against the batch size,
for a machine with a GPU (it runs on the CPU too, at small sizes, to check that it works).

    .venv/bin/python bench/gpu_learner.py --device cuda --runs 1000 4000 16000 64000
    .venv/bin/python bench/gpu_learner.py --device cpu --runs 8 32 --seconds 2      # a check, not a figure

For each size: a `BatchedLearner` of that many runs (non-social, the default variant unless --variant,
float32 unless --float64; 200-trial schedules, cap 5000) steps act + learn in lockstep for `--seconds` after
a warm-up, each run reset where it ends a trial, as `earl reproduce --engine torch` runs its batches (without
its refills and rows). Printed: agent-steps/s (runs x lockstep steps per wall second, the device synchronised
before each clock reading), lockstep steps/s, and peak device memory (CUDA) or peak RSS (CPU). A size that
runs out of device memory is reported and the next sizes are skipped.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from rig.agent.batched import BatchedLearner
from rig.settings import get_setting
from rig.world.maze import load_maze


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def measure(runs: int, device: torch.device, dtype: torch.dtype, variant: str, seconds: float) -> dict:
    maze, setting = load_maze("reference"), get_setting("non-social")
    engine = BatchedLearner(maze, runs, variant=variant, device=device, dtype=dtype, threads=None)
    for slot in range(runs):
        engine.load_run(slot, seed=slot, setting=setting)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)

    def lockstep(n: int) -> None:
        for _ in range(n):
            engine.act()
            engine.learn()  # trials that end are reset inside learn(): every slot keeps stepping

    lockstep(20)  # warm-up: kernels, allocator, uniforms
    sync(device)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        lockstep(20)
        steps += 20
        sync(device)
    wall = time.perf_counter() - start
    memory = (
        torch.cuda.max_memory_allocated(device) / 2**20
        if device.type == "cuda"
        else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    )
    return {"agent_steps": runs * steps / wall, "lockstep": steps / wall, "memory_mib": memory}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--runs", type=int, nargs="+", default=[1000, 4000, 16000])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--variant", default="default")
    parser.add_argument("--float64", action="store_true", help="float64 instead of the engine's float32")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print(f"--device {args.device}: torch {torch.__version__} sees no CUDA GPU", file=sys.stderr)
        return 2
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    dtype = torch.float64 if args.float64 else torch.float32
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {torch.get_num_threads()} thread(s)"
    print(
        f"torch {torch.__version__} on {name}; {dtype}, variant {args.variant}, non-social; "
        f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    print(f"{'runs':>8} {'agent-steps/s':>15} {'lockstep steps/s':>17} {'peak memory':>12}")
    for runs in args.runs:
        try:
            m = measure(runs, device, dtype, args.variant, args.seconds)
        except torch.OutOfMemoryError:
            print(f"{runs:>8} out of device memory; larger sizes skipped")
            break
        print(f"{runs:>8} {m['agent_steps']:>15,.0f} {m['lockstep']:>17,.1f} {m['memory_mib']:>8,.0f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
