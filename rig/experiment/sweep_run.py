"""Running a sweep's chunks on Ray: one core task per chunk, results into a Parquet dataset, resumable.

DIR/rows/cell=<partition>/<chunk>.parquet holds a chunk's trial rows (the columns of `earl reproduce`'s
trials.parquet plus the chunk's grid coordinates); DIR/chunks/<chunk>.json, written after its rows are
durable, marks the chunk finished. A rerun skips every chunk with a manifest whose file is intact, so an
interrupted sweep (Ctrl-C, a lost node) loses at most the chunks in flight.

The task body imports the CPU engine itself (after setting the kernel's thread count) so that this module
stays light for the driver and the worker's numba starts with the threads its task was given.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import socket
import sys
import time
from pathlib import Path

from rig.experiment.sweep_config import Chunk, Sweep

ADVANCE_STEPS = 20_000  # steps of every run per kernel call inside a task (nothing needs serving there)
INFLIGHT_PER_CPU = 2  # tasks submitted ahead per cluster CPU: enough to keep cores busy, little to cancel


def sweep_protocol(sweep: Sweep, settings: list, variant: str, population: str):
    """The `earl reproduce` Protocol of these settings (Setting objects) under the sweep's sizes and seeds."""
    from rig.experiment.reproduce import Protocol
    from rig.agent.variants import get_variant
    from rig.world.maze import load_maze

    v = get_variant(variant)
    table = tuple(json.dumps(s.as_dict(), sort_keys=True) for s in settings)
    return Protocol(
        sweep.runs,
        sweep.social_runs,
        sweep.trials,
        sweep.cap,
        sweep.seed,
        v.name,
        "cpu",
        1,
        sweep.stop_after_trial,
        sweep.maze,
        tuple(load_maze(sweep.maze).render()),
        sweep.settings_file or "shipped settings.toml",
        table,
        "cpu",
        v.switches(),
        dict(sweep.population_params).get(population),
        sweep.blocks,
    )


def run_chunk(sweep: Sweep, chunk: Chunk, threads: int = 1) -> dict:
    """Compute one chunk on the CPU engine: its rows as columns, and where and how long it ran."""
    if "numba" not in sys.modules:  # a fresh worker: numba reads it once, at import (and again at every
        # compile, refusing a value that differs from its launched pool: so never once numba is in use here;
        # CpuRunner(threads=) limits the runs' threads either way)
        os.environ["NUMBA_NUM_THREADS"] = str(threads)
    from rig.agent.cpu_engine import CpuRunner
    from rig.experiment.analysis import BLOCK_RUNS
    from rig.experiment.reproduce import protocol_participants, protocol_specs
    from rig.settings import Setting
    from rig.world.maze import load_maze
    from rig.world.scripted_observer import ScriptedObserver

    started = time.monotonic()
    setting = Setting.from_dict(chunk.setting)
    protocol = sweep_protocol(sweep, [setting], chunk.variant, chunk.population)
    wanted = set(chunk.run_ids(BLOCK_RUNS))
    specs = [s for s in protocol_specs(protocol, {setting.name: setting}) if s.run in wanted]
    maze = load_maze(sweep.maze)
    runner = CpuRunner(
        maze,
        specs,
        trials=protocol.trials,
        cap=protocol.cap,
        variant=protocol.variant,
        observer=ScriptedObserver(maze),
        threads=threads,
        stop_after_trial=protocol.recorded_trials,
        participants=protocol_participants(protocol, specs),
    )
    records = []
    while not runner.finished:
        records += [r for r in runner.advance(ADVANCE_STEPS) if r.trial <= protocol.recorded_trials]
    records.sort(key=lambda r: (r.run, r.trial))
    columns = {
        name: [getattr(r, name) for r in records]
        for name in ("setting", "run", "trial", "steps", "capped", "env_reward", "social_reward", "social_events")
    }
    return {
        "columns": columns,
        "seconds": time.monotonic() - started,
        "node": socket.gethostname(),
        "node_id": _ray_node_id(),
        "pid": os.getpid(),
        "steps": int(sum(columns["steps"])),
    }


def _ray_node_id() -> str | None:
    """The Ray node this runs on (None outside Ray): nodes of one machine share a host name."""
    import ray

    return ray.get_runtime_context().get_node_id() if ray.is_initialized() else None


# --- the dataset on disk -------------------------------------------------------------------------------


def chunk_file(out: Path, chunk: Chunk) -> Path:
    return out / "rows" / f"cell={chunk.partition}" / f"{chunk.id}.parquet"


def manifest_file(out: Path, chunk: Chunk) -> Path:
    return out / "chunks" / f"{chunk.id}.json"


def finished(out: Path, chunk: Chunk) -> bool:
    """A manifest whose rows file has the size and hash it records (a torn write is computed again)."""
    try:
        manifest = json.loads(manifest_file(out, chunk).read_text())
        data = chunk_file(out, chunk).read_bytes()
    except (OSError, ValueError):
        return False
    return (
        manifest.get("chunk") == chunk_key(chunk)
        and manifest.get("bytes") == len(data)
        and manifest.get("sha256") == hashlib.sha256(data).hexdigest()
    )


def chunk_key(chunk: Chunk) -> dict:
    """Everything a chunk's rows depend on besides the sweep's fixed protocol."""
    return dataclasses.asdict(chunk)


def write_chunk(out: Path, sweep: Sweep, chunk: Chunk, result: dict) -> None:
    """The rows (fsynced), then the manifest that marks them finished (atomically)."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from rig.experiment.reproduce import SCHEMA
    from rig.files import atomic_write

    n = len(result["columns"]["run"])
    table = pa.table({f.name: pa.array(result["columns"][f.name], f.type) for f in SCHEMA})
    table = table.append_column("block", pa.array([chunk.block] * n, pa.int64()))
    path = chunk_file(out, chunk)
    path.parent.mkdir(parents=True, exist_ok=True)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    data = sink.getvalue().to_pybytes()
    atomic_write(path, data)
    manifest = {
        "schema": 1,
        "tool": "earl sweep",
        "chunk": chunk_key(chunk),
        "rows": n,
        "bytes": len(data),
        "sha256": hashlib.sha256(data).hexdigest(),
        "seconds": result["seconds"],
        "node": result["node"],
        "node_id": result.get("node_id"),
        "pid": result["pid"],
        "steps": result["steps"],
        "sweep": sweep.fingerprint(),
    }
    manifest_file(out, chunk).parent.mkdir(parents=True, exist_ok=True)
    atomic_write(manifest_file(out, chunk), (json.dumps(manifest, indent=1) + "\n").encode())


# --- Ray ---------------------------------------------------------------------------------------------


def ray_env() -> None:
    """Before Ray is imported (it reads these then): no usage statistics, and a node or driver on this
    machine keeps 127.0.0.1 as its address instead of swapping it for the machine's outward one."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")


def start_ray(address: str | None, cpus: int | None, object_store_mb: int) -> bool:
    """Join the cluster at `address` or start a local one on loopback; True when this call started it."""
    ray_env()
    import ray

    if ray.is_initialized():
        return False
    if address is not None:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, logging_level="WARNING")
        return True
    ray.init(
        num_cpus=cpus or os.cpu_count(),
        object_store_memory=object_store_mb * 2**20,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        log_to_driver=False,
        logging_level="WARNING",
    )
    return True


def execute(out: Path, sweep: Sweep, chunks: list[Chunk], *, progress: bool = True, on_chunk=None) -> int:
    """Run every unfinished chunk on the Ray this process is connected to; the number of chunks run.
    KeyboardInterrupt cancels the tasks in flight (finished chunks are kept) and propagates."""
    import ray
    from tqdm import tqdm

    todo = [c for c in chunks if not finished(out, c)]
    cpus = max(int(ray.cluster_resources().get("CPU", 1)), 1)
    task = ray.remote(run_chunk).options(num_cpus=sweep.threads_per_task, max_retries=2)
    limit = max(INFLIGHT_PER_CPU * cpus // sweep.threads_per_task, 1)
    sweep_ref = ray.put(sweep)
    bar = tqdm(
        total=len(chunks),
        initial=len(chunks) - len(todo),
        unit="chunk",
        desc="sweep",
        disable=not progress,
        file=sys.stderr,
        dynamic_ncols=True,
    )
    inflight: dict = {}
    done = 0
    queue = list(reversed(todo))
    try:
        while queue or inflight:
            while queue and len(inflight) < limit:
                chunk = queue.pop()
                inflight[task.remote(sweep_ref, chunk, sweep.threads_per_task)] = chunk
            ready, _ = ray.wait(list(inflight), num_returns=1)
            for ref in ready:
                chunk = inflight.pop(ref)
                write_chunk(out, sweep, chunk, ray.get(ref))
                done += 1
                bar.update(1)
                if on_chunk is not None:
                    on_chunk(done)
    except BaseException:
        for ref in inflight:
            ray.cancel(ref)  # queued ones are dropped, running ones interrupted; the workers stay
        raise
    finally:
        bar.close()
    return done
