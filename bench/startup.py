"""Start-up: wall time of `earl --help` and of a small `earl reproduce` from a fresh process to its last file.

    .venv/bin/python bench/startup.py                       # this checkout, warm compile cache
    .venv/bin/python bench/startup.py --cold                # also once with an empty numba cache
    .venv/bin/python bench/startup.py --root /tmp/before    # another checkout (e.g. `git archive` of main)

The job is the one docs/learner.md measured (issue 26): `earl reproduce --out DIR --trials 1 --runs 200
--social-runs 0 --no-progress`, 200 non-social runs of one trial (about 500,000 agent-steps), then the
parquet file, the analysis, figure 2 and the summary; in each `--precision`. Each figure is the best of
`--repeat` fresh processes (a new DIR each time), with the machine's load average: other processes on the
same cores add to every figure. "in run" is the part `summary.json` times from the runner's construction
to the summary (session_wall_seconds), "stepping" the part spent in the loop (compute_seconds, the
compiled kernel's load from the cache included); "outside" the rest of the wall time: the interpreter,
the imports, figure 2 (drawn after the summary) and the exit. The run's part shares the cores with
whatever else runs, so "outside" is the steadier figure to compare checkouts by. Cold: NUMBA_CACHE_DIR
set to an empty folder, so the kernel is compiled in that process (a first run after an install or an
edit of the kernel).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
JOB = ["--trials", "1", "--runs", "200", "--social-runs", "0", "--no-progress"]


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def timed(argv: list[str], root: Path, env: dict | None = None) -> float:
    """Wall seconds of `python -m rig.cli ARGV` run from `root` (its rig package, not the installed one)."""
    started = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "rig.cli", *argv],
        cwd=root,
        check=True,
        capture_output=True,
        env={**os.environ, "PYTHONPATH": str(root), **(env or {})},
    )
    return time.perf_counter() - started


def reproduce_once(root: Path, precision: str | None, env: dict | None = None) -> tuple[float, dict]:
    with tempfile.TemporaryDirectory() as tmp:
        extra = [] if precision is None else ["--precision", precision]
        wall = timed(["reproduce", "--out", f"{tmp}/out", *JOB, *extra], root, env)
        timing = json.loads(Path(f"{tmp}/out/summary.json").read_text())["timing"]
    return wall, timing


def show(label: str, wall: float, timing: dict) -> None:
    run = timing["session_wall_seconds"]
    print(
        f"{label:<38} {wall:>7.2f} s wall   in run {run:.2f} s, stepping {timing['compute_seconds']:.2f} s, "
        f"outside {wall - run:.2f} s   (load {load()})"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", type=Path, default=ROOT, help="the checkout to run (default: this one)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--cold", action="store_true", help="also once with an empty numba cache")
    parser.add_argument(
        "--precisions",
        nargs="+",
        default=["float64", "float32"],
        help="--precision values to run ('default': give none, for checkouts without it)",
    )
    args = parser.parse_args(argv)
    root = args.root.resolve()
    probe = subprocess.run(
        [sys.executable, "-c", "import rig; print(rig.__file__)"],
        cwd=root,
        text=True,
        capture_output=True,
        check=True,
        env={**os.environ, "PYTHONPATH": str(root)},
    )
    print(f"checkout {root} (rig from {probe.stdout.strip()}); load average {load()}; cpus {os.cpu_count()}")
    helps = [timed(["--help"], root) for _ in range(max(args.repeat, 5))]
    print(
        f"{'earl --help':<38} {min(helps):>7.2f} s wall   (best of {len(helps)}; median "
        f"{sorted(helps)[len(helps) // 2]:.2f} s; load {load()})"
    )
    for precision in args.precisions:
        value = None if precision == "default" else precision
        if args.cold:
            with tempfile.TemporaryDirectory() as cache:
                wall, timing = reproduce_once(root, value, {"NUMBA_CACHE_DIR": cache})
            show(f"reproduce, {precision}, cold cache", wall, timing)
        reproduce_once(root, value)  # the cache filled, the files in the page cache
        runs = [reproduce_once(root, value) for _ in range(args.repeat)]
        wall, timing = min(runs, key=lambda r: r[0])
        show(f"reproduce, {precision}, warm (best of {args.repeat})", wall, timing)
    return 0


if __name__ == "__main__":
    sys.exit(main())
