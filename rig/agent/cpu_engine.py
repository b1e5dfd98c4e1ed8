"""The CPU engine: many runs of the reference learner, each advancing on its own with its weights in cache.

    runner = CpuRunner(load_maze("reference"), [RunSpec(setting, run, seed), ...], observer=ScriptedObserver(maze))
    while not runner.finished:
        for record in runner.advance(1000):   # up to 1000 steps of every unfinished run; finished trials
            ...

The interface is `rig.agent.runner.BatchRunner`'s, so `earl reproduce` drives either. Unlike the torch
engine there is no lockstep batch: every run is resident (about 60 kB of float64 weights, 110 kB with the
preference traces), each call advances each unfinished run by up to `max_steps` steps inside the numba
kernel (`rig.agent.cpu_kernel`), and the runs are spread over `threads` cores. A run's seed alone fixes
its numbers (float64, the reference learner's to rounding; or `precision="float32"`, faster, the
reference's actions for the first few hundred steps and its learning statistically), whatever the thread
count, the order runs are scheduled in, or how the steps are split into calls. The scripted observer runs inside the kernel as
a precomputed table (`ScriptedObserver.reaction_table`); another observer cannot, and is refused.

`state_dict()` / `load_state_dict()` resume exactly; `save(path)` / `load(path)` wrap them in a checkpoint.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path

import numba
import numpy as np

from rig import checkpoint
from rig.agent import core
from rig.agent import cpu_kernel as K
from rig.messages import TrialRecord
from rig.agent.specs import RunSpec, _spec_key
from rig.agent.variants import Variant, get_variant
from rig.checkpoint import CheckpointError
from rig.participants import model as participant_model
from rig.participants.population import ParticipantParams
from rig.world.scripted_observer import ScriptedObserver
from rig.settings import MODEL_USE
from rig.world import gridworld
from rig.world.maze import Maze

RECORDS_PER_CALL = 32  # finished trials a run may report per call; a run whose buffer is full waits
STATE = (
    "w1",
    "b1",
    "w2",
    "b2",
    "tw1",
    "tb1",
    "tw2",
    "tb2",
    "ptw1",
    "ptb1",
    "ptw2",
    "ptb2",
    "fstate",
    "istate",
    "params",
    "pstate",
    "phistory",
    "credit_s",
    "credit_a",
)  # every per-run array (leading dimension: runs)
# Arrays added since checkpoints were first written: a checkpoint without them is from runs that had no
# participant and no credit channel, whose fresh zeros are exactly their state.
LATER_STATE = ("pstate", "phistory", "credit_s", "credit_a")
# The weights' precision (`precision=`): float64, the reference learner's to rounding, or float32, whose
# weights (28 kB of w1 instead of 55 kB) stay in a core's L1 cache and whose vector loops are twice as wide.
PRECISIONS = ("float64", "float32")


def drop_stale_kernel_cache(cache_dir: Path, model_file: Path) -> bool:
    """Delete the kernel's compiled cache in `cache_dir` when `model_file` changed since it was written.

    numba keys a cached function by its own source file only, but the kernel compiles the participant model
    (rig/participants/model.py) into itself: after an edit there the cached kernel would still run the old
    model. A stamp of the model beside the cache says which one it was built with. True when it was dropped."""
    stamp = hashlib.sha256(model_file.read_bytes()).hexdigest()
    marker = cache_dir / "cpu_kernel.participant_model.sha256"
    try:
        if marker.read_text() == stamp:
            return False
    except OSError:
        pass
    for cached in cache_dir.glob("cpu_kernel.*.nb[ic]"):
        cached.unlink(missing_ok=True)
    try:
        marker.write_text(stamp)
    except OSError:  # a read-only install: nothing was cached there either
        pass
    return True


_cache_dir = getattr(getattr(K.advance, "_cache", None), "_cache_path", None)  # numba's, where it has one
if _cache_dir is not None and Path(_cache_dir).is_dir():
    drop_stale_kernel_cache(Path(_cache_dir), Path(participant_model.__file__))


def default_threads() -> int:
    """All the cores numba may use (NUMBA_NUM_THREADS, by default the machine's)."""
    return numba.config.NUMBA_NUM_THREADS


def variant_params(variant: Variant, setting) -> np.ndarray:
    """One run's row of the kernel's `params`: the variant's switches and the setting."""
    p = np.zeros(K.PARAMS)
    p[K.P_COMPENSATION] = float(variant.compensation)
    p[K.P_CLIP] = variant.preference_clip
    p[K.P_VALUE_LR] = variant.value_lr_scale
    p[K.P_DECAY] = variant.untrained_decay
    p[K.P_BETA_GAIN] = variant.beta_gain
    p[K.P_ACTOR_CRITIC] = float(variant.actor_critic)
    p[K.P_TRACE] = variant.value_trace
    p[K.P_CENTRE] = float(variant.centre_inputs)
    p[K.P_PTRACE] = variant.preference_trace
    p[K.P_PTRACE_SCALE] = variant.preference_trace_scale
    p[K.P_BETA_END], p[K.P_LR_END] = variant.beta_end, variant.lr_end
    p[K.P_MAGNITUDE] = setting.magnitude
    first, last = setting.window if setting.window is not None else (0, -1)
    p[K.P_WINDOW_FIRST], p[K.P_WINDOW_LAST] = first, last
    p[K.P_LEARNS_SOCIAL] = float(setting.learns_social_model)
    p[K.P_BETA_SCALE] = p[K.P_LR_SCALE] = 1.0
    p[K.P_POLICY] = float(setting.feedback in ("policy", "credit"))
    p[K.P_CREDIT] = setting.credit_window if setting.feedback == "credit" else 0
    p[K.P_MODEL_USE] = MODEL_USE.index(setting.model_use)
    p[K.P_BIAS_GAIN] = setting.bias_gain
    p[K.P_CELL_ONLY] = float(setting.model_training == "social-cell")
    return p


def stored_config(config: dict) -> dict:
    """A checkpoint's `config` with what checkpoints from before a key existed ran with: float64."""
    return {"precision": "float64", **config}


def check_precision(precision: str) -> np.dtype:
    """The dtype of a precision's name; ValueError naming the allowed ones for anything else."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    return np.dtype(precision)


def _as_array(value) -> np.ndarray | None:
    """A checkpointed array as numpy: numpy since the CPU engine stopped using torch, torch tensors in
    checkpoints written before; None for anything else."""
    if isinstance(value, np.ndarray):
        return value
    if hasattr(value, "numpy") and hasattr(value, "shape"):  # a torch tensor (no torch import needed)
        return value.numpy()
    return None


class _MazeTables:
    """The world as the kernel reads it: padded grids and the trigonometry tables of `rig.world.gridworld`."""

    def __init__(self, maze: Maze, observer: ScriptedObserver | None, consulted: bool = True):
        """`consulted`: whether any run can ask the observer (one with a window); if none can, its table
        (and the geodesic field it needs) is not built: a table of nothing but neutral answers stands in."""
        pad = gridworld.PAD
        self.grid = gridworld.feature_grid(maze)
        self.kind = np.pad(maze.kind, pad, constant_values=0).astype(np.int64)  # 0 = WALL
        social = np.zeros((maze.height, maze.width), dtype=np.bool_)
        for i, j in maze.social:
            social[j, i] = True
        self.social_cells = social
        self.social_padded = np.pad(social, pad)
        self.step_dx, self.step_dy = gridworld.STEP_DX.copy(), gridworld.STEP_DY.copy()
        self.sensor_dx, self.sensor_dy = gridworld.SENSOR_DX.copy(), gridworld.SENSOR_DY.copy()
        self.turn = gridworld.TURN.astype(np.int64)
        self.moves = gridworld.MOVES.copy()
        self.start_x, self.start_y = (float(v) for v in maze.start_pose())
        self.start_heading = gridworld.START_HEADING
        if observer is None or not consulted:
            self.human_table, self.resolution = np.zeros((1, 1, 16), dtype=np.int8), 1.0
        else:
            self.human_table, self.resolution = observer.reaction_table(), observer.resolution


class CpuRunner:
    def __init__(
        self,
        maze: Maze,
        specs: list[RunSpec],
        *,
        trials: int = 200,
        cap: int = 5000,
        variant: str | Variant = "default",
        observer: ScriptedObserver | None = None,
        threads: int | None = None,
        stop_after_trial: int | None = None,
        humans: np.ndarray | None = None,
        log_actions: int = 0,
        participants: list[ParticipantParams] | None = None,
        pace_seconds: float = 1.0,
        log_paced: int = 0,
        precision: str = "float64",
    ):
        """`stop_after_trial`: a run counts as finished after that trial (schedules still span `trials`).
        `humans` (runs, steps) replaces the observer: human[run, step counter] (the equivalence tests
        drive the reference learner with the same sequence). `log_actions` > 0 keeps the first that many
        actions of each run in `actions` (runs, log_actions). `participants` (one per spec) puts a virtual
        participant between the observer and the learner (`rig.participants`), at `pace_seconds` per paced
        step; `log_paced` > 0 keeps their first that many paced steps in `paced` (runs, log_paced, 2):
        (the observer's judgement, the reading the learner took). `precision`: the weights' and the
        kernel's arithmetic's, one of PRECISIONS (positions, rewards and schedules stay float64)."""
        if not specs:
            raise ValueError("CpuRunner needs at least one RunSpec")
        if observer is not None and not isinstance(observer, ScriptedObserver):
            raise TypeError(
                "the CPU engine runs the scripted observer inside its kernel; another observer "
                "needs the torch engine (BatchRunner)"
            )
        real = check_precision(precision)
        self.precision = precision
        self.specs, self.trials, self.cap = list(specs), trials, cap
        self.last_trial = trials if stop_after_trial is None else min(stop_after_trial, trials)
        self.variant = get_variant(variant)
        self.threads = default_threads() if threads is None else threads
        self.maze = maze
        self.tables = _MazeTables(maze, observer, consulted=any(s.setting.window is not None for s in self.specs))
        if participants is not None and (observer is None or humans is not None or len(participants) != len(specs)):
            raise ValueError(
                "participants need the scripted observer (their judgements), one per RunSpec, and no `humans`"
            )
        if humans is not None:
            self.human_mode, self.humans = K.HUMAN_SEQUENCE, np.ascontiguousarray(humans, dtype=np.float64)
        elif participants is not None:
            self.human_mode, self.humans = K.HUMAN_PARTICIPANT, np.zeros((1, 1))
        else:
            self.human_mode = K.HUMAN_TABLE if observer is not None else K.HUMAN_NONE
            self.humans = np.zeros((1, 1))
        self.run_variants = [get_variant(s.variant) if s.variant is not None else self.variant for s in self.specs]
        runs = len(self.specs)
        traced = any(v.preference_trace > 0 for v in self.run_variants)
        ptrace_runs = runs if traced else 1  # the kernel reads them only in runs that use them
        P = 2 * core.ACTIONS
        self.w1 = np.zeros((runs, core.INPUTS, K.NH), real)
        self.b1 = np.zeros((runs, K.NH), real)
        self.w2 = np.zeros((runs, core.NETS, core.HIDDEN), real)
        self.b2 = np.zeros((runs, core.NETS), real)
        self.tw1 = np.zeros((runs, core.INPUTS, core.HIDDEN), real)
        self.tb1 = np.zeros((runs, core.HIDDEN), real)
        self.tw2 = np.zeros((runs, core.HIDDEN), real)
        self.tb2 = np.zeros(runs, real)
        self.ptw1 = np.zeros((ptrace_runs, core.INPUTS, P * core.HIDDEN), real)
        self.ptb1 = np.zeros((ptrace_runs, P * core.HIDDEN), real)
        self.ptw2 = np.zeros((ptrace_runs, P, core.HIDDEN), real)
        self.ptb2 = np.zeros((ptrace_runs, P), real)
        self.fstate = np.zeros((runs, K.FSTATE))
        self.istate = np.zeros((runs, K.ISTATE), dtype=np.int64)
        self.params = np.zeros((runs, K.PARAMS))
        for r, (spec, variant) in enumerate(zip(self.specs, self.run_variants)):
            w = core.initial_weights(spec.seed)
            self.w1[r] = w["w1"].reshape(K.NH, core.INPUTS).T
            self.b1[r] = w["b1"].reshape(K.NH)
            self.w2[r], self.b2[r] = w["w2"], w["b2"]
            self.istate[r, K.I_KEY] = core.seed_key(spec.seed)
            self.istate[r, K.I_TRIAL] = 1
            self.istate[r, K.I_HEADING] = self.tables.start_heading
            self.fstate[r, K.F_X], self.fstate[r, K.F_Y] = self.tables.start_x, self.tables.start_y
            self.params[r] = variant_params(variant, spec.setting)
        self._rec_i = np.zeros((runs, RECORDS_PER_CALL, 4), dtype=np.int64)
        self._rec_f = np.zeros((runs, RECORDS_PER_CALL, 2))
        self._rec_n = np.zeros(runs, dtype=np.int64)
        self.actions = np.full((runs, log_actions), -1, dtype=np.int64) if log_actions else np.zeros((1, 0), np.int64)
        # Virtual participants (rows of rig.participants.model's parameters) and the credit channel's history.
        person_runs = runs if participants is not None else 1
        self.prow = np.zeros((person_runs, participant_model.PARAMS))
        self.pstate = np.zeros((runs, K.PSTATE), dtype=np.int64)
        self.phistory = np.zeros((person_runs, participant_model.HISTORY), dtype=np.int64)
        if participants is not None:
            for r, person in enumerate(participants):
                self.prow[r] = person.row(pace_seconds)
                self.pstate[r, K.PS_KEY] = person.key
        self.participants = participants
        credit_runs = runs if any(s.setting.feedback == "credit" for s in self.specs) else 1
        self.credit_s = np.zeros((credit_runs, K.CREDIT_MAX, core.INPUTS), real)
        self.credit_a = np.zeros((credit_runs, K.CREDIT_MAX), dtype=np.int64)
        self.paced = np.zeros((runs if log_paced else 1, log_paced, 2), dtype=np.int64)
        self.trials_done = 0

    @property
    def runs_total(self) -> int:
        return len(self.specs)

    @property
    def runs_done(self) -> int:
        return int(np.sum(self.istate[:, K.I_TRIAL] > self.last_trial))

    @property
    def finished(self) -> bool:
        return self.runs_done == len(self.specs)

    def advance(self, max_steps: int = 1000) -> list[TrialRecord]:
        """Up to `max_steps` steps of every unfinished run; the trials finished meanwhile, run by run."""
        active = np.flatnonzero(self.istate[:, K.I_TRIAL] <= self.last_trial).astype(np.int64)
        if len(active) == 0:
            return []
        t = self.tables
        previous = numba.get_num_threads()
        threads = min(self.threads, default_threads())
        numba.set_num_threads(threads)
        try:
            K.advance(
                active,
                self.w1,
                self.b1,
                self.w2,
                self.b2,
                self.tw1,
                self.tb1,
                self.tw2,
                self.tb2,
                self.ptw1,
                self.ptb1,
                self.ptw2,
                self.ptb2,
                self.fstate,
                self.istate,
                self.params,
                t.grid,
                t.kind,
                t.social_padded,
                t.step_dx,
                t.step_dy,
                t.sensor_dx,
                t.sensor_dy,
                t.turn,
                t.moves,
                t.start_x,
                t.start_y,
                t.start_heading,
                self.human_mode,
                t.human_table,
                t.social_cells,
                t.resolution,
                self.humans,
                self.prow,
                self.pstate,
                self.phistory,
                self.credit_s,
                self.credit_a,
                self.trials,
                self.last_trial,
                self.cap,
                int(max_steps),
                self._rec_i,
                self._rec_f,
                self._rec_n,
                self.actions,
                self.paced,
                threads,
            )
        finally:
            numba.set_num_threads(previous)
        records = []
        for r in active[self._rec_n[active] > 0]:
            spec = self.specs[r]
            for k in range(self._rec_n[r]):
                trial, steps, capped, events = (int(v) for v in self._rec_i[r, k])
                env, social = (float(v) for v in self._rec_f[r, k])
                records.append(
                    TrialRecord(
                        setting=spec.setting.name,
                        run=spec.run,
                        trial=trial,
                        steps=steps,
                        capped=bool(capped),
                        env_reward=env,
                        social_reward=social,
                        social_events=events,
                    )
                )
        self.trials_done += len(records)
        return records

    def weights(self, run: int) -> dict[str, np.ndarray]:
        """Run `run`'s weights in `core.initial_weights` layout."""
        return {
            "w1": self.w1[run].T.reshape(core.NETS, core.HIDDEN, core.INPUTS).copy(),
            "b1": self.b1[run].reshape(core.NETS, core.HIDDEN).copy(),
            "w2": self.w2[run].copy(),
            "b2": self.b2[run].copy(),
        }

    def social_models(self) -> dict[int, dict[str, np.ndarray]]:
        """R_social weights (w1 (24, 24), b1, w2, b2) of every run that learns one and is past its window
        (R_social is frozen then): spec index -> weights, as `BatchRunner.social_models` (numpy arrays here)."""
        models = {}
        for index, spec in enumerate(self.specs):
            if spec.setting.learns_social_model and spec.setting.after_window(int(self.istate[index, K.I_TRIAL])):
                w = self.weights(index)
                models[index] = {name: w[name][core.SOCIAL].copy() for name in ("w1", "b1", "w2", "b2")}
        return models

    # --- checkpoints ----------------------------------------------------------------------------------

    def _config(self) -> dict:
        config = dict(
            trials=self.trials,
            cap=self.cap,
            last_trial=self.last_trial,
            variant=dataclasses.asdict(self.variant),
            maze=self.maze.render(),
            human_mode=self.human_mode,
            precision=self.precision,
        )
        if self.participants is not None:  # (absent before participants existed: those checkpoints had none)
            config["participants"] = [[int(k) for k in self.pstate[:, K.PS_KEY]], self.prow.tolist()]
        return config

    def state_dict(self) -> dict:
        """Every run's state (numpy arrays sharing nothing with the engine) and what it was built with."""
        state = {name: getattr(self, name).copy() for name in STATE}
        state.update(
            engine="cpu", trials_done=self.trials_done, config=self._config(), specs=[_spec_key(s) for s in self.specs]
        )
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore `state_dict()` output exactly; `ValueError` when it belongs to another engine or run list."""
        if state.get("engine") != "cpu":
            raise ValueError("checkpoint was not made by the CPU engine")
        if state["specs"] != [_spec_key(s) for s in self.specs]:
            raise ValueError("checkpoint was made for a different list of runs (settings, run numbers or seeds)")
        stored = stored_config(state["config"])
        for name, value in self._config().items():
            if stored.get(name) != value:
                raise ValueError(f"checkpoint was made with {name}={stored.get(name)!r}, this engine has {value!r}")
        for name in STATE:
            if name in LATER_STATE and name not in state:
                continue
            current, value = getattr(self, name), _as_array(state[name])
            if (
                name == "params"
                and value is not None
                and value.ndim == 2
                and value.shape[0] == current.shape[0]
                and value.shape[1] < current.shape[1]
            ):
                # Columns added since (the credit window) are 0 in runs from before: their settings had none.
                value = np.pad(value, ((0, 0), (0, current.shape[1] - value.shape[1])))
            if value is None or value.shape != current.shape:
                raise ValueError(f"checkpoint array {name} does not have shape {current.shape}")
            setattr(self, name, np.ascontiguousarray(value, dtype=current.dtype).copy())
        self.trials_done = int(state["trials_done"])

    def save(self, path: str | os.PathLike) -> None:
        checkpoint.save(path, "CpuRunner", self.state_dict())

    def load(self, path: str | os.PathLike) -> None:
        """Resume from a checkpoint made by `save`; `CheckpointError` when the file is unusable or foreign."""
        try:
            self.load_state_dict(checkpoint.load(path, "CpuRunner"))
        except (KeyError, ValueError, TypeError) as e:
            raise CheckpointError(f"checkpoint {path} does not fit this runner: {e}") from e
