"""Batch experiments: many runs through one `BatchedLearner`, keeping its batch full.

    runner = BatchRunner(load_maze("reference"), [RunSpec(setting, run, seed), ...], slots=200)
    while not runner.finished:
        for record in runner.advance(10_000):   # lockstep steps; the trials that finished meanwhile
            ...

A run's seed alone fixes its initial weights and its action stream, whichever slot it lands in and
however many slots there are; when a run finishes its last trial, its slot takes the next pending run.
The observer, when given, is called only on steps where some run is in a social cell inside its window;
it gets (x, y, heading) of every slot and returns human in {-1, 0, +1} per slot (the engine uses it only
where it applies). `state_dict()` / `load_state_dict()` resume exactly, runs in flight included;
`save(path)` / `load(path)` wrap them in a checkpoint file.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import torch
from torch import Tensor

from rig.agent import core
from rig.agent.batched import BatchedLearner
from rig.agent.specs import RunSpec, _spec_key
from rig import checkpoint
from rig.checkpoint import CheckpointError
from rig.messages import TrialRecord
from rig.agent.variants import Variant
from rig.world.maze import Maze

__all__ = ["BatchRunner", "Observer", "RunSpec"]

Observer = Callable[[Tensor, Tensor, Tensor], Tensor]  # (x (R,), y (R,), heading (R,) long) -> human (R,)


class BatchRunner:
    def __init__(
        self,
        maze: Maze,
        specs: list[RunSpec],
        *,
        slots: int = 200,
        trials: int = 200,
        cap: int = 5000,
        variant: str | Variant = "default",
        device: str = "cpu",
        observer: Observer | None = None,
        dtype: torch.dtype = torch.float32,
        horizon: int | None = None,
    ):
        """`horizon`: a run ends after its trial `horizon` (its schedules still span `trials`), so its slot
        goes to the next run or idles instead of stepping trials nobody records."""
        if not specs:
            raise ValueError("BatchRunner needs at least one RunSpec")
        if slots < 1:
            raise ValueError(f"slots must be >= 1, got {slots}")
        self.specs = list(specs)
        self.trials = trials
        self.horizon = trials if horizon is None else min(horizon, trials)
        self.observer = observer
        self.engine = BatchedLearner(
            maze, min(slots, len(self.specs)), variant=variant, trials=trials, cap=cap, device=device, dtype=dtype
        )
        self.slot_spec: list[int | None] = [None] * self.engine.runs  # index into specs, None = idle
        self.next_spec = 0
        self.runs_done = 0
        self.trials_done = 0
        self.finished_models: dict[int, dict[str, torch.Tensor]] = {}  # spec index -> R_social weights
        for slot in range(self.engine.runs):
            self._fill(slot)

    @property
    def runs_total(self) -> int:
        return len(self.specs)

    @property
    def finished(self) -> bool:
        return self.runs_done == len(self.specs)

    def _fill(self, slot: int) -> None:
        if self.next_spec < len(self.specs):
            spec = self.specs[self.next_spec]
            self.engine.load_run(slot, spec.seed, spec.setting, spec.variant)
            self.slot_spec[slot] = self.next_spec
            self.next_spec += 1
        else:
            self.engine.deactivate(slot)
            self.slot_spec[slot] = None

    def advance(self, max_steps: int = 10_000) -> list[TrialRecord]:
        """Up to `max_steps` lockstep steps (fewer when every run finishes); the trials finished meanwhile."""
        engine = self.engine
        records: list[TrialRecord] = []
        for _ in range(max_steps):
            if self.finished:
                break
            pending = engine.act()
            human = None
            if self.observer is not None:
                asks = pending.in_social_cell & pending.in_window & engine.active
                if bool(asks.any()):
                    human = self.observer(engine.world.x, engine.world.y, engine.world.heading)
            learned = engine.learn(human)
            for ended in learned.ended_trials:
                spec = self.specs[self.slot_spec[ended.slot]]
                records.append(ended.record(spec.setting.name, spec.run))
                self.trials_done += 1
                if ended.trial >= self.horizon:
                    self.runs_done += 1
                    if spec.setting.learns_social_model:
                        self.finished_models[self.slot_spec[ended.slot]] = self._social_weights(ended.slot)
                    self._fill(ended.slot)
            if learned.ended_trials and self.next_spec == len(self.specs):
                self._shrink_when_mostly_idle()
        return records

    def _social_weights(self, slot: int) -> dict[str, torch.Tensor]:
        w = self.engine.weights(slot)
        return {name: torch.tensor(w[name][core.SOCIAL]) for name in ("w1", "b1", "w2", "b2")}

    def social_models(self) -> dict[int, dict[str, torch.Tensor]]:
        """R_social weights (w1 (24, 24), b1, w2, b2) of every run that learns one and is past its window
        (R_social is frozen then): spec index -> weights, for finished runs and runs still in slots."""
        models = dict(self.finished_models)
        for slot, index in enumerate(self.slot_spec):
            if (
                index is not None
                and self.specs[index].setting.learns_social_model
                and self.specs[index].setting.after_window(int(self.engine.trial[slot]))
            ):
                models[index] = self._social_weights(slot)
        return models

    def _shrink_when_mostly_idle(self) -> None:
        # With no runs left to start, a batch that is mostly idle slots would still pay for all of them:
        # the last, slowest runs (often ones locked in at the cap) then step at full-batch cost.
        busy = [slot for slot, spec in enumerate(self.slot_spec) if spec is not None]
        if busy and len(busy) <= len(self.slot_spec) // 2:
            self.engine.keep_slots(busy)
            self.slot_spec = [self.slot_spec[slot] for slot in busy]

    def state_dict(self) -> dict:
        return {
            "engine": self.engine.state_dict(),
            "slot_spec": [-1 if i is None else i for i in self.slot_spec],
            "next_spec": self.next_spec,
            "runs_done": self.runs_done,
            "trials_done": self.trials_done,
            "finished_models": {str(k): v for k, v in self.finished_models.items()},
            "specs": [_spec_key(s) for s in self.specs],
        }

    def load_state_dict(self, state: dict) -> None:
        if state["specs"] != [_spec_key(s) for s in self.specs]:
            raise ValueError("checkpoint was made for a different list of runs (settings, run numbers or seeds)")
        saved_slots = len(state["slot_spec"])
        if saved_slots != self.engine.runs:  # the saved runner had shrunk its batch
            self.engine.keep_slots(list(range(saved_slots)))
        self.engine.load_state_dict(state["engine"])
        self.slot_spec = [None if i < 0 else i for i in state["slot_spec"]]
        self.next_spec = state["next_spec"]
        self.runs_done = state["runs_done"]
        self.trials_done = state["trials_done"]
        self.finished_models = {int(k): v for k, v in state.get("finished_models", {}).items()}

    def save(self, path: str | os.PathLike) -> None:
        checkpoint.save(path, "BatchRunner", self.state_dict())

    def load(self, path: str | os.PathLike) -> None:
        """Resume from a checkpoint made by `save`; `CheckpointError` when the file is unusable or foreign."""
        try:
            self.load_state_dict(checkpoint.load(path, "BatchRunner"))
        except (KeyError, ValueError, TypeError) as e:
            raise CheckpointError(f"checkpoint {path} does not fit this runner: {e}") from e
