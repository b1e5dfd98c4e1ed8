"""SWEEP.toml for `earl sweep`: the protocol every cell shares, the grid, and the cells and chunks it makes.

    seed = 0                 # base seed, as `earl reproduce --seed`
    blocks = 3               # disjoint seed blocks in every cell (`earl reproduce --blocks`)
    pairs = 8                # runs of each arm and of the baseline per block (or `runs` and `social_runs`)
    trials = 200             # schedules' length; `stop_after_trial` records only trials 1..N
    cap = 5000
    maze = "reference"
    settings = "my.toml"     # default: the shipped settings.toml
    chunk_runs = 8           # runs per Ray task

    [grid]                   # every combination is a cell
    arms = ["a", "c-policy-bias"]
    magnitude = [0.5, 1.0]   # m: the arm's magnitude (default: the arm's own)
    bias_gain = [0.25, 0.5]  # k: acts only in arms with model_use = "bias"
    credit_window = [2, 4]   # acts only in arms with feedback = "credit"
    variants = ["default"]
    populations = ["observer", "typical"]   # "observer": the scripted observer alone

A channel parameter that does not act in an arm is not varied for it (one cell, the arm's own value, shown
as "-"). The baseline (the settings file's first non-social setting) runs once per variant, population and
block and is shared by every cell with that variant and population, exactly as `earl reproduce --arms ARM`
runs it beside ARM: a cell's rows are that command's rows (docs/sweeps.md).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from rig.config import ConfigError
from rig.settings import DEFAULT_FILE, Setting, load_settings

TOP_KEYS = {
    "seed": "an integer >= 0",
    "blocks": "an integer >= 1",
    "pairs": "an integer >= 2",
    "runs": "an integer >= 1",
    "social_runs": "an integer >= 1",
    "trials": "an integer >= 1",
    "cap": "an integer >= 1",
    "stop_after_trial": "an integer >= 1",
    "maze": "a maze name or file",
    "settings": "a settings file",
    "chunk_runs": "an integer >= 1",
    "threads_per_task": "an integer >= 1",
    "out": "an output directory",
    "grid": "a table ([grid])",
}
GRID_KEYS = {
    "arms": "a list of social setting names",
    "magnitude": "a list of numbers > 0 (m)",
    "bias_gain": "a list of numbers >= 0 (k)",
    "credit_window": "a list of integers 1..8",
    "variants": "a list of learner variant names",
    "populations": 'a list of population names or files, or "observer"',
}
DEFAULTS = {
    "seed": 0,
    "blocks": 3,
    "trials": 200,
    "cap": 5000,
    "stop_after_trial": None,
    "maze": "reference",
    "settings": None,
    "chunk_runs": 8,
    "threads_per_task": 1,
}
OBSERVER = "observer"
BASELINE = "baseline"  # the `arm` of the baseline's group


class SweepError(ConfigError):
    """A SWEEP.toml that cannot be run, naming the key and what is allowed."""


@dataclass(frozen=True)
class Cell:
    """One grid cell: an arm with its channel parameters, under one variant and population."""

    arm: str
    magnitude: float
    bias_gain: float | None  # None: k does not act in this arm
    credit_window: int | None  # None: does not act
    variant: str
    population: str

    @property
    def id(self) -> str:
        k = "-" if self.bias_gain is None else f"{self.bias_gain:g}"
        w = "-" if self.credit_window is None else str(self.credit_window)
        return f"{self.arm}~m{self.magnitude:g}~k{k}~w{w}~{self.variant}~{_short(self.population)}"

    @property
    def group(self) -> str:
        """The baseline group (`Group.id`) this cell is paired with."""
        return base_group(self.variant, self.population)


def base_group(variant: str, population: str) -> str:
    return f"{BASELINE}~{variant}~{_short(population)}"


def _short(population: str) -> str:
    """A population as a partition name: a shipped name as is, a file by its stem."""
    return Path(population).stem if population.endswith(".toml") else population


@dataclass(frozen=True)
class Chunk:
    """One Ray task: runs `start`..`stop - 1` (within the block) of one setting of a cell or baseline."""

    partition: str  # a Cell.id or a baseline group
    setting: dict  # Setting.as_dict()
    variant: str
    population: str
    block: int  # from 0
    start: int
    stop: int
    participants: str | None = None  # the population's parameters (Protocol.population): a changed file reruns

    @property
    def id(self) -> str:
        return f"{self.partition}~b{self.block}~r{self.start}"

    def run_ids(self, block_runs: int) -> list[int]:
        return [self.block * block_runs + k for k in range(self.start, self.stop)]


@dataclass(frozen=True)
class Sweep:
    seed: int
    blocks: int
    runs: int  # of the baseline, per block
    social_runs: int  # of each arm, per block
    trials: int
    cap: int
    stop_after_trial: int | None
    maze: str
    settings_file: str | None
    chunk_runs: int
    threads_per_task: int
    arms: tuple[str, ...]
    magnitude: tuple[float, ...] | None
    bias_gain: tuple[float, ...] | None
    credit_window: tuple[int, ...] | None
    variants: tuple[str, ...]
    populations: tuple[str, ...]
    out: str | None = None
    # Each population's parameters as the Protocol stores them, read here once: workers on other nodes
    # need no population file.
    population_params: tuple[tuple[str, str], ...] = ()

    @property
    def recorded_trials(self) -> int:
        return self.trials if self.stop_after_trial is None else min(self.stop_after_trial, self.trials)

    def settings(self) -> dict[str, Setting]:
        return _settings(self.settings_file)

    def baseline(self) -> str:
        for name, s in self.settings().items():
            if not s.social:
                return name
        raise SweepError(f"settings: {self.settings_file or DEFAULT_FILE} has no non-social setting to pair with")

    def cells(self) -> list[Cell]:
        settings = self.settings()
        out = []
        for arm, variant, population in itertools.product(self.arms, self.variants, self.populations):
            s = settings[arm]
            ms = self.magnitude or (s.magnitude,)
            ks = (self.bias_gain or (s.bias_gain,)) if acts(s, "bias_gain") else (None,)
            ws = (self.credit_window or (s.credit_window,)) if acts(s, "credit_window") else (None,)
            out += [
                Cell(arm, float(m), k if k is None else float(k), w, variant, population)
                for m, k, w in itertools.product(ms, ks, ws)
            ]
        return list(dict.fromkeys(out))

    def cell_setting(self, cell: Cell) -> Setting:
        s = self.settings()[cell.arm]
        changes = {"magnitude": cell.magnitude}
        if cell.bias_gain is not None:
            changes["bias_gain"] = cell.bias_gain
        if cell.credit_window is not None:
            changes["credit_window"] = cell.credit_window
        return dataclasses.replace(s, **changes)

    def chunks(self) -> list[Chunk]:
        """Every task of the sweep: the baselines first (one per variant and population), then the cells."""
        base = self.settings()[self.baseline()]
        out = []
        groups = dict.fromkeys((c.variant, c.population) for c in self.cells())
        for variant, population in groups:
            out += self._split(base_group(variant, population), base, variant, population, self.runs)
        for cell in self.cells():
            out += self._split(cell.id, self.cell_setting(cell), cell.variant, cell.population, self.social_runs)
        return out

    def _split(self, partition: str, setting: Setting, variant: str, population: str, runs: int) -> list[Chunk]:
        people = dict(self.population_params).get(population)
        return [
            Chunk(
                partition, setting.as_dict(), variant, population, b, start, min(start + self.chunk_runs, runs), people
            )
            for b in range(self.blocks)
            for start in range(0, runs, self.chunk_runs)
        ]

    def fixed(self) -> dict:
        """What every chunk's rows depend on besides its own cell: a directory is only continued with these
        unchanged (the grid may grow: new cells run, finished ones are kept)."""
        from rig.world.maze import load_maze

        return {
            "seed": self.seed,
            "blocks": self.blocks,
            "runs": self.runs,
            "social_runs": self.social_runs,
            "trials": self.trials,
            "cap": self.cap,
            "stop_after_trial": self.stop_after_trial,
            "maze_layout": list(load_maze(self.maze).render()),
            "chunk_runs": self.chunk_runs,
            "settings": {n: s.as_dict() for n, s in self.settings().items()},
        }

    def fingerprint(self) -> str:
        return hashlib.sha256(json.dumps(self.fixed(), sort_keys=True).encode()).hexdigest()[:16]


@functools.lru_cache(maxsize=8)
def _settings(path: str | None) -> dict[str, Setting]:
    """The settings file, read once per process (a grid asks for it once per cell)."""
    return load_settings(path)


def acts(setting: Setting, key: str) -> bool:
    """Whether a channel parameter changes anything in `setting`."""
    if key == "bias_gain":
        return setting.learns_social_model and setting.model_use == "bias"
    if key == "credit_window":
        return setting.feedback == "credit"
    return True


def load_sweep(path: str | Path) -> Sweep:
    p = Path(path)
    try:
        table = tomllib.loads(p.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise SweepError(f"{p}: {e}") from e
    return parse_sweep(table, str(p), p.parent)


def parse_sweep(table: dict, where: str = "SWEEP.toml", base: Path | None = None) -> Sweep:
    """`table` checked and resolved; relative files (settings, population files) are taken from `base`, the
    SWEEP.toml's folder, so a sweep runs the same from any working directory."""
    unknown = sorted(set(table) - set(TOP_KEYS))
    if unknown:
        raise SweepError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(TOP_KEYS)}")
    values = {**DEFAULTS, **{k: v for k, v in table.items() if k != "grid"}}
    for key, minimum in (
        ("seed", 0),
        ("blocks", 1),
        ("trials", 1),
        ("cap", 1),
        ("chunk_runs", 1),
        ("threads_per_task", 1),
        ("pairs", 2),
        ("runs", 1),
        ("social_runs", 1),
        ("stop_after_trial", 1),
    ):
        if key in values and values[key] is not None:
            _integer(where, key, values[key], minimum)
    if "pairs" in values and ("runs" in values or "social_runs" in values):
        raise SweepError(f"{where}: pairs sets runs and social_runs: give either pairs or those two")
    runs = values.get("pairs", values.get("runs"))
    social_runs = values.get("pairs", values.get("social_runs"))
    if runs is None or social_runs is None:
        raise SweepError(
            f"{where}: say how many runs: pairs = N (N of each arm and of the baseline per block), "
            "or runs and social_runs"
        )
    from rig.experiment.analysis import BLOCK_RUNS, MAX_BLOCKS

    if values["blocks"] > MAX_BLOCKS:
        raise SweepError(f"{where}: blocks must be at most {MAX_BLOCKS}; got {values['blocks']}")
    if max(runs, social_runs) > BLOCK_RUNS:
        raise SweepError(f"{where}: at most {BLOCK_RUNS} runs per block; got {max(runs, social_runs)}")
    for key in ("maze", "settings", "out"):
        if values.get(key) is not None and not isinstance(values[key], str):
            raise SweepError(f"{where}: {key} must be {TOP_KEYS[key]} (a string); got {values[key]!r}")
    if base is not None and isinstance(values.get("settings"), str):
        values["settings"] = str(base / values["settings"])
    grid = table.get("grid")
    if not isinstance(grid, dict):
        raise SweepError(f"{where}: missing [grid] table; it takes {', '.join(GRID_KEYS)} (arms is required)")
    unknown = sorted(set(grid) - set(GRID_KEYS))
    if unknown:
        raise SweepError(f"{where}: unknown key(s) grid.{', grid.'.join(unknown)}; allowed: {', '.join(GRID_KEYS)}")
    for key, value in grid.items():
        if not isinstance(value, list) or not value:
            raise SweepError(f"{where}: grid.{key} must be {GRID_KEYS[key]} (a non-empty list); got {value!r}")
    settings_file = values["settings"]
    try:
        settings = load_settings(settings_file)
    except ConfigError as e:
        raise SweepError(f"{where}: settings: {e}") from e
    arms = grid.get("arms")
    if arms is None:
        raise SweepError(f"{where}: grid.arms is required: {GRID_KEYS['arms']}")
    social = [n for n, s in settings.items() if s.social]
    bad = [a for a in arms if a not in social]
    if bad:
        raise SweepError(
            f"{where}: grid.arms: {', '.join(map(str, bad))} is not a social setting of "
            f"{settings_file or 'the shipped settings.toml'}; allowed: {', '.join(social)}"
        )
    magnitude = grid.get("magnitude")
    if magnitude is not None and not all(_number(m) and m > 0 for m in magnitude):
        raise SweepError(f"{where}: grid.magnitude must be {GRID_KEYS['magnitude']}; got {magnitude!r}")
    bias_gain = grid.get("bias_gain")
    if bias_gain is not None and not all(_number(k) and k >= 0 for k in bias_gain):
        raise SweepError(f"{where}: grid.bias_gain must be {GRID_KEYS['bias_gain']}; got {bias_gain!r}")
    credit = grid.get("credit_window")
    if credit is not None and not all(isinstance(w, int) and not isinstance(w, bool) and 1 <= w <= 8 for w in credit):
        raise SweepError(f"{where}: grid.credit_window must be {GRID_KEYS['credit_window']}; got {credit!r}")
    from rig.agent.variants import VARIANTS

    variants = grid.get("variants", ["default"])
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise SweepError(f"{where}: grid.variants: unknown {', '.join(map(str, bad))}; allowed: {', '.join(VARIANTS)}")
    populations = [
        str(base / p) if base is not None and isinstance(p, str) and p.endswith(".toml") else p
        for p in grid.get("populations", [OBSERVER])
    ]
    from rig.experiment.reproduce import population_json

    params = []
    for name in populations:
        if not isinstance(name, str):
            raise SweepError(f"{where}: grid.populations must be {GRID_KEYS['populations']}; got {name!r}")
        if name != OBSERVER:
            try:
                params.append((name, population_json(name)))
            except ConfigError as e:
                raise SweepError(f"{where}: grid.populations: {e}") from e
    if values["maze"] is not None:
        from rig.world.maze import MazeError, load_maze

        try:
            load_maze(values["maze"])
        except MazeError as e:
            raise SweepError(f"{where}: maze: {e}") from e
    tup = lambda v: tuple(dict.fromkeys(v)) if v is not None else None  # noqa: E731  (order kept, repeats dropped)
    return Sweep(
        values["seed"],
        values["blocks"],
        runs,
        social_runs,
        values["trials"],
        values["cap"],
        values["stop_after_trial"],
        values["maze"],
        settings_file,
        values["chunk_runs"],
        values["threads_per_task"],
        tup(arms),
        tup(magnitude),
        tup(bias_gain),
        tup(credit),
        tup(variants),
        tup(populations),
        values.get("out"),
        tuple(params),
    )


def _integer(where: str, key: str, value, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise SweepError(f"{where}: {key} must be an integer >= {minimum}; got {value!r}")


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
