"""Does a checkpoint's state fit the learner that would resume it? One answer for every reader.

`rig.checkpoint` proves a file is whole and holds no code; a well-hashed file can still hold a position of
shape 1x3, a heading given as a list, a weight in bfloat16, a NaN, records without fields or `csv_bytes =
-1`. Each `check_*` here compares a decoded state with the learner it would go into (the learner's own
tensors are the template: names, shapes, dtypes), and with the ranges the learner's numbers can take, and
raises `CheckpointError` saying what does not fit. Nothing is applied until the whole state passed, so a
refusal leaves the learner as it was, and `rig.checkpoint.load_latest(..., check=...)` can fall back to the
previous file. The agent's resume, `earl reproduce`'s resume and `earl sessions check` call the same
checks, so `check` says exactly what a resume will do.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import msgspec
import numpy as np

from rig.agent.variants import Variant
from rig.checkpoint import CheckpointError
from rig.messages import PACED_OUTCOMES, TRIAL_ROW_FIELDS_BEFORE_COUNTS, AgentTrial

if TYPE_CHECKING:  # torch states come with torch loaded; the CPU engine's numpy states need none
    import torch

    from rig.agent.batched import BatchedLearner

CELL = 20.0  # units per maze cell (docs/design.md section 2)
HEADINGS = 16
# What loading a state that passed the checks could still raise (a bug of ours, not a crash for the user).
LOAD_ERRORS = (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError)


def _refuse(where: str, why: str) -> CheckpointError:
    return CheckpointError(f"{where}: {why}")


def _dict(value: Any, where: str) -> dict:
    if not isinstance(value, dict):
        raise _refuse(where, f"expected a mapping, found {_kind(value)}")
    return value


def _is_tensor(value: Any) -> bool:
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(value, torch.Tensor)


def _kind(value: Any) -> str:
    if _is_tensor(value) or isinstance(value, np.ndarray):
        return f"a {value.dtype} tensor of shape {tuple(value.shape)}"
    text = repr(value)
    return f"{type(value).__name__} {text[:40]}{'...' if len(text) > 40 else ''}"


def _int(value: Any, where: str, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise _refuse(where, f"expected a whole number in [{low}, {high}], found {_kind(value)}")
    return value


def _number(value: Any, where: str, low: float = 0.0) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < low:
        raise _refuse(where, f"expected a finite number >= {low}, found {_kind(value)}")
    return float(value)


def _tensor(value: Any, like: torch.Tensor, where: str, rows: int | None = None) -> torch.Tensor:
    """`value` must be a tensor of `like`'s dtype and shape (its first dimension `rows` when given), finite."""
    import torch

    shape = tuple(like.shape) if rows is None else (rows, *like.shape[1:])
    if not isinstance(value, torch.Tensor) or value.dtype != like.dtype or tuple(value.shape) != shape:
        raise _refuse(where, f"expected a {like.dtype} tensor of shape {shape}, found {_kind(value)}")
    if value.is_floating_point() and not bool(torch.isfinite(value).all()):
        raise _refuse(where, "holds NaN or infinite values")
    return value


def _within(tensor: torch.Tensor, where: str, low: float, high: float) -> None:
    if tensor.numel() and not bool(((tensor >= low) & (tensor <= high)).all()):
        raise _refuse(
            where, f"holds values outside [{low}, {high}] (from {tensor.min().item()} to {tensor.max().item()})"
        )


def _variant(value: Any, where: str) -> Variant:
    fields = {f.name: f for f in dataclasses.fields(Variant)}
    value = _dict(value, where)
    unknown = sorted(set(value) - set(fields))
    if unknown:
        raise _refuse(where, f"unknown variant switches {unknown[:5]}")
    default = Variant()
    for name, item in value.items():
        expected = type(getattr(default, name))
        ok = isinstance(item, expected) and not (expected is not bool and isinstance(item, bool))
        if expected is float and isinstance(item, int) and not isinstance(item, bool):
            ok = True
        if not ok:
            raise _refuse(f"{where}/{name}", f"expected {expected.__name__}, found {_kind(item)}")
    try:
        return Variant(**value)
    except (TypeError, ValueError) as e:  # ConfigError is a ValueError: a switch out of its range
        raise _refuse(where, str(e)) from e


# --- the batched engine (the live agent's LiveRun and `earl reproduce`'s BatchRunner) -----------------


def check_engine_state(state: Any, engine: BatchedLearner, where: str = "engine", rows: int | None = None) -> None:
    """`state` (BatchedLearner.state_dict()) fits `engine`; `rows`: its slots, when it may have shrunk."""
    state = _dict(state, where)
    rows = engine.runs if rows is None else rows
    config = _dict(state.get("config"), f"{where}/config")
    expected = {**engine._config(), "runs": rows}  # a runner's batch shrinks as runs finish (keep_slots)
    for name, value in expected.items():
        stored = config.get(name)
        if name == "variant":
            stored = dataclasses.asdict(_variant(stored, f"{where}/config/variant"))
        if stored != value:
            raise _refuse(where, f"made with {name} = {_short(stored)}, this learner has {_short(value)}")
    for name in engine.TENSORS:
        if name in engine.LATER_TENSORS and name not in state:
            continue  # a checkpoint from before that tensor existed (BatchedLearner.load_state_dict)
        if name not in state:
            raise _refuse(where, f"has no {name}")
        _tensor(state[name], getattr(engine, name), f"{where}/{name}", rows)
    position = _tensor(state.get("world_position"), engine.world.position, f"{where}/world_position", rows)
    heading = _tensor(state.get("world_heading"), engine.world.heading, f"{where}/world_heading", rows)
    _within(heading, f"{where}/world_heading", 0, HEADINGS - 1)
    maze = engine.maze
    _within(position[..., 0], f"{where}/world_position x", 0, maze.width * CELL)
    _within(position[..., 1], f"{where}/world_position y", 0, maze.height * CELL)
    _within(state["trial"], f"{where}/trial", 1, engine.trials + 1)
    _within(state["step_in_trial"], f"{where}/step_in_trial", 0, engine.cap)
    variants = state.get("slot_variant")
    if not isinstance(variants, list) or len(variants) != rows:
        raise _refuse(f"{where}/slot_variant", f"expected a list of {rows} variants, found {_kind(variants)}")
    for k, v in enumerate(variants):
        _variant(v, f"{where}/slot_variant/{k}")


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# --- the live agent's session checkpoint ------------------------------------------------------------


def check_live_state(state: Any, live, where: str = "live") -> None:
    """`state` (LiveRun.state_dict()) fits `live` (a LiveRun): a CPU-kernel state its runner, a torch-engine
    state (sessions begun before the kernel) the torch engine the LiveRun would move onto."""
    from rig.agent.live import KERNEL_FORMAT

    state = _dict(state, where)
    _int(state.get("seed"), f"{where}/seed", 0, 2**63 - 1)
    _int(state.get("run"), f"{where}/run", 0, 2**31 - 1)
    if state.get("format") == KERNEL_FORMAT:
        if live.on_torch:
            raise _refuse(where, "a CPU-kernel checkpoint; this learner runs the torch engine (agent.device)")
        check_cpu_runner_state(state.get("kernel"), live.runner, f"{where}/kernel")
        return
    if not isinstance(state.get("engine"), dict):
        raise _refuse(f"{where}/engine", f"expected a mapping, found {_kind(state.get('engine'))}")
    template = live if live.on_torch else _torch_template(live, state)
    check_engine_state(state.get("engine"), template.engine, f"{where}/engine")


def _torch_template(live, state: dict):
    """A torch-engine LiveRun like `live`, in the dtype a torch-engine checkpoint says, to check it against."""
    from rig.agent.live import LiveRun

    template = LiveRun(live.maze, live.setting, device="cpu", **live._args)
    if state.get("dtype") not in ("torch.float32", "torch.float64"):
        raise _refuse("live/dtype", f"expected torch.float32 or torch.float64, found {_kind(state.get('dtype'))}")
    template._use_torch("cpu", state["dtype"])
    return template


def live_state_trial(state: dict) -> int:
    """The current trial (from 1) in a LiveRun state that passed `check_live_state`."""
    from rig.agent import cpu_kernel as K
    from rig.agent.live import KERNEL_FORMAT

    if state.get("format") == KERNEL_FORMAT:
        return int(state["kernel"]["istate"][0, K.I_TRIAL])
    return int(state["engine"]["trial"][0])


def check_records(records: Any, where: str = "records") -> None:
    """The finished trials' rows: AgentTrial fields of the right types, trials 1..n."""
    if not isinstance(records, list):
        raise _refuse(where, f"expected a list of trial rows, found {_kind(records)}")
    allowed = set(AgentTrial.__struct_fields__)
    for number, row in enumerate(records, 1):
        row = _dict(row, f"{where}/{number - 1}")
        unknown = sorted(set(row) - allowed)
        # the reaction counts came later: a session from before them has rows without (they read as 0)
        missing = [name for name in TRIAL_ROW_FIELDS_BEFORE_COUNTS if name not in row]
        if unknown or missing:
            raise _refuse(f"{where}/{number - 1}", f"unknown fields {unknown[:5]}, missing fields {missing[:5]}")
        try:
            msgspec.convert(row, AgentTrial, strict=True)
        except msgspec.ValidationError as e:
            raise _refuse(f"{where}/{number - 1}", str(e)) from e
        if row["trial"] != number:
            raise _refuse(where, f"row {number} is trial {row['trial']!r}; the rows must be trials 1..n")


def check_session_state(state: Any, make_live: Callable[[], Any]) -> None:
    """An agent session checkpoint ({live, records, manual_events, time}) fits a learner from `make_live`:
    checked, then loaded into a scratch learner, so that the real resume cannot fail on it."""
    state = _dict(state, "state")
    live = make_live()
    check_live_state(state.get("live"), live)
    records = state.get("records")
    check_records(records)
    trial = live_state_trial(state["live"])
    if trial != len(records) + 1:
        raise _refuse("records", f"{len(records)} finished trials, but the learner is at trial {trial}")
    _int(state.get("manual_events", 0), "manual_events", 0, 2**31 - 1)
    reactions = _dict(state.get("reactions", {}), "reactions")  # the current trial's paced outcomes
    for outcome, count in reactions.items():
        if outcome not in PACED_OUTCOMES:
            raise _refuse("reactions", f"unknown outcome {str(outcome)[:40]!r}; allowed: {', '.join(PACED_OUTCOMES)}")
        _int(count, f"reactions/{outcome}", 0, 2**31 - 1)
    try:
        live.load_state_dict(state["live"])
    except LOAD_ERRORS as e:
        raise _refuse("live", f"does not load: {e!r}") from e


# --- `earl reproduce`'s runners ------------------------------------------------------------------------


def check_batch_runner_state(state: Any, runner, where: str = "runner") -> None:
    """`state` (BatchRunner.state_dict()) fits `runner`."""
    from rig.agent.runner import _spec_key  # one definition of a run's identity

    state = _dict(state, where)
    specs = len(runner.specs)
    if state.get("specs") != [_spec_key(s) for s in runner.specs]:
        raise _refuse(where, "made for a different list of runs (settings, run numbers or seeds)")
    slots = state.get("slot_spec")
    if not isinstance(slots, list) or not 1 <= len(slots) <= runner.engine.runs:
        raise _refuse(
            f"{where}/slot_spec", f"expected a list of 1..{runner.engine.runs} run indices, found {_kind(slots)}"
        )
    for k, index in enumerate(slots):
        _int(index, f"{where}/slot_spec/{k}", -1, specs - 1)
    _int(state.get("next_spec"), f"{where}/next_spec", 0, specs)
    _int(state.get("runs_done"), f"{where}/runs_done", 0, specs)
    _int(state.get("trials_done"), f"{where}/trials_done", 0, 2**62)
    models = _dict(state.get("finished_models", {}), f"{where}/finished_models")
    template = runner._social_weights(0)
    for key, weights in models.items():
        if not key.isdigit() or int(key) >= specs:
            raise _refuse(f"{where}/finished_models", f"key {_short(key)} is not a run index below {specs}")
        weights = _dict(weights, f"{where}/finished_models/{key}")
        if set(weights) != set(template):
            raise _refuse(f"{where}/finished_models/{key}", f"expected the tensors {sorted(template)}")
        for name, like in template.items():
            _tensor(weights[name], like, f"{where}/finished_models/{key}/{name}")
    check_engine_state(state.get("engine"), runner.engine, f"{where}/engine", rows=len(slots))


def check_cpu_runner_state(state: Any, runner, where: str = "runner") -> None:
    """`state` (CpuRunner.state_dict()) fits `runner`."""
    from rig.agent.cpu_engine import STATE, _spec_key, stored_config

    state = _dict(state, where)
    if state.get("engine") != "cpu":
        raise _refuse(where, "not made by the CPU engine")
    if state.get("specs") != [_spec_key(s) for s in runner.specs]:
        raise _refuse(where, "made for a different list of runs (settings, run numbers or seeds)")
    config = stored_config(_dict(state.get("config"), f"{where}/config"))
    for name, value in runner._config().items():
        if config.get(name) != value:
            raise _refuse(where, f"made with {name} = {_short(config.get(name))}, this engine has {_short(value)}")
    arrays = {}
    for name in STATE:
        current = getattr(runner, name)
        value = state.get(name)
        if _is_tensor(value):  # checkpoints from before the CPU engine stored numpy arrays
            value = value.numpy()
        if not isinstance(value, np.ndarray) or value.dtype != current.dtype or value.shape != current.shape:
            raise _refuse(
                f"{where}/{name}", f"expected a {current.dtype} array of shape {current.shape}, found {_kind(value)}"
            )
        if value.dtype.kind == "f" and not bool(np.isfinite(value).all()):
            raise _refuse(f"{where}/{name}", "holds NaN or infinite values")
        arrays[name] = value
    _int(state.get("trials_done"), f"{where}/trials_done", 0, 2**62)
    # The kernel indexes its grids with these and checks no bounds: a pose outside the maze must not get there.
    from rig.agent import cpu_kernel as K

    fstate, istate, maze = arrays["fstate"], arrays["istate"], runner.maze
    ranges = [
        ("fstate x", fstate[:, K.F_X], 0, maze.width * CELL),
        ("fstate y", fstate[:, K.F_Y], 0, maze.height * CELL),
        ("istate heading", istate[:, K.I_HEADING], 0, HEADINGS - 1),
        ("istate trial", istate[:, K.I_TRIAL], 1, runner.trials + 1),
        ("istate step", istate[:, K.I_STEP], 0, runner.cap),
        ("istate counter", istate[:, K.I_COUNTER], 0, 2**62),
        ("istate events", istate[:, K.I_EVENTS], 0, runner.cap),
        ("istate key", istate[:, K.I_KEY], 0, 2**32 - 1),
        ("pstate", arrays["pstate"], 0, 2**62),
        ("credit_a", arrays["credit_a"], 0, 4),
    ]
    for label, values, low, high in ranges:
        if values.size and not bool(((values >= low) & (values <= high)).all()):
            raise _refuse(
                f"{where}/{label}", f"holds values outside [{low}, {high}] (from {values.min()} to {values.max()})"
            )


def check_reproduce_state(state: Any, runner, csv_size: int = 2**62) -> None:
    """`earl reproduce`'s checkpoint ({runner, csv_bytes, compute_seconds, sessions, finished, protocol})
    fits `runner` and a trials.csv of `csv_size` bytes (it can only cover rows that are on disk)."""
    state = _dict(state, "state")
    _int(state.get("csv_bytes", 0), "csv_bytes", 0, csv_size)
    _number(state.get("compute_seconds", 0.0), "compute_seconds")
    _int(state.get("sessions", 0), "sessions", 0, 2**31 - 1)
    if not isinstance(state.get("finished", False), bool):
        raise _refuse("finished", f"expected true or false, found {_kind(state.get('finished'))}")
    if hasattr(runner, "slot_spec"):
        check_batch_runner_state(state.get("runner"), runner)
    else:
        check_cpu_runner_state(state.get("runner"), runner)
