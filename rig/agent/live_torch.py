"""One run on the torch engine (the batched engine at R = 1), split into act and learn: what the live agent
ran before it ran the CPU engine's kernel (`rig.agent.live.LiveRun`), kept for sessions begun on it (their
checkpoints resume here, exactly) and for a CUDA `agent.device`.

Live, the agent acts, may wait (up to a second in `e` during a window) for the human to react, then
learns from that reaction:

    run = TorchLiveRun(maze, setting, seed=7)
    while not run.finished:
        step = run.act()                 # pose after the move, action, rewards, preferences, V(s), ...
        human = ...                      # -1 fear, 0 neutral / no face, +1 happy
        result = run.learn(human)        # td error, social reward; trial_record when the trial ended

Being the same engine, a LiveRun with a seed produces exactly the numbers of that seed's run in a
`BatchRunner` (same dtype). `save(path)` / `TorchLiveRun.load(path, maze)` checkpoint it exactly, in-flight
trial included; a checkpoint can be taken between steps, not between `act()` and `learn()`.
"""

from __future__ import annotations

import dataclasses
import os

import torch

from rig.agent.batched import BatchedLearner
from rig.agent.live import PendingStep, StepResult
from rig import checkpoint
from rig.checkpoint import CheckpointError
from rig.agent.variants import Variant, get_variant
from rig.settings import Setting
from rig.world.gridworld import cell_of
from rig.world.maze import Maze


class TorchLiveRun:
    def __init__(
        self,
        maze: Maze,
        setting: Setting,
        *,
        variant: str | Variant = "default",
        trials: int = 200,
        cap: int = 5000,
        seed: int = 0,
        device: str = "cpu",
        run: int = 0,
        dtype: torch.dtype = torch.float32,
    ):
        self.maze, self.setting, self.seed, self.run = maze, setting, seed, run
        self.variant = get_variant(variant)
        self.engine = BatchedLearner(maze, 1, variant=self.variant, trials=trials, cap=cap, device=device, dtype=dtype)
        self.engine.load_run(0, seed, setting)
        self._pending: PendingStep | None = None

    @property
    def trials(self) -> int:
        return self.engine.trials

    @property
    def trial(self) -> int:
        """The current trial, from 1 (trials + 1 once finished)."""
        return int(self.engine.trial[0])

    @property
    def step(self) -> int:
        """Steps taken so far in the current trial."""
        return int(self.engine.step_in_trial[0])

    @property
    def finished(self) -> bool:
        return self.trial > self.trials

    @property
    def pose(self) -> tuple[float, float, int]:
        w = self.engine.world
        return (float(w.x[0]), float(w.y[0]), int(w.heading[0]))

    def act(self) -> PendingStep:
        """Choose and apply one action; `learn()` must follow before the next `act()`."""
        if self.finished:
            raise RuntimeError(f"run finished all {self.trials} trials")
        if self._pending is not None:
            raise RuntimeError("act() called twice without learn()")
        p = self.engine.act()
        x, y, heading = self.pose
        self._pending = PendingStep(
            trial=self.trial,
            step=self.step + 1,
            x=x,
            y=y,
            heading=heading,
            cell=cell_of(x, y),
            action=int(p.action[0]),
            env_reward=float(p.env_reward[0]),
            done=bool(p.food[0]),
            in_social_cell=bool(p.in_social_cell[0]),
            in_window=bool(p.in_window[0]),
            preferences=tuple(float(v) for v in p.preferences[0]),
            value=float(p.value[0]),
        )
        return self._pending

    def learn(self, human: float = 0.0, extra_reward: float = 0.0) -> StepResult:
        """Train on the pending transition. `human` in {-1, 0, +1} counts only in `e` inside the window."""
        if self._pending is None:
            raise RuntimeError("learn() called without act()")
        engine = self.engine
        next_value = float(engine.pending.next_value[0])
        dt, dev = engine.dtype, engine.device
        learned = engine.learn(
            torch.tensor([human], dtype=dt, device=dev), torch.tensor([extra_reward], dtype=dt, device=dev)
        )
        pending, self._pending = self._pending, None
        ended = learned.ended_trials
        record = ended[0].record(self.setting.name, self.run) if ended else None
        return StepResult(
            value=pending.value,
            next_value=next_value,
            target=float(learned.target[0]),
            td_error=float(learned.td_error[0]),
            social_reward=float(learned.social_reward[0]),
            trial_record=record,
        )

    def set_meta(self, beta_scale: float = 1.0, lr_scale: float = 1.0) -> None:
        """Multipliers on this run's Boltzmann beta and MLP learning rate (the emotion model's hooks)."""
        self.engine.beta_scale[0] = beta_scale
        self.engine.lr_scale[0] = lr_scale

    def weights(self) -> dict:
        return self.engine.weights(0)

    # --- checkpoints ----------------------------------------------------------------------------------

    def state_dict(self) -> dict:
        if self._pending is not None:
            raise RuntimeError("state_dict() between act() and learn(); checkpoint after learn()")
        s = self.setting
        return {
            "engine": self.engine.state_dict(),
            "seed": self.seed,
            "run": self.run,
            "setting": s.as_dict(),
            "variant": dataclasses.asdict(self.variant),
            "device": str(self.engine.device),
            "dtype": str(self.engine.dtype),
        }

    def load_state_dict(self, d: dict) -> None:
        self.engine.load_state_dict(d["engine"])
        self.seed, self.run = d["seed"], d["run"]
        self._pending = None

    def save(self, path: str | os.PathLike) -> None:
        checkpoint.save(path, "LiveRun", self.state_dict())

    @classmethod
    def load(cls, path: str | os.PathLike, maze: Maze, device: str | None = None) -> TorchLiveRun:
        """A LiveRun restored from `save(path)`: it continues exactly where the saved one stopped."""
        d = checkpoint.load(path, "LiveRun")
        try:
            setting = Setting.from_dict(d["setting"])
            config = d["engine"]["config"]
            dtype = {"torch.float32": torch.float32, "torch.float64": torch.float64}[d["dtype"]]
            run = cls(
                maze,
                setting,
                variant=Variant(**d["variant"]),
                trials=config["trials"],
                cap=config["cap"],
                seed=d["seed"],
                device=device or d["device"],
                run=d["run"],
                dtype=dtype,
            )
            run.load_state_dict(d)
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"checkpoint {path} does not hold a usable LiveRun: {e}") from e
        return run
