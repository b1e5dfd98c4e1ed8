"""`earl reproduce --out DIR`: the paper's batch protocol, resumable, with figure and statistics.

Runs every setting of the settings file, or the arms named by `--arms` (non-social ones `--runs` times,
social ones `--social-runs` times; `--pairs N` for N of each) with the scripted observer standing in for
the human, on the CPU engine (`--engine cpu`, the default on CPU: every run on its own, float64) or the
torch engine (`--engine torch`: lockstep batches, float32; the engine for `--device cuda`); `--precision`
picks the other precision of either. Then it writes
into DIR:
trials.csv (appended and fsynced as trials finish) and trials.parquet, figure2.png, summary.md and
summary.json. The runner's state is checkpointed atomically every few seconds and on SIGINT/SIGTERM;
rerunning the same command continues where it stopped. A DIR made with other arguments is refused.

Run k of every setting uses the same seed (common random numbers): social and non-social runs see the
same initial weights and action draws, so until a critical window opens they are the same run.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import math
import os
import shlex
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec
import numpy as np
import pyarrow as pa
import pyarrow.csv as pa_csv
import pyarrow.parquet as pq
from tqdm import tqdm

from rig import checkpoint as checkpoints
from rig.agent.core import run_seed
from rig.agent.cpu_engine import PRECISIONS, CpuRunner, default_threads
from rig.agent.specs import RunSpec
from rig.agent.variants import VARIANTS, Variant, get_variant
from rig.checkpoint import CheckpointError
from rig.checkpoint_validation import LOAD_ERRORS, check_reproduce_state
from rig.config import ConfigError
from rig.experiment.analysis import (
    BLOCK_RUNS,
    MAX_BLOCKS,
    analyse,
    analyse_blocks,
    block_of,
    block_run_ids,
    pooled_matrix,
    steps_matrix,
)
from rig.participants import ParticipantParams, Population, load_population
from rig.world.scripted_observer import ScriptedObserver
from rig.experiment.report import build_summary, write_summary
from rig.settings import DEFAULT_FILE, Setting, load_settings
from rig.files import atomic_write
from rig.messages import TrialRecord
from rig.world.maze import Maze, MazeError, load_maze
from rig.logs import setup_logging

if TYPE_CHECKING:  # torch, scipy and matplotlib load only where used: the CPU engine needs none of them
    from rig.agent.runner import BatchRunner

log = logging.getLogger("earl.reproduce")

# --quick: the first 50 trials of the full 200-trial protocol (same schedules, same cap) for fewer runs,
# all in one batch: about two and a half minutes on the 2-core development machine (all three critical
# windows end by trial 45). Shorter runs (--trials 60) would
# compress the learning schedules and a smaller cap would starve learning: neither shows figure 2's shape.
QUICK = {"runs": 16, "social_runs": 8, "trials": 200, "cap": 5000, "stop_after_trial": 50}
FULL = {"runs": 200, "social_runs": 15, "trials": 200, "cap": 5000, "stop_after_trial": None}
DEFAULT_SLOTS = 200
ENGINE_PRECISION = {"cpu": "float64", "torch": "float32"}  # each engine's default --precision

COLUMNS = TrialRecord.__struct_fields__  # trials.csv: one TrialRecord a row
SCHEMA = pa.schema(
    [
        (f.name, {str: pa.string(), int: pa.int64(), bool: pa.bool_(), float: pa.float64()}[f.type])
        for f in msgspec.structs.fields(TrialRecord)
    ]
)
INTERRUPTED = 130  # exit status after SIGINT/SIGTERM with everything saved (the shell's 128 + SIGINT)
CHECKPOINT_KIND = "earl reproduce"
ADVANCE_SECONDS = 0.5  # target length of one `advance` call: how quickly a signal or the progress bar is served


class ReproduceError(RuntimeError):
    """A run that cannot start or continue, with what to do about it."""


@dataclass(frozen=True)
class Protocol:
    """Everything that determines the rows: a DIR is only ever continued with an equal Protocol."""

    runs: int
    social_runs: int
    trials: int  # the length of each run's schedules (beta, learning rate)
    cap: int
    seed: int
    variant: str
    device: str
    slots: int
    stop_after_trial: int | None  # record only trials 1..N of each run (None: all of them)
    maze: str  # as given (name or path), for the reader
    maze_layout: tuple[str, ...]  # the maze itself: two files with one layout are the same maze
    settings_file: str
    settings: tuple[str, ...]  # each arm's Setting.as_dict() as canonical JSON
    engine: str = "cpu"  # "cpu" (float64, rig.agent.cpu_engine) or "torch" (float32 lockstep batches)
    variant_switches: dict = dataclasses.field(default_factory=dict)  # what `variant` names (Variant.switches)
    population: str | None = None  # --population: {"name", "parameters"} as canonical JSON; None: the observer
    blocks: int = 1  # --blocks: disjoint seed blocks of runs each (rig.experiment.analysis.BLOCK_RUNS)
    precision: str = "float64"  # --precision: the engine's weights and arithmetic (ENGINE_PRECISION: its default)

    # Flag that sets each field, for the refusal message.
    FLAGS = {
        "runs": "--runs",
        "social_runs": "--social-runs",
        "trials": "--trials",
        "cap": "--cap",
        "seed": "--seed",
        "variant": "--variant",
        "device": "--device",
        "slots": "--slots",
        "stop_after_trial": "--stop-after-trial",
        "engine": "--engine",
        "maze_layout": "--maze",
        "settings": "--settings / --arms",
        "variant_switches": "--variant",
        "population": "--population",
        "blocks": "--blocks",
        "precision": "--precision",
    }

    @property
    def recorded_trials(self) -> int:
        return self.trials if self.stop_after_trial is None else min(self.stop_after_trial, self.trials)

    def to_json(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def differences(self, stored: dict) -> list[str]:
        """Human-readable differences from a manifest's protocol: the fields that change the rows, and
        --slots, which changes nothing in them but fixes the layout of the checkpoint."""
        mine = self.to_json()
        # Directories from before --engine were made by the torch engine; those from before the switches
        # were written know only the variant's name; a switch added since ran at its default (which leaves
        # every variant as it was).
        switches = {**Variant().switches(), **stored.get("variant_switches", mine["variant_switches"])}
        stored = {"engine": "torch", "blocks": 1, **stored, "variant_switches": switches}
        stored.setdefault("precision", ENGINE_PRECISION.get(stored["engine"]))  # made before --precision
        out = []
        for field, flag in self.FLAGS.items():
            if stored.get(field) != mine[field]:
                if field == "maze_layout":
                    out.append(
                        f"--maze: DIR has maze {stored.get('maze')!r}, this command {self.maze!r} (a different layout)"
                    )
                elif field == "variant_switches":
                    if stored.get("variant") != mine["variant"]:
                        continue  # said by --variant already
                    changed = sorted(
                        k for k in {**stored[field], **mine[field]} if stored[field].get(k) != mine[field].get(k)
                    )
                    out.append(
                        f"--variant: DIR's variant {stored.get('variant')!r} had other switches than "
                        f"{self.variant!r} has now ({', '.join(changed)})"
                    )
                elif field == "population":
                    out.append(
                        f"--population: DIR was made with {_watcher(stored.get(field))}, this command "
                        f"with {_watcher(mine[field])}"
                    )
                elif field == "settings":
                    out.append(
                        f"--settings / --arms: DIR was made with other arms or settings (from "
                        f"{stored.get('settings_file')!r}) than this command's (from {self.settings_file!r})"
                    )
                else:
                    out.append(f"{flag}: DIR has {stored.get(field)!r}, this command {mine[field]!r}")
        return out


def _watcher(population: str | None) -> str:
    """Who watched the runs of a protocol's `population` field, for messages."""
    if population is None:
        return "the scripted observer"
    return f"population {json.loads(population)['name']!r} (its parameters as stored)"


def population_json(name: str) -> str:
    """A population (shipped name or file) as the Protocol's `population` field: its name and parameters."""
    loaded = load_population(name)
    return json.dumps({"name": loaded.name, "parameters": json.loads(loaded.canonical())}, sort_keys=True)


def population_of(protocol: Protocol) -> Population | None:
    """The protocol's population of virtual participants (None: the scripted observer alone)."""
    if protocol.population is None:
        return None
    stored = json.loads(protocol.population)
    return Population(stored["name"], "", {k: tuple(v) for k, v in stored["parameters"].items()})


def protocol_participants(protocol: Protocol, specs: list[RunSpec]) -> list[ParticipantParams] | None:
    """Run k of every arm is watched by participant k of the population (drawn with --seed), as run k of
    every arm has seed k: the pairs share their participant, the non-social run has nobody to watch it."""
    population = population_of(protocol)
    if population is None:
        return None
    return [population.participant(spec.run, protocol.seed) for spec in specs]


def protocol_specs(protocol: Protocol, settings: dict[str, Setting]) -> list[RunSpec]:
    specs = []
    for setting in settings.values():
        runs = protocol.social_runs if setting.social else protocol.runs
        specs += [RunSpec(setting, run, run_seed(protocol.seed, run)) for run in block_run_ids(protocol.blocks, runs)]
    return specs


def baseline_name(settings: dict[str, Setting], settings_file: str) -> str:
    for name, setting in settings.items():
        if not setting.social:
            return name
    raise ConfigError(
        f"settings file {settings_file}: no non-social setting (one without a window) "
        "to compare the social settings with"
    )


class Reproduction:
    """One output directory: prepares or resumes it, runs the protocol, writes the results."""

    def __init__(
        self,
        out: Path,
        protocol: Protocol,
        maze: Maze,
        settings: dict[str, Setting],
        *,
        checkpoint_seconds: float = 5.0,
        progress: bool = True,
        command: str = "",
        on_rows=None,
        threads: int | None = None,
    ) -> None:
        self.out = Path(out)
        self.protocol, self.maze, self.settings = protocol, maze, settings
        self.baseline = baseline_name(settings, protocol.settings_file)
        self.checkpoint_seconds = checkpoint_seconds
        self.progress = progress
        self.command = command
        self.on_rows = on_rows  # called with the number of rows written so far (tests inject failures here)
        self.threads = threads  # the CPU engine's threads (None: every core); torch's are set by main()
        self.csv_path = self.out / "trials.csv"
        self.checkpoint_path = self.out / "checkpoint.pt"
        self.manifest_path = self.out / "manifest.json"
        self._stop_signal: int | None = None

    # --- directory ----------------------------------------------------------------------------------

    def prepare(self, runner: BatchRunner | CpuRunner | None = None) -> dict:
        """Create DIR or check that it holds this protocol; returns the checkpoint to resume from, or {}.
        Given the `runner` it goes into, a checkpoint that does not fit it is skipped like a torn one."""
        manifest = {"schema": 1, "tool": "earl reproduce", "protocol": self.protocol.to_json()}
        if self.manifest_path.exists():
            stored = json.loads(self.manifest_path.read_text())
            differences = self.protocol.differences(stored.get("protocol", {}))
            if differences:
                raise ReproduceError(
                    f"{self.out} was made with different arguments, so it cannot be continued:\n  "
                    + "\n  ".join(differences)
                    + "\nrerun with the arguments it was made with, or choose another --out"
                )
        else:
            if self.out.exists() and any(self.out.iterdir()):
                raise ReproduceError(
                    f"{self.out} exists, is not empty and has no manifest.json: it was not made "
                    "by earl reproduce; choose a new or empty --out"
                )
            self.out.mkdir(parents=True, exist_ok=True)
            atomic_write(self.manifest_path, (json.dumps(manifest, indent=2) + "\n").encode())
        checkpoint: dict[str, Any] = {}
        try:
            size = self.csv_path.stat().st_size if self.csv_path.exists() else 0
            fits = None if runner is None else (lambda state: check_reproduce_state(state, runner, size))
            found = checkpoints.load_latest(self.checkpoint_path, CHECKPOINT_KIND, check=fits)
        except CheckpointError as e:
            raise ReproduceError(
                f"{e}; without it the runs in flight cannot be continued: start a new --out (or "
                "delete checkpoint*.pt and trials.csv to start this one over)"
            ) from e
        if found is not None:
            checkpoint, skipped = found
            if skipped is not None:  # the rows past the older checkpoint are cut and computed again
                log.warning("continuing from the previous checkpoint: %s", skipped)
                checkpoints.set_aside(self.checkpoint_path)  # so the next save keeps the good one as .prev
        self._align_rows(checkpoint.get("csv_bytes", 0))
        return checkpoint

    def _align_rows(self, committed: int) -> None:
        """Cut trials.csv back to the rows the checkpoint covers; later ones are recomputed identically."""
        header = (",".join(COLUMNS) + "\n").encode()
        if not self.csv_path.exists() or self.csv_path.stat().st_size == 0:
            if committed > len(header):
                raise ReproduceError(
                    f"{self.csv_path} is missing or empty but the checkpoint covers "
                    f"{committed} bytes of it; the directory is damaged, start a new --out"
                )
            atomic_write(self.csv_path, header)
            return
        size = self.csv_path.stat().st_size
        committed = max(committed, len(header))
        if size < committed:
            raise ReproduceError(
                f"{self.csv_path} has {size} bytes but the checkpoint covers {committed}: "
                "rows were lost; the directory is damaged, start a new --out"
            )
        if size > committed:
            with open(self.csv_path, "r+b") as f:
                f.truncate(committed)
                f.flush()
                os.fsync(f.fileno())

    # --- running ------------------------------------------------------------------------------------

    def run(self) -> int:
        """Run (or finish) the protocol; 0 when complete, INTERRUPTED when stopped by a signal."""
        self.session_started = time.monotonic()
        runner = self.make_runner()
        checkpoint = self.prepare(runner)
        if checkpoint:
            try:
                runner.load_state_dict(checkpoint["runner"])
            except LOAD_ERRORS as e:  # e.g. a variant whose switches changed since
                raise ReproduceError(f"{self.checkpoint_path} does not fit this command: {e}; start a new --out") from e
        self.compute_seconds = float(checkpoint.get("compute_seconds", 0.0))
        self.sessions = int(checkpoint.get("sessions", 0)) + (0 if checkpoint.get("finished") else 1)
        rows_done = self._rows_written()
        self.runs_at_horizon = self._rows_at_horizon()
        total = runner.runs_total * self.protocol.recorded_trials
        # The handlers stay until the outputs are written: a signal that arrives once the last rows are in
        # lets the summary finish (exit 0) instead of interrupting it half-written.
        previous = {sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            if not self._done(runner):
                log.info(
                    "%s %s: %d of %d trials done", "resuming" if checkpoint else "starting", self.out, rows_done, total
                )
                status = self._loop(runner, rows_done, total)
                if status != 0:
                    return status
            self.finish(runner)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return 0

    def make_runner(self) -> BatchRunner | CpuRunner:
        p = self.protocol
        specs, observer = protocol_specs(p, self.settings), ScriptedObserver(self.maze)
        if p.engine == "cpu":
            return CpuRunner(
                self.maze,
                specs,
                trials=p.trials,
                cap=p.cap,
                variant=p.variant,
                observer=observer,
                threads=self.threads,
                stop_after_trial=p.recorded_trials,
                participants=protocol_participants(p, specs),
                precision=p.precision,
            )
        import torch

        from rig.agent.runner import BatchRunner

        return BatchRunner(
            self.maze,
            specs,
            slots=p.slots,
            trials=p.trials,
            cap=p.cap,
            variant=p.variant,
            device=p.device,
            observer=observer,
            horizon=p.recorded_trials,
            dtype=getattr(torch, p.precision),
        )

    def _loop(self, runner: BatchRunner | CpuRunner, rows_done: int, total: int) -> int:
        bar = tqdm(
            total=total,
            initial=rows_done,
            unit="trial",
            desc="reproduce",
            disable=not self.progress,
            file=sys.stderr,
            dynamic_ncols=True,
        )
        mark = time.monotonic()
        last_checkpoint = -math.inf  # the first call is checkpointed at once, however quick it was
        max_steps = 50
        try:
            with open(self.csv_path, "a", newline="") as f:
                while not self._done(runner) and self._stop_signal is None:
                    started = time.monotonic()
                    records = runner.advance(max_steps=max_steps)
                    elapsed = time.monotonic() - started
                    # Aim each call at ADVANCE_SECONDS so signals and the progress bar are served promptly;
                    # grow at most twofold a call, so a first fast call (a cache load) cannot overshoot.
                    grown = min(2 * max_steps, max_steps * ADVANCE_SECONDS / max(elapsed, 1e-3))
                    max_steps = int(np.clip(grown, 10, 20_000))
                    records = [r for r in records if r.trial <= self.protocol.recorded_trials]
                    if records:
                        rows_done += self._append(f, records)
                        self.runs_at_horizon += sum(r.trial == self.protocol.recorded_trials for r in records)
                        bar.update(len(records))
                        bar.set_postfix(runs=f"{runner.runs_done}/{runner.runs_total}", refresh=False)
                        if self.on_rows is not None:
                            self.on_rows(rows_done)
                    now = time.monotonic()
                    self.compute_seconds += now - mark  # stepping, writing rows and checkpoints alike
                    mark = now
                    due = now - last_checkpoint >= self.checkpoint_seconds
                    if due or self._done(runner) or self._stop_signal is not None:
                        self._checkpoint(runner, os.fstat(f.fileno()).st_size)
                        last_checkpoint = now
        finally:
            bar.close()
        if self._stop_signal is not None:
            name = signal.Signals(self._stop_signal).name
            print(
                f"earl reproduce: stopped by {name} after {rows_done} of {total} trials; everything is saved. "
                f"Rerun the same command to continue.",
                file=sys.stderr,
            )
            return INTERRUPTED
        return 0

    def _threads_used(self) -> int:
        if self.protocol.engine == "cpu":
            return self.threads if self.threads is not None else default_threads()
        import torch

        return torch.get_num_threads()

    @staticmethod
    def _append(f, records: list[TrialRecord]) -> int:
        """Append rows and make them durable before any checkpoint can claim them."""
        csv.writer(f, lineterminator="\n").writerows(_row(r) for r in records)
        f.flush()
        os.fsync(f.fileno())
        return len(records)

    def _done(self, runner: BatchRunner | CpuRunner) -> bool:
        return runner.finished or self.runs_at_horizon == runner.runs_total

    def _on_signal(self, signum, frame) -> None:
        if self._stop_signal is not None:  # a second Ctrl-C: stop now; the last checkpoint still holds
            raise KeyboardInterrupt
        self._stop_signal = signum

    def _checkpoint(self, runner: BatchRunner | CpuRunner, csv_bytes: int) -> None:
        state = {
            "runner": runner.state_dict(),
            "csv_bytes": csv_bytes,
            "compute_seconds": self.compute_seconds,
            "sessions": self.sessions,
            "finished": self._done(runner),
            "protocol": self.protocol.to_json(),
        }
        checkpoints.save(self.checkpoint_path, CHECKPOINT_KIND, state)

    def _rows_written(self) -> int:
        with open(self.csv_path, "rb") as f:
            return max(sum(1 for _ in f) - 1, 0)

    def _rows_at_horizon(self) -> int:
        """Runs whose last recorded trial is already in trials.csv."""
        with open(self.csv_path, newline="") as f:
            return sum(int(row["trial"]) == self.protocol.recorded_trials for row in csv.DictReader(f))

    # --- outputs ------------------------------------------------------------------------------------

    def read_rows(self) -> pa.Table:
        return pa_csv.read_csv(self.csv_path, convert_options=pa_csv.ConvertOptions(column_types=SCHEMA))

    def finish(self, runner: BatchRunner | CpuRunner) -> None:
        table = self.read_rows()
        pq.write_table(table, self.out / "trials.parquet.tmp")
        os.replace(self.out / "trials.parquet.tmp", self.out / "trials.parquet")
        p = self.protocol
        columns = {name: table.column(name).to_pylist() for name in ("setting", "run", "trial", "steps", "capped")}
        matrices, analyses, blocks = analyse_rows(columns, self.settings, self.baseline, p)
        steps = int(np.sum(columns["steps"]))
        meta = {
            "variant": p.variant,
            "variant_switches": p.variant_switches,
            "seed": p.seed,
            "runs": p.runs,
            "social_runs": p.social_runs,
            "trials": p.trials,
            "recorded_trials": p.recorded_trials,
            "cap": p.cap,
            "slots": p.slots,
            "maze": p.maze,
            "settings_file": p.settings_file,
            "device": p.device,
            "engine": p.engine,
            "precision": p.precision,
            "baseline": self.baseline,
            "command": self.command,
            "population": json.loads(p.population)["name"] if p.population else None,
            **({"blocks": block_summaries(blocks, p)} if p.blocks > 1 else {}),
            "timing": {
                "compute_seconds": self.compute_seconds,
                "sessions": self.sessions,
                "agent_steps": steps,
                "steps_per_second": steps / self.compute_seconds if self.compute_seconds else 0.0,
                "session_wall_seconds": time.monotonic() - self.session_started,
                "threads": self._threads_used(),
            },
        }
        capped = {}
        for name in self.settings:
            chosen = [c for s, c in zip(columns["setting"], columns["capped"]) if s == name]
            capped[name] = {"capped": int(sum(chosen)), "trials": len(chosen)}
        write_summary(self.out, build_summary(analyses, meta, capped, self._social_models(runner)))
        trials = (
            f"{p.trials} trials" if p.recorded_trials == p.trials else f"trials 1-{p.recorded_trials} of {p.trials}"
        )
        runs = f"{p.runs} non-social / {p.social_runs} social runs" + (
            f" in each of {p.blocks} seed blocks" if p.blocks > 1 else ""
        )
        title = f"variant {p.variant}, seed {p.seed}, {runs}, {trials}, cap {p.cap}, maze {p.maze}; " + (
            f"virtual participants: {json.loads(p.population)['name']} (not human data)"
            if p.population
            else "observer: scripted (not human data)"
        )
        from rig.experiment.figure import plot_figure2

        plot_figure2(self.out / "figure2.png", matrices, self.settings, self.baseline, title)
        log.info(
            "wrote %s (%d trials, %.1f s of compute, %.0f steps/s)",
            self.out,
            table.num_rows,
            self.compute_seconds,
            meta["timing"]["steps_per_second"],
        )

    def _social_models(self, runner: BatchRunner | CpuRunner) -> dict:
        """R_social's quality per arm that learns one (`rig.experiment.social_model`)."""
        weights = runner.social_models()
        centre = get_variant(self.protocol.variant).centre_inputs
        out = {}
        for name, setting in self.settings.items():
            runs = [
                {k: np.asarray(v) for k, v in w.items()}
                for i, w in sorted(weights.items())
                if runner.specs[i].setting.name == name
            ]
            if runs:
                from rig.experiment import social_model  # torch: only for arms that learned a model

                out[name] = social_model.quality(self.maze, runs, setting.magnitude, centre)
        return out


def analyse_rows(columns: dict[str, list], settings: dict[str, Setting], baseline: str, p: Protocol):
    """(matrices for the figure, pooled analyses, each block's analyses) of a protocol's rows. One block:
    today's matrices and `analyse`, unchanged. More: every arm's matrix over the same run ids (pairs stay
    aligned by id), analysed pooled and block by block (`analyse_blocks`)."""
    n = p.recorded_trials
    if p.blocks == 1:
        matrices = {
            name: steps_matrix(columns["setting"], columns["run"], columns["trial"], columns["steps"], name, n)
            for name in settings
        }
        return matrices, analyse(matrices, settings, baseline, n), []
    ids = block_run_ids(p.blocks, max(p.runs, p.social_runs))
    pooled = {
        name: pooled_matrix(columns["setting"], columns["run"], columns["trial"], columns["steps"], name, n, ids)
        for name in settings
    }
    blocks = np.array([block_of(r) for r in columns["run"]])
    per_block = []
    for b in range(p.blocks):
        keep = np.flatnonzero(blocks == b)
        picked = {k: [columns[k][i] for i in keep] for k in ("setting", "run", "trial", "steps")}
        per_block.append(
            {
                name: steps_matrix(picked["setting"], picked["run"], picked["trial"], picked["steps"], name, n)
                for name in settings
            }
        )
    arms, block_arms = analyse_blocks(pooled, per_block, settings, baseline, n)
    return pooled, arms, block_arms


def block_summaries(block_arms: list, p: Protocol) -> list[dict]:
    """Per block: its run ids and, per arm and window, what that block alone shows (summary.json "blocks")."""
    out = []
    for b, arms in enumerate(block_arms):
        out.append(
            {
                "block": b + 1,
                "runs": [b * BLOCK_RUNS, b * BLOCK_RUNS + max(p.runs, p.social_runs) - 1],
                "arms": {
                    a.setting.name: {w: (c.as_dict() if c is not None else None) for w, c in a.windows.items()}
                    for a in arms
                },
            }
        )
    return out


def _row(record: TrialRecord) -> list:
    return [
        record.setting,
        record.run,
        record.trial,
        record.steps,
        "true" if record.capped else "false",
        repr(float(record.env_reward)),
        repr(float(record.social_reward)),
        record.social_events,
    ]


# --- command line -------------------------------------------------------------------------------------


def _count(minimum: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {value}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    quick = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in QUICK.items())
    parser = argparse.ArgumentParser(
        prog="earl reproduce",
        description="Run the paper's protocol with the scripted observer and write trials, figure 2 and "
        "statistics into --out. Interrupt it at any time; rerun the same command to continue.",
    )
    parser.add_argument(
        "--out", required=True, type=Path, metavar="DIR", help="output directory (created; reused to resume)"
    )
    parser.add_argument(
        "--arms",
        metavar="A,B,...",
        help="the settings to run, by name (default: every setting in the settings file); the "
        "non-social baseline is added when missing",
    )
    parser.add_argument(
        "--pairs",
        metavar="N",
        type=_count(2),
        help="N runs of every arm (the same as --runs N --social-runs N): N seed-paired comparisons",
    )
    parser.add_argument(
        "--runs", metavar="N", type=_count(1), help=f"runs of each non-social setting (default {FULL['runs']})"
    )
    parser.add_argument(
        "--social-runs",
        metavar="N",
        type=_count(0),
        help=f"runs of each social setting; 0 runs only non-social (default {FULL['social_runs']})",
    )
    parser.add_argument("--trials", metavar="N", type=_count(1), help=f"trials per run (default {FULL['trials']})")
    parser.add_argument("--cap", metavar="N", type=_count(1), help=f"step cap per trial (default {FULL['cap']})")
    parser.add_argument(
        "--seed", metavar="N", type=_count(0), default=0, help="base seed; run k gets its own (default 0)"
    )
    parser.add_argument(
        "--blocks",
        metavar="B",
        type=_count(1),
        default=1,
        help=f"disjoint seed blocks, each with the runs above (block b: run ids b*{BLOCK_RUNS} + k, "
        f"at most {MAX_BLOCKS}); a verdict holds only when the pooled test holds and every "
        "block points the same way (default 1: the protocol as it always was)",
    )
    parser.add_argument("--variant", default="default", metavar="NAME", help=f"learner variant: {', '.join(VARIANTS)}")
    parser.add_argument(
        "--engine",
        choices=("cpu", "torch"),
        default=None,
        help="cpu: each run on its own in a numba kernel, float64, runs spread over the cores "
        "(default on CPU); torch: runs in float32 lockstep batches (default, and the only "
        "choice, with --device cuda)",
    )
    parser.add_argument(
        "--precision",
        default=None,
        metavar="P",
        help="the engine's weights and arithmetic: float64 or float32 (default: the engine's, "
        "float64 on the cpu engine, exact to the reference learner; float32 on torch). "
        "float32 on the cpu engine is faster and equals the reference statistically, not "
        "bit for bit (docs/experiments.md, Precision)",
    )
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="torch device (default cpu)")
    parser.add_argument(
        "--maze", default="reference", metavar="NAME|FILE", help="maze name or file (default reference)"
    )
    parser.add_argument(
        "--settings", default=None, metavar="FILE", help="settings file (default: the shipped settings.toml)"
    )
    parser.add_argument(
        "--stop-after-trial",
        metavar="N",
        type=_count(1),
        help="record only each run's trials 1..N, with the schedules of the full --trials "
        "(every run then shares one batch)",
    )
    parser.add_argument(
        "--slots",
        metavar="N",
        type=_count(1),
        help=f"runs in lockstep per batch (default {DEFAULT_SLOTS}, or every run with --stop-after-trial)",
    )
    parser.add_argument(
        "--checkpoint-seconds",
        type=float,
        metavar="S",
        default=5.0,
        help="seconds between checkpoints (default 5; also on SIGINT/SIGTERM)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"the first 50 trials of the protocol for fewer runs, 31 s to 3 minutes on 2 CPU "
        f"cores by load (docs/experiments.md; {quick}); explicit flags still win",
    )
    parser.add_argument(
        "--threads",
        metavar="N",
        type=_count(1),
        default=None,
        help="CPU threads: the cpu engine's (default: every core) or torch's (default 1: the "
        "lockstep ops are small, and on a busy 2-core machine more torch threads made "
        "each step slower; see docs/experiments.md)",
    )
    parser.add_argument(
        "--population",
        metavar="NAME|FILE",
        default=None,
        help="virtual participants between the scripted observer and the learner: a shipped "
        "population (ideal, typical, tired, inattentive) or a population file; run k of "
        "every arm is watched by participant k (default: the observer itself, which is what "
        "`ideal` reproduces; CPU engine only)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def protocol_from_args(args: argparse.Namespace) -> tuple[Protocol, Maze, dict[str, Setting]]:
    sizes = QUICK if args.quick else FULL
    if args.pairs is not None:
        if args.runs is not None or args.social_runs is not None:
            raise ConfigError("--pairs N sets --runs and --social-runs to N: give either --pairs or those two")
        args.runs = args.social_runs = args.pairs
    values: dict[str, Any] = {
        key: getattr(args, key) if getattr(args, key) is not None else default for key, default in sizes.items()
    }
    variant = get_variant(args.variant)
    engine = args.engine or ("torch" if args.device == "cuda" else "cpu")
    precision = args.precision if args.precision is not None else ENGINE_PRECISION[engine]
    if precision not in PRECISIONS:
        raise ConfigError(f"--precision: {precision!r} is not a precision; allowed: {', '.join(PRECISIONS)}")
    if engine == "cpu" and args.device == "cuda":
        raise ConfigError("--engine cpu runs on the CPU; with --device cuda use --engine torch")
    if args.device == "cuda" and not __import__("torch").cuda.is_available():
        raise ConfigError(
            "--device cuda: no CUDA device is available here (torch.cuda.is_available() is False); use --device cpu"
        )
    if not args.checkpoint_seconds > 0:
        raise ConfigError(f"--checkpoint-seconds must be > 0, got {args.checkpoint_seconds}")
    maze = load_maze(args.maze)
    settings_file = str(args.settings) if args.settings is not None else str(DEFAULT_FILE)
    settings = load_settings(settings_file)
    baseline = baseline_name(settings, settings_file)
    if args.arms is not None:
        names = [name.strip() for name in args.arms.split(",") if name.strip()]
        unknown = [name for name in names if name not in settings]
        if unknown or not names:
            raise ConfigError(
                f"--arms: unknown arm(s) {', '.join(unknown) or '(none given)'}; allowed: {', '.join(settings)}"
            )
        if not any(not settings[name].social for name in names):
            names.insert(0, baseline)
        settings = {name: settings[name] for name in dict.fromkeys(names)}
    table = tuple(json.dumps(s.as_dict(), sort_keys=True) for s in settings.values())
    credit = [name for name, s in settings.items() if s.feedback == "credit"]
    if credit and engine == "torch":
        raise ConfigError(
            f'--arms: {", ".join(credit)} use feedback "credit", which runs on the CPU engine '
            "only; use --engine cpu (the default on CPU)"
        )
    population = None
    if args.population is not None:
        if engine == "torch":
            raise ConfigError("--population: virtual participants run inside the CPU engine only; use --engine cpu")
        population = population_json(args.population)
    if args.blocks > MAX_BLOCKS:
        raise ConfigError(
            f"--blocks: at most {MAX_BLOCKS} seed blocks (their seeds must stay clear of the next "
            f"--seed's), got {args.blocks}"
        )
    if args.blocks > 1 and max(values["runs"], values["social_runs"]) > BLOCK_RUNS:
        raise ConfigError(
            f"--blocks {args.blocks}: a block holds at most {BLOCK_RUNS} runs of each arm, got "
            f"{max(values['runs'], values['social_runs'])}; use more blocks instead"
        )
    runs_total = args.blocks * sum(values["social_runs"] if s.social else values["runs"] for s in settings.values())
    stop = values["stop_after_trial"]
    if stop is not None and stop >= values["trials"]:
        stop = None  # every trial is recorded anyway
    slots = args.slots if args.slots is not None else (runs_total if stop is not None else DEFAULT_SLOTS)
    if engine == "torch" and stop is not None and slots < runs_total:
        raise ConfigError(
            f"--stop-after-trial {stop}: every run must share one batch (runs only start when "
            f"others finish all {values['trials']} trials), so --slots must be >= {runs_total}, "
            f"got {slots}"
        )
    protocol = Protocol(
        values["runs"],
        values["social_runs"],
        values["trials"],
        values["cap"],
        args.seed,
        variant.name,
        args.device,
        slots,
        stop,
        str(args.maze),
        tuple(maze.render()),
        "shipped settings.toml" if args.settings is None else settings_file,
        table,
        engine,
        variant.switches(),
        population,
        args.blocks,
        precision,
    )
    return protocol, maze, settings


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging()
    try:
        protocol, maze, settings = protocol_from_args(args)
        reproduction = Reproduction(
            args.out,
            protocol,
            maze,
            settings,
            checkpoint_seconds=args.checkpoint_seconds,
            progress=not args.no_progress,
            command=shlex.join(["earl", "reproduce", *argv]),
            threads=args.threads,
        )
        if protocol.engine != "torch":  # the CPU engine runs without torch (a fast start)
            return reproduction.run()
        import torch

        threads = torch.get_num_threads()
        torch.set_num_threads(args.threads if args.threads is not None else 1)
        try:
            return reproduction.run()
        finally:
            torch.set_num_threads(threads)  # main() may run inside a larger program (tests, notebooks)
    except (ConfigError, MazeError, ReproduceError) as e:
        print(f"earl reproduce: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a second Ctrl-C: stopped at once, without a final checkpoint
        print(
            "earl reproduce: stopped at once; rerunning the same command continues from the last checkpoint",
            file=sys.stderr,
        )
        return INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
