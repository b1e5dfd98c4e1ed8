"""`earl sweep SWEEP.toml`: a grid of `earl reproduce` experiments on Ray core tasks, resumable.

Local by default (a Ray of this machine's cores on loopback, started and stopped by the command), or
`--address HOST:PORT` to join a running cluster (docs/sweeps.md). Each chunk of runs is one task on the CPU
engine; its rows go into DIR/rows (Parquet, one partition per cell) with a manifest per chunk, so that
rerunning the same command after Ctrl-C or a lost node computes only the chunks not finished. Then every
cell gets `earl reproduce`'s paired summary, and DIR/summary.md and DIR/grid.png show the whole grid.
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
import time
from pathlib import Path

from rig.config import ConfigError
from rig.experiment.sweep_config import SweepError, load_sweep

INTERRUPTED = 130
OBJECT_STORE_MB = 256  # a local Ray's object store: chunks' rows are small, and /dev/shm is shared
log = logging.getLogger("earl.sweep")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="earl sweep",
        description="Run a grid of paired experiments (SWEEP.toml, docs/sweeps.md) on Ray; "
        "interrupt at any time and rerun the same command to continue.",
    )
    parser.add_argument("sweep", type=Path, metavar="SWEEP.toml", help="the grid and the protocol of every cell")
    parser.add_argument("--out", type=Path, metavar="DIR", help="output directory (default: the file's `out`)")
    parser.add_argument(
        "--address",
        metavar="HOST:PORT",
        help="join this Ray cluster (`ray start --head` printed it; every node needs this package "
        "installed) instead of starting a local one",
    )
    parser.add_argument("--cpus", type=int, metavar="N", help="a local Ray's CPUs (default: every core)")
    parser.add_argument(
        "--object-store-mb",
        type=int,
        default=OBJECT_STORE_MB,
        metavar="MB",
        help=f"a local Ray's object store (default {OBJECT_STORE_MB} MiB)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    return parser


def prepare(out: Path, sweep, command: str) -> None:
    """Create DIR, or check that it was made by a sweep with the same fixed protocol (the grid may grow)."""
    from rig.files import atomic_write

    manifest = out / "sweep.json"
    fixed = sweep.fixed()
    if manifest.exists():
        stored = json.loads(manifest.read_text()).get("fixed", {})
        changed = sorted(k for k in {**stored, **fixed} if stored.get(k) != fixed.get(k))
        if changed:
            raise SweepError(
                f"{out} was made by a sweep with other {', '.join(changed)}; only the [grid] may change "
                "between runs of one directory (cells are added or kept): restore those or choose "
                "another --out"
            )
        return
    if out.exists() and any(out.iterdir()):
        raise SweepError(
            f"{out} exists, is not empty and has no sweep.json: it was not made by earl sweep; "
            "choose a new or empty --out"
        )
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(
        manifest, json.dumps({"schema": 1, "tool": "earl sweep", "command": command, "fixed": fixed}, indent=1) + "\n"
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    try:
        sweep = load_sweep(args.sweep)
        out = args.out or (Path(sweep.out) if sweep.out else None)
        if out is None:
            raise SweepError(f'{args.sweep}: no output directory: give --out DIR or out = "DIR" in the file')
        if args.cpus is not None and args.cpus < 1:
            raise SweepError(f"--cpus must be >= 1, got {args.cpus}")
        prepare(out, sweep, shlex.join(["earl", "sweep", *argv]))
        return run(
            out,
            sweep,
            address=args.address,
            cpus=args.cpus,
            object_store_mb=args.object_store_mb,
            progress=not args.no_progress,
        )
    except ConfigError as e:
        print(f"earl sweep: {e}", file=sys.stderr)
        return 2


def run(
    out: Path,
    sweep,
    *,
    address: str | None = None,
    cpus: int | None = None,
    object_store_mb: int = OBJECT_STORE_MB,
    progress: bool = True,
    on_chunk=None,
) -> int:
    """Run the unfinished chunks (on the Ray already initialised, the cluster at `address`, or a local one),
    then write the report; 0 when complete, INTERRUPTED after Ctrl-C with the finished chunks kept."""
    import ray
    from rig.experiment import sweep_report, sweep_run

    chunks = sweep.chunks()
    started = time.monotonic()
    owned = sweep_run.start_ray(address, cpus, object_store_mb)
    try:
        total_cpus = int(ray.cluster_resources().get("CPU", 0))
        log.info(
            "%s: %d cells, %d chunks on %d CPU(s) (%s)",
            out,
            len(sweep.cells()),
            len(chunks),
            total_cpus,
            address or "local Ray",
        )
        ran = sweep_run.execute(out, sweep, chunks, progress=progress, on_chunk=on_chunk)
        wall = time.monotonic() - started
        timing = {"chunks": len(chunks), "ran": ran, "wall_seconds": wall, "cpus": total_cpus}
        sweep_report.write_report(out, sweep, progress=progress, timing=timing)
    except KeyboardInterrupt:
        left = sum(not sweep_run.finished(out, c) for c in chunks)
        print(
            f"earl sweep: interrupted; {len(chunks) - left} of {len(chunks)} chunks are saved. Rerun the same "
            "command to continue.",
            file=sys.stderr,
        )
        return INTERRUPTED
    finally:
        if owned:
            ray.shutdown()
    log.info(
        "wrote %s (%d chunks run in %.1f s, then %.1f s of analysis)", out, ran, wall, time.monotonic() - started - wall
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
