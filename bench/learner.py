"""Learner speed: agent-steps per second of the reference learner, the torch engine and the CPU engine, with
peak memory, and one live run's steps (the live agent's learner); then how the CPU engine's time grows with
runs and with trials.

    .venv/bin/python bench/learner.py                  # the speed table (about a minute)
    .venv/bin/python bench/learner.py --scaling         # plus the runs x trials table (about 3 more minutes)
    .venv/bin/python bench/learner.py --torch-sizes 1 15 200 --torch-threads 2

Each figure comes from its own subprocess (so each peak RSS is that engine's alone), one after the other,
for `--seconds` of wall time after a warm-up: the reference learner on one agent; the torch engine
through a BatchRunner (slots refilled, float32, as `--engine torch` runs); the CPU engine through a
CpuRunner in float64 and in float32 (`--precision float32`), each on 1 and on 2 threads. All run the default variant, non-social, 200 trials, cap 5000,
on the reference maze, with spare runs so that no engine runs out of work. The machine's load average is
printed with the figures: other processes on the same cores change them.

Each figure is given per wall-second and per CPU-second of its process (all its threads): on a shared
machine the second is the steadier one, and for 2 threads it shows what the second thread costs.
--scaling times whole CPU-engine protocols on 2 threads: 25, 50, 100, 200 runs of 200 trials, then 100
runs of 50 and 100 trials (about three minutes on two free cores).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

from rig.settings import get_setting
from rig.world.maze import load_maze


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


class Clock:
    """Wall time and this process's CPU time (every thread) since it was made: a rate per CPU-second is
    robust to other processes on the same cores, a rate per wall-second is what a user waits for."""

    def __init__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def elapsed(self) -> float:
        return time.perf_counter() - self.wall

    def rates(self, steps: int) -> dict:
        return {"rate": steps / self.elapsed(), "cpu_rate": steps / (time.process_time() - self.cpu)}


def bench_reference(variant: str, seconds: float) -> dict:
    from rig.agent.reference import ReferenceLearner

    learner = ReferenceLearner(load_maze("reference"), get_setting("non-social"), variant=variant, seed=0)
    steps = 0
    clock = Clock()
    while clock.elapsed() < seconds:
        for _ in range(100):
            learner.step()
        steps += 100
    return clock.rates(steps)


def bench_torch(runs: int, variant: str, seconds: float, threads: int, device: str) -> dict:
    import torch

    from rig.agent.runner import BatchRunner
    from rig.agent.specs import RunSpec

    setting = get_setting("non-social")
    specs = [RunSpec(setting, run=k, seed=k) for k in range(runs * 3)]  # spare runs keep slots full
    runner = BatchRunner(load_maze("reference"), specs, slots=runs, variant=variant, device=device)
    torch.set_num_threads(threads)
    runner.advance(50)  # warm-up
    chunk = max(10, 20_000 // runs)
    lockstep = 0
    clock = Clock()
    while clock.elapsed() < seconds:
        runner.advance(chunk)
        lockstep += chunk
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return clock.rates(lockstep * runs)


def bench_cpu(runs: int, variant: str, seconds: float, threads: int, precision: str) -> dict:
    from rig.agent import cpu_kernel
    from rig.agent.cpu_engine import CpuRunner
    from rig.agent.specs import RunSpec

    setting = get_setting("non-social")
    runner = CpuRunner(
        load_maze("reference"),
        [RunSpec(setting, run=k, seed=k) for k in range(runs)],
        variant=variant,
        threads=threads,
        precision=precision,
    )
    runner.advance(10)  # warm-up (and the compiled kernel's load from the cache)
    before = int(runner.istate[:, cpu_kernel.I_COUNTER].sum())
    clock = Clock()
    while clock.elapsed() < seconds:
        runner.advance(200)
    return clock.rates(int(runner.istate[:, cpu_kernel.I_COUNTER].sum()) - before)


def bench_live(engine: str, seconds: float) -> dict:
    """One live run's act + learn (no bus), as the live agent steps it unpaced: the kernel (LiveRun) or the
    torch engine at R = 1 (TorchLiveRun, the live agent's engine before the kernel). A run that finishes
    its 200 trials is followed by the next seed's (its construction counts in the time)."""
    from rig.agent.live import LiveRun
    from rig.agent.live_torch import TorchLiveRun

    make = LiveRun if engine == "cpu" else TorchLiveRun
    run = make(load_maze("reference"), get_setting("non-social"), seed=0)
    for _ in range(50):  # warm-up
        run.act()
        run.learn(0.0)
    steps = 0
    clock = Clock()
    seed = 0
    while clock.elapsed() < seconds:
        if run.finished:  # the kernel steps a whole run (200 trials) in a few seconds: the next seed
            seed += 1
            run = make(load_maze("reference"), get_setting("non-social"), seed=seed)
        for _ in range(50):
            run.act()
            run.learn(0.0)
            steps += 1
            if run.finished:
                break
    return clock.rates(steps)


def protocol_seconds(runs: int, trials: int, threads: int, variant: str) -> tuple[float, int]:
    """Wall time of `runs` CPU-engine runs of `trials` trials each, to the end; and their agent-steps."""
    from rig.agent import cpu_kernel
    from rig.agent.cpu_engine import CpuRunner
    from rig.agent.specs import RunSpec

    setting = get_setting("non-social")
    runner = CpuRunner(
        load_maze("reference"),
        [RunSpec(setting, run=k, seed=k) for k in range(runs)],
        variant=variant,
        threads=threads,
        trials=trials,
    )
    runner.advance(1)
    clock = Clock()
    while not runner.finished:
        runner.advance(2000)
    return clock.elapsed(), int(runner.istate[:, cpu_kernel.I_COUNTER].sum())


def measure(kind: str, args: argparse.Namespace) -> dict:
    """One figure in this process (called in a subprocess by `main`)."""
    if kind == "reference":
        rates = bench_reference(args.variant, args.seconds)
    elif kind.startswith("torch"):
        rates = bench_torch(int(kind.split(":")[1]), args.variant, args.seconds, args.torch_threads, args.device)
    elif kind.startswith("live"):
        rates = bench_live(kind.split(":")[1], args.seconds)
    elif kind.startswith("cpu"):  # cpu:threads:precision
        _, threads, precision = kind.split(":")
        rates = bench_cpu(args.cpu_runs, args.variant, args.seconds, int(threads), precision)
    else:  # protocol:runs:trials
        _, runs, trials = kind.split(":")
        seconds, steps = protocol_seconds(int(runs), int(trials), 2, args.variant)
        return {"seconds": seconds, "steps": steps, "rss": peak_rss_mib()}
    return {**rates, "rss": peak_rss_mib()}


def in_subprocess(kind: str, argv: list[str]) -> dict:
    out = subprocess.run([sys.executable, __file__, *argv, "--one", kind], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variant", default="default")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--torch-sizes", type=int, nargs="+", default=[200])
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--cpu-runs", type=int, default=200)
    parser.add_argument("--no-reference", action="store_true")
    parser.add_argument("--scaling", action="store_true", help="also time whole protocols: runs x trials")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # internal: measure one figure and print it as JSON
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(measure(args.one, args)))
        return 0
    argv = [a for a in (sys.argv[1:] if argv is None else argv) if a != "--scaling"]
    print(
        f"load average before: {load()}; cpus: {os.cpu_count()}; variant {args.variant}, non-social, "
        f"200 trials, cap 5000, {args.seconds:g} s per figure"
    )
    kinds = [] if args.no_reference else [("reference", "reference (numpy, one agent, float64)")]
    kinds += [(f"torch:{r}", f"torch R={r}, {args.torch_threads} thread(s), float32") for r in args.torch_sizes]
    kinds += [
        (f"cpu:{t}:{p}", f"cpu engine R={args.cpu_runs}, {t} thread(s), {p}")
        for p in ("float64", "float32")
        for t in (1, 2)
    ]
    kinds += [("live:torch", "live run, torch engine R=1, float32"), ("live:cpu", "live run, CPU kernel, float64")]
    print(f"{'':<42} {'agent-steps/s':>13} {'per CPU-second':>15} {'peak RSS':>9}")
    figures = {}
    for kind, label in kinds:
        m = figures[kind] = in_subprocess(kind, argv)
        print(f"{label:<42} {m['rate']:>13,.0f} {m['cpu_rate']:>15,.0f} {m['rss']:>5.0f} MiB   (load {load()})")
    cpu1, cpu2 = figures["cpu:1:float64"], figures["cpu:2:float64"]
    for kind in [k for k, _ in kinds if k.startswith("torch")]:
        base = figures[kind]
        print(
            f"cpu engine / {kind.replace(':', ' R=')} ({args.torch_threads} thread(s)): "
            f"1 thread {cpu1['rate'] / base['rate']:.1f}x, 2 threads {cpu2['rate'] / base['rate']:.1f}x"
            f" (per CPU-second {cpu1['cpu_rate'] / base['cpu_rate']:.1f}x)"
        )
    print(
        f"live run (act + learn, no bus), kernel / torch engine: "
        f"{figures['live:cpu']['rate'] / figures['live:torch']['rate']:.1f}x"
    )
    for p in ("float64", "float32"):
        one, two = figures[f"cpu:1:{p}"], figures[f"cpu:2:{p}"]
        print(
            f"cpu engine {p}, 2 threads / 1 thread: {two['rate'] / one['rate']:.2f}x "
            f"(per CPU-second {two['cpu_rate'] / one['cpu_rate']:.2f}: 1.00 would be perfect scaling)"
        )
    for t in (1, 2):
        print(
            f"cpu engine, {t} thread(s), float32 / float64: "
            f"{figures[f'cpu:{t}:float32']['rate'] / figures[f'cpu:{t}:float64']['rate']:.2f}x "
            f"(per CPU-second {figures[f'cpu:{t}:float32']['cpu_rate'] / figures[f'cpu:{t}:float64']['cpu_rate']:.2f}x)"
        )
    if args.scaling:
        print("\nCPU engine, 2 threads, whole runs (non-social, every run to its last trial)")
        print(f"{'runs':>6} {'trials':>7} {'wall s':>8} {'agent-steps':>12} {'agent-steps/s':>14} {'peak RSS':>9}")
        for runs, trials in ((25, 200), (50, 200), (100, 200), (200, 200), (100, 50), (100, 100)):
            m = in_subprocess(f"protocol:{runs}:{trials}", argv)
            print(
                f"{runs:>6} {trials:>7} {m['seconds']:>8.1f} {m['steps']:>12,} {m['steps'] / m['seconds']:>14,.0f}"
                f" {m['rss']:>5.0f} MiB   (load {load()})"
            )
    print(f"load average after: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
