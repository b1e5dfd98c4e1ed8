"""Populations of virtual participants: a TOML file of per-parameter ranges, drawn into participants.

    population = load_population("typical")          # a shipped one (populations/typical.toml) or a file
    people = population.draw(40, seed=0)             # participant i of (population, seed): always the same
    row = people[3].row(pace=1.0)                    # the float64 row `rig.participants.model` reads

A population file holds a `description` and a `[parameters]` table with every parameter of `PARAMETERS`,
each a number (the same for everybody) or `[low, high]` (each participant draws it uniformly from that
range). docs/experiments.md gives each parameter's meaning and the literature behind the shipped values.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.config import ConfigError
from rig.participants import model as M

SHIPPED = Path(__file__).with_name("populations")


class PopulationError(ConfigError):
    """A population file that cannot be read or holds a value out of range."""


# name in the file: (index in the model's row, lowest, highest allowed, what it is)
PARAMETERS: dict[str, tuple[int, float, float, str]] = {
    "attention": (M.P_ATTENTION, 0.0, 1.0, "probability of reacting to a non-neutral judgement at all"),
    "consistency": (M.P_CONSISTENCY, 0.0, 1.0, "probability that a reaction has the judgement's valence"),
    "fatigue_half_life_min": (
        M.P_FATIGUE_HALF_LIFE,
        0.0,
        math.inf,
        "minutes of paced time in which attention and consistency's distance from chance halve (inf: no fatigue)",
    ),
    "delay_median_s": (M.P_DELAY_MEDIAN, 0.0, 10.0, "median reaction delay (log-normal), seconds"),
    "delay_sigma": (M.P_DELAY_SIGMA, 0.0, 2.0, "spread of the log-normal delay (sd of its log)"),
    "delay_max_s": (M.P_DELAY_MAX, 0.0, 10.0, "longest delay, seconds (longer draws are cut)"),
    "onset_s": (M.P_ONSET, 0.0, 5.0, "seconds from a reaction's start to its apex"),
    "hold_s": (M.P_HOLD, 0.0, 10.0, "seconds at the apex"),
    "offset_s": (M.P_OFFSET, 0.0, 5.0, "seconds from the apex back to neutral"),
    "intensity_mean": (M.P_INTENSITY_MEAN, 0.0, 1.0, "mean peak intensity of an expression"),
    "intensity_spread": (M.P_INTENSITY_SPREAD, 0.0, 1.0, "peak intensity is uniform in mean +- spread (cut to 0..1)"),
    "spontaneous_per_min": (M.P_SPONTANEOUS, 0.0, 60.0, "expressions per minute made for no reason"),
    "spontaneous_happy": (M.P_SPONTANEOUS_HAPPY, 0.0, 1.0, "share of the spontaneous expressions that are smiles"),
    "positivity_bias": (M.P_POSITIVITY, 0.0, 1.0, "probability that a fear reaction is held back"),
}


def _check_value(where: str, key: str, value) -> float:
    _, low, high, what = PARAMETERS[key]
    positive = key == "fatigue_half_life_min"  # a half-life of 0 would mean no participant at all
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or math.isnan(value)
        or not low <= value <= high
        or (positive and value <= 0)
    ):
        allowed = "> 0 (inf: no fatigue)" if positive else f"in [{low:g}, {high:g}]"
        raise PopulationError(
            f"{where}: parameters.{key} ({what}) must be a number {allowed}, or [low, high] "
            f"of such numbers; got {value!r}"
        )
    return float(value)


@dataclass(frozen=True)
class ParticipantParams:
    """One virtual participant: their parameter values and the key of their random stream."""

    population: str
    seed: int
    index: int
    values: dict[str, float]

    @property
    def key(self) -> int:
        return int(M.participant_key(self.seed, self.index))

    def row(self, pace: float) -> np.ndarray:
        """The model's parameter row at `pace` seconds per paced step; `PopulationError` when this
        participant's reactions would outlast the model's history at that pace."""
        if not (isinstance(pace, (int, float)) and 0 < pace <= 60):
            raise PopulationError(f"a virtual participant needs a pace in (0, 60] seconds per paced step; got {pace!r}")
        row = np.zeros(M.PARAMS)
        for key, (i, *_rest) in PARAMETERS.items():
            row[i] = self.values[key]
        row[M.P_PACE] = pace
        v = self.values
        longest = max(v["delay_max_s"], pace) + v["onset_s"] + v["hold_s"] + v["offset_s"]
        if math.ceil(longest / pace) + 1 > M.HISTORY:
            raise PopulationError(
                f"population {self.population}: delay_max_s + onset_s + hold_s + offset_s = {longest:g} s is more "
                f"than {M.HISTORY - 2} paced steps of {pace:g} s, the longest reaction the model keeps"
            )
        return row


@dataclass(frozen=True)
class Population:
    name: str
    description: str
    ranges: dict[str, tuple[float, float]]  # low == high: the same for everybody

    def draw(self, n: int, seed: int) -> list[ParticipantParams]:
        """Participants 0..n-1 drawn with `seed`: participant i depends on (population, seed, i) only."""
        return [self.participant(i, seed) for i in range(n)]

    def participant(self, index: int, seed: int) -> ParticipantParams:
        rng = np.random.default_rng([seed, index, 0x9A27])
        values = {}
        for key in PARAMETERS:  # one draw per parameter in a fixed order, ranges or not
            low, high = self.ranges[key]
            u = rng.random()
            values[key] = low if low == high else low + u * (high - low)
        return ParticipantParams(self.name, seed, index, values)

    def canonical(self) -> str:
        """The parameters as canonical JSON: two files with the same ranges are the same population."""
        return json.dumps({k: list(v) for k, v in self.ranges.items()}, sort_keys=True)


def shipped_populations() -> list[str]:
    return sorted(p.stem for p in SHIPPED.glob("*.toml"))


def load_population(name_or_path: str | Path) -> Population:
    """A shipped population by name (`shipped_populations()`), or a population file."""
    text = str(name_or_path)
    path = SHIPPED / f"{text}.toml" if text in shipped_populations() else Path(text)
    if not path.is_file():
        raise PopulationError(
            f"population {text!r}: no such file, and not a shipped population ({', '.join(shipped_populations())})"
        )
    try:
        table = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise PopulationError(f"population file {path}: {e}") from e
    unknown = set(table) - {"description", "parameters"}
    if unknown:
        raise PopulationError(
            f"population file {path}: unknown keys {sorted(unknown)}; allowed: description, parameters"
        )
    parameters = table.get("parameters")
    if not isinstance(parameters, dict):
        raise PopulationError(f"population file {path}: needs a [parameters] table with {', '.join(PARAMETERS)}")
    unknown = set(parameters) - set(PARAMETERS)
    missing = [k for k in PARAMETERS if k not in parameters]
    if unknown or missing:
        raise PopulationError(
            f"population file {path}: [parameters] "
            + (f"has unknown keys {sorted(unknown)}; " if unknown else "")
            + (f"lacks {', '.join(missing)}; " if missing else "")
            + f"allowed: {', '.join(PARAMETERS)}"
        )
    ranges = {}
    for key in PARAMETERS:
        value = parameters[key]
        if isinstance(value, list):
            if len(value) != 2:
                raise PopulationError(f"{path}: parameters.{key} must be a number or [low, high]; got {value!r}")
            low, high = (_check_value(str(path), key, v) for v in value)
            if low > high:
                raise PopulationError(f"{path}: parameters.{key} = [{low:g}, {high:g}] has low > high")
            ranges[key] = (low, high)
        else:
            v = _check_value(str(path), key, value)
            ranges[key] = (v, v)
    if ranges["delay_median_s"][0] > 0 and ranges["delay_max_s"][0] == 0:
        raise PopulationError(f"{path}: parameters.delay_max_s must be > 0 when delay_median_s is")
    name = path.stem if path.parent == SHIPPED else str(path)
    return Population(name, str(table.get("description", "")), ranges)
