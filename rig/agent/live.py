"""One run for the live agent process, on the CPU engine's kernel, one step split into act and learn.

Live, the agent acts, may wait (up to a second in `e` during a window) for the human to react, then
learns from that reaction:

    run = LiveRun(maze, setting, seed=7)
    while not run.finished:
        step = run.act()                 # pose after the move, action, rewards, preferences, V(s), ...
        human = ...                      # -1 fear, 0 neutral / no face, +1 happy
        result = run.learn(human)        # td error, social reward; trial_record when the trial ended

The step is the kernel's own (`rig.agent.cpu_kernel._act` / `_learn`, the halves of the batch loop), in
float64, so a LiveRun with a seed and a sequence of readings produces exactly the trial rows of that
seed's run in a `CpuRunner` given the same readings, and the reference learner's numbers to rounding. The
emotion model's hooks: `extra_reward` in `learn`, and `set_meta(beta_scale, lr_scale)`.

`save(path)` / `LiveRun.load(path, maze)` checkpoint it exactly, in-flight trial included; a checkpoint can
be taken between steps, not between `act()` and `learn()`. A checkpoint written by the torch engine's live
run (every session begun before the live agent ran the kernel, float32) resumes on that engine
(`rig.agent.live_torch.TorchLiveRun`), so its numbers go on exactly as they would have; an `agent.device`
other than cpu runs the torch engine too. The kernel runs on the calling thread only (no parallel region),
so any number of threads may each step their own LiveRun.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass


from rig import checkpoint
from rig.agent import core
from rig.agent.variants import Variant, get_variant
from rig.checkpoint import CheckpointError
from rig.messages import TrialRecord
from rig.settings import Setting
from rig.world.gridworld import cell_of
from rig.world.maze import Maze


@dataclass(frozen=True)
class PendingStep:
    """An action taken, waiting for `learn()`. `trial` from 1; `step` from 1 within the trial."""

    trial: int
    step: int
    x: float  # pose after the move
    y: float
    heading: int
    cell: tuple[int, int]
    action: int
    env_reward: float
    done: bool  # the food was reached: the trial ends with this step
    in_social_cell: bool
    in_window: bool
    preferences: tuple[float, ...]  # P_a(s), 5 values
    value: float  # V(s)


@dataclass(frozen=True)
class StepResult:
    value: float  # V(s)
    next_value: float  # V(s'), before learning (0 used in the target when s' ends the trial)
    target: float
    td_error: float  # target - V(s)
    social_reward: float  # the social part of the learning reward applied this step
    trial_record: TrialRecord | None  # set when this step ended the trial (food or cap)


KERNEL_FORMAT = "cpu-kernel"  # `state_dict()["format"]`; a state without it is the torch engine's


class LiveRun:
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
    ):
        self.maze, self.setting, self.seed, self.run = maze, setting, seed, run
        self.variant = get_variant(variant)
        self._args = dict(variant=self.variant, trials=trials, cap=cap, seed=seed, run=run)
        self._torch = None  # the torch engine's LiveRun, for torch checkpoints and CUDA
        self._pending = None
        if device != "cpu":
            self._use_torch(device, "float32")
            return
        from rig.agent import cpu_kernel as K
        from rig.agent.cpu_engine import CpuRunner
        from rig.agent.specs import RunSpec

        self._K = K
        self.runner = CpuRunner(
            maze, [RunSpec(setting, run, seed)], trials=trials, cap=cap, variant=self.variant, threads=1
        )
        self._bind()

    def _use_torch(self, device: str, dtype: str) -> None:
        from rig.agent.live_torch import TorchLiveRun
        import torch

        dtypes = {"torch.float32": torch.float32, "torch.float64": torch.float64, "float32": torch.float32}
        self._torch = TorchLiveRun(self.maze, self.setting, device=device, dtype=dtypes[dtype], **self._args)

    def _bind(self) -> None:
        """Tie the kernel's argument tuples to the runner's arrays (again after a load replaced them), and
        start from s at the run's pose."""
        K, r, t = self._K, self.runner, self.runner.tables
        self._state = (
            r.w1,
            r.b1,
            r.w2,
            r.b2,
            r.tw1,
            r.tb1,
            r.tw2,
            r.tb2,
            r.ptw1,
            r.ptb1,
            r.ptw2,
            r.ptb2,
            r.fstate,
            r.istate,
            r.params,
            r.pstate,
            r.credit_s,
            r.credit_a,
        )
        self._world = (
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
        )
        self._scratch = K.new_scratch(r.w1)
        self._clip = float(r.params[0, K.P_CLIP])
        K._begin(0, self._state, self._world, self._scratch)

    @property
    def engine(self):
        """The torch engine (`BatchedLearner`) where this run is on it; AttributeError on the kernel."""
        if self._torch is None:
            raise AttributeError("this LiveRun runs on the CPU kernel (see .runner), not the torch engine")
        return self._torch.engine

    @property
    def on_torch(self) -> bool:
        return self._torch is not None

    @property
    def trials(self) -> int:
        return self._torch.trials if self._torch else self.runner.trials

    @property
    def trial(self) -> int:
        """The current trial, from 1 (trials + 1 once finished)."""
        return self._torch.trial if self._torch else int(self.runner.istate[0, self._K.I_TRIAL])

    @property
    def step(self) -> int:
        """Steps taken so far in the current trial."""
        return self._torch.step if self._torch else int(self.runner.istate[0, self._K.I_STEP])

    @property
    def finished(self) -> bool:
        return self.trial > self.trials

    @property
    def pose(self) -> tuple[float, float, int]:
        if self._torch:
            return self._torch.pose
        r, K = self.runner, self._K
        return (float(r.fstate[0, K.F_X]), float(r.fstate[0, K.F_Y]), int(r.istate[0, K.I_HEADING]))

    def act(self) -> PendingStep:
        """Choose and apply one action; `learn()` must follow before the next `act()`."""
        if self._torch:
            return self._torch.act()
        if self.finished:
            raise RuntimeError(f"run finished all {self.trials} trials")
        if self._pending is not None:
            raise RuntimeError("act() called twice without learn()")
        K = self._K
        took = K._act(0, self._state, self._world, self._scratch, self.runner.trials)
        action, food, env_reward, _, trial, _, in_window, in_social_cell, _ = took
        out = self._scratch[6].tolist()  # (Python floats: the same doubles, a tenth of the cost of numpy's)
        clip = self._clip
        # P_a(s) before any look-ahead bias, as the torch engine reports it
        preferences = [out[core.Q.start + a] + out[core.N.start + a] for a in range(core.ACTIONS)]
        if clip > 0:
            preferences = [min(max(v, -clip), clip) for v in preferences]
        fstate, istate = self.runner.fstate[0].tolist(), self.runner.istate[0].tolist()
        x, y, heading = fstate[K.F_X], fstate[K.F_Y], istate[K.I_HEADING]
        self._pending = (
            took,
            PendingStep(
                trial=int(trial),
                step=istate[K.I_STEP],
                x=x,
                y=y,
                heading=heading,
                cell=cell_of(x, y),
                action=int(action),
                env_reward=float(env_reward),
                done=bool(food),
                in_social_cell=bool(in_social_cell),
                in_window=bool(in_window),
                preferences=tuple(preferences),
                value=out[core.V],
            ),
        )
        return self._pending[1]

    def learn(self, human: float = 0.0, extra_reward: float = 0.0) -> StepResult:
        """Train on the pending transition. `human` in {-1, 0, +1} counts only in `e` inside the window;
        `extra_reward` is added to the learning reward."""
        if self._torch:
            return self._torch.learn(human, extra_reward)
        if self._pending is None:
            raise RuntimeError("learn() called without act()")
        K, r = self._K, self.runner
        (action, food, env_reward, _, trial, lr, in_window, in_social_cell, after_window), pending = self._pending
        records, target, delta, social_reward, next_value = K._learn(
            0,
            self._state,
            self._world,
            self._scratch,
            r.trials,
            r.cap,
            action,
            food,
            env_reward,
            trial,
            lr,
            in_window,
            in_social_cell,
            after_window,
            float(human),
            float(extra_reward),
            r._rec_i,
            r._rec_f,
            0,
        )
        self._pending = None
        record = None
        if records:
            trial, steps, capped, events = (int(v) for v in r._rec_i[0, 0])
            record = TrialRecord(
                setting=self.setting.name,
                run=self.run,
                trial=trial,
                steps=steps,
                capped=bool(capped),
                env_reward=float(r._rec_f[0, 0, K.R_ENV]),
                social_reward=float(r._rec_f[0, 0, K.R_SOCIAL_REWARD]),
                social_events=events,
            )
        return StepResult(
            value=pending.value,
            next_value=float(next_value),
            target=float(target),
            td_error=float(delta),
            social_reward=float(social_reward),
            trial_record=record,
        )

    def set_meta(self, beta_scale: float = 1.0, lr_scale: float = 1.0) -> None:
        """Multipliers on this run's Boltzmann beta and MLP learning rate (the emotion model's hooks)."""
        if self._torch:
            self._torch.set_meta(beta_scale, lr_scale)
            return
        self.runner.params[0, self._K.P_BETA_SCALE] = beta_scale
        self.runner.params[0, self._K.P_LR_SCALE] = lr_scale

    def weights(self) -> dict:
        return self._torch.weights() if self._torch else self.runner.weights(0)

    # --- checkpoints ----------------------------------------------------------------------------------

    def state_dict(self) -> dict:
        if self._torch:
            return self._torch.state_dict()
        if self._pending is not None:
            raise RuntimeError("state_dict() between act() and learn(); checkpoint after learn()")
        return {
            "format": KERNEL_FORMAT,
            "kernel": self.runner.state_dict(),
            "seed": self.seed,
            "run": self.run,
            "setting": self.setting.as_dict(),
            "variant": dataclasses.asdict(self.variant),
        }

    def load_state_dict(self, d: dict) -> None:
        """Restore `state_dict()` output (or a torch-engine LiveRun's, which moves this run onto that engine)."""
        if d.get("format") != KERNEL_FORMAT:  # the torch engine's: every live checkpoint before the kernel
            if self._torch is None:
                self._use_torch("cpu", d["dtype"])  # KeyError without one: not a LiveRun state
            self._torch.load_state_dict(d)
            self.seed, self.run = self._torch.seed, self._torch.run
            return
        if self._torch is not None:
            raise ValueError("a CPU-kernel checkpoint cannot resume on the torch engine (agent.device must be cpu)")
        self.runner.load_state_dict(d["kernel"])
        self.seed, self.run = d["seed"], d["run"]
        self._pending = None
        self._bind()

    def save(self, path: str | os.PathLike) -> None:
        checkpoint.save(path, "LiveRun", self.state_dict())

    @classmethod
    def load(cls, path: str | os.PathLike, maze: Maze, device: str = "cpu") -> LiveRun:
        """A LiveRun restored from `save(path)` (either engine's): it continues exactly where it stopped."""
        d = checkpoint.load(path, "LiveRun")
        try:
            setting = Setting.from_dict(d["setting"])
            config = d["kernel" if d.get("format") == KERNEL_FORMAT else "engine"]["config"]
            run = cls(
                maze,
                setting,
                variant=Variant(**d["variant"]),
                trials=config["trials"],
                cap=config["cap"],
                seed=d["seed"],
                device=device,
                run=d["run"],
            )
            run.load_state_dict(d)
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise CheckpointError(f"checkpoint {path} does not hold a usable LiveRun: {e}") from e
        return run


def live_for_session(cfg, info, maze: Maze, setting: Setting) -> LiveRun:
    """The learner the live agent runs for a session (`rig.session.SessionInfo`) on `cfg`'s device (a
    RigConfig): what its checkpoints must fit (the agent's resume and `earl sessions check` build it alike;
    the agent resumes only sessions whose variant, trials and cap are its config's)."""
    return LiveRun(
        maze,
        setting,
        variant=info.variant,
        trials=info.trials,
        cap=info.cap,
        seed=info.seed,
        device=cfg.agent.device,
        run=info.run,
    )
