"""The learner of `rig.agent.reference`, for R runs in lockstep, as a handful of batched torch ops a step.

Layout: the 12 nets of a run (V, Q_0..4, N_0..4, R_social) are stacked into one hidden layer, so the
weights of all runs are w1t (R, 24, 288) (input-major: the batched row-vector times matrix that this makes
is about twice as fast on CPU as the hidden-major matrix times vector), b1 (R, 288), w2 (R, 12, 24),
b2 (R, 12). One batched matmul a
step computes every net's pre-activation on s'; all other forward passes are rank-1 corrections:
an SGD step on input x changes the pre-activations on any input y by -d * (x . y + 1), where d is the
hidden-layer error, so training on s and then on s' (compensation) needs no new matmul, and the
pre-activations on s for the next step come for free. Both SGD updates of a step are merged into one
rank-2 `baddbmm_` on w1. Gradients are written by hand (no autograd).

Per-run state (each run at its own trial, with its own schedules, setting, seed and counters) lives in
(R,) tensors; `load_run(slot, seed, setting)` puts a fresh run into a slot, so a runner can keep the batch
full. The caller supplies `human` in {-1, 0, +1} per run between `act()` and `learn()`.
Hooks for the emotion model: `extra_reward` per run in `learn`, and `beta_scale` / `lr_scale` tensors.

The social channels of each slot's setting (feedback "reward" / "policy"; a learned model used as
"reward", "shaping", "bias" or "none"; see `rig.agent.reference` for the equations) are per-slot tensors,
so one batch can hold every arm of an experiment.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from rig.agent import core
from rig.config import ConfigError
from rig.agent.specs import torch_engine_refusal
from rig.agent.variants import Variant, get_variant, stored_variant
from rig.settings import MODEL_USE, Setting
from rig.world.batched_world import BatchedWorld
from rig.world.gridworld import PAD
from rig.world.maze import Maze
from rig.messages import TrialRecord

NH = core.NETS * core.HIDDEN
SOCIAL_COLUMNS = slice(core.SOCIAL * core.HIDDEN, (core.SOCIAL + 1) * core.HIDDEN)  # R_social's hidden units
UNIFORM_BLOCK = 256  # action uniforms are hashed this many steps ahead at once


def _hash32_torch(x: torch.Tensor) -> torch.Tensor:
    # Same as core._hash32_np on int64 tensors; a product past 2**63 wraps, and its low 32 bits stay right.
    x = x & core._MASK32
    x = x ^ (x >> 16)
    x = (x * 0x7FEB352D) & core._MASK32
    x = x ^ (x >> 15)
    x = (x * 0x846CA68B) & core._MASK32
    return x ^ (x >> 16)


def action_uniforms(keys: torch.Tensor, counters: torch.Tensor) -> torch.Tensor:
    """Batched `core.action_uniform`: keys, counters (R,) int64 -> (R,) float64."""
    h = _hash32_torch(_hash32_torch(counters) ^ keys)
    return (h >> 8).to(torch.float64) * 2.0**-24


@dataclass
class Pending:
    """What `act()` did, per run ((R,) tensors), waiting for `learn()`."""

    action: torch.Tensor  # long
    env_reward: torch.Tensor  # float64
    food: torch.Tensor  # bool: s' ends the trial
    in_social_cell: torch.Tensor  # bool: s' lies in a social cell
    in_window: torch.Tensor  # bool: the run's current trial is inside its setting's window
    preferences: torch.Tensor  # (R, 5) P_a(s) used for the choice
    value: torch.Tensor  # V(s)
    next_value: torch.Tensor  # V(s') before learning


class EndedTrial(NamedTuple):
    """A trial that ended in `learn()`, in the slot that ran it (which run that is, the caller knows)."""

    slot: int
    trial: int  # from 1
    steps: int
    capped: bool
    env_reward: float
    social_reward: float
    social_events: int

    def record(self, setting: str, run: int) -> TrialRecord:
        return TrialRecord(
            setting=setting,
            run=run,
            trial=self.trial,
            steps=self.steps,
            capped=self.capped,
            env_reward=self.env_reward,
            social_reward=self.social_reward,
            social_events=self.social_events,
        )


@dataclass
class Learned:
    """What `learn()` did, per run."""

    target: torch.Tensor
    td_error: torch.Tensor  # T - V(s)
    social_reward: torch.Tensor  # the social part of the learning reward
    ended: torch.Tensor  # bool: the trial ended with this step (food or cap)
    ended_trials: list[EndedTrial]  # of the active slots


class BatchedLearner:
    def __init__(
        self,
        maze: Maze,
        runs: int,
        *,
        variant: str | Variant = "default",
        trials: int = 200,
        cap: int = 5000,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        threads: int | None = 1,
    ):
        # The ops here are small: more than one intra-op thread mostly waits on the others, and on a
        # shared 2-core machine a busy neighbour makes OpenMP spin-waits ten times slower. `threads` sets
        # torch's (process-wide) intra-op thread count; None leaves it alone.
        if threads is not None and torch.get_num_threads() != threads:
            torch.set_num_threads(threads)
        self.maze, self.runs, self.trials, self.cap = maze, runs, trials, cap
        self.variant = get_variant(variant)
        self.device, self.dtype = torch.device(device), dtype
        R, dev = runs, self.device
        fl = dict(dtype=dtype, device=dev)
        self.world = BatchedWorld(maze, R, dev)
        social = np.zeros((maze.height + 2 * PAD, maze.width + 2 * PAD), dtype=bool)
        for i, j in maze.social:
            social[j + PAD, i + PAD] = True
        self.social_table = torch.tensor(social.reshape(-1), device=dev)
        self.w1t = torch.zeros(R, core.INPUTS, NH, **fl)
        self.b1 = torch.zeros(R, NH, **fl)
        self.w2 = torch.zeros(R, core.NETS, core.HIDDEN, **fl)
        self.b2 = torch.zeros(R, core.NETS, **fl)
        long = dict(dtype=torch.long, device=dev)
        self.key = torch.zeros(R, **long)
        self.counter = torch.zeros(R, **long)
        self.trial = torch.ones(R, **long)  # from 1
        self.step_in_trial = torch.zeros(R, **long)
        self.magnitude = torch.zeros(R, **fl)
        self.window_first = torch.zeros(R, **long)
        self.window_last = torch.full((R,), -1, **long)  # an empty window
        self.learns_social = torch.zeros(R, dtype=torch.bool, device=dev)
        # Channels of each slot's setting (`Setting.feedback`, `model_use`, `bias_gain`, `model_training`).
        self.policy_feedback = torch.zeros(R, dtype=torch.bool, device=dev)
        self.model_use = torch.zeros(R, **long)  # the index of Setting.model_use in rig.settings.MODEL_USE
        self.bias_gain = torch.zeros(R, **fl)
        self.train_everywhere = torch.ones(R, dtype=torch.bool, device=dev)
        self.active = torch.zeros(R, dtype=torch.bool, device=dev)
        self.beta_scale = torch.ones(R, **fl)
        self.lr_scale = torch.ones(R, **fl)
        self.env_total = torch.zeros(R, dtype=torch.float64, device=dev)
        self.social_total = torch.zeros(R, dtype=torch.float64, device=dev)
        self.social_events = torch.zeros(R, **long)
        self.start_percept = self.world.percept(dtype)[0].clone()
        self.s = self.start_percept.expand(R, -1).clone()
        self.z = torch.zeros(R, NH, **fl)
        # Variant switches per slot, so that one batch can compare variants (`load_run(..., variant=)`).
        self.rate_table = torch.zeros(R, core.ACTIONS, core.NETS, **fl)
        self.goal_table = torch.zeros(R, core.ACTIONS, core.NETS, **fl)
        self.keep_table = torch.zeros(R, core.ACTIONS, core.NETS, **fl)  # actor-critic nets: goal = X(s) + G*delta
        self.clip = torch.full((R,), float("inf"), **fl)
        self.compensation = torch.zeros(R, **fl)
        self.beta_gain = torch.ones(R, **fl)
        self.beta_end = torch.full((R,), core.BETA_END, **fl)  # the schedules' last values (variant)
        self.lr_end = torch.full((R,), core.LR_END, **fl)
        self.input_scale = torch.ones(R, **fl)  # variant.centre_inputs: percept p -> 2p - 1
        self.input_shift = torch.zeros(R, **fl)
        # TD(lambda) for V (variant.value_trace): per-slot gamma*lambda, V's step scale (0 = off), traces.
        self.trace_decay = torch.zeros(R, **fl)
        self.trace_scale = torch.zeros(R, **fl)
        self.trace_w1 = torch.zeros(R, core.INPUTS, core.HIDDEN, **fl)  # input-major, as w1t
        self.trace_b1 = torch.zeros(R, core.HIDDEN, **fl)
        self.trace_w2 = torch.zeros(R, core.HIDDEN, **fl)
        self.trace_b2 = torch.zeros(R, **fl)
        # Lambda-returns for Q and N (variant.preference_trace): per-slot gamma*lambda, trace-step scale, and
        # the traces of the 10 nets Q_0..4, N_0..4 (stack columns HIDDEN .. 11*HIDDEN).
        PH = 2 * core.ACTIONS * core.HIDDEN
        self.ptrace_decay = torch.zeros(R, **fl)
        self.ptrace_scale = torch.zeros(R, **fl)
        self.ptrace_w1 = torch.zeros(R, core.INPUTS, PH, **fl)
        self.ptrace_b1 = torch.zeros(R, PH, **fl)
        self.ptrace_w2 = torch.zeros(R, 2 * core.ACTIONS, core.HIDDEN, **fl)
        self.ptrace_b2 = torch.zeros(R, 2 * core.ACTIONS, **fl)
        self.ptrace_sign = torch.tensor([1.0] * core.ACTIONS + [-1.0] * core.ACTIONS, **fl)
        self.slot_variant: list[Variant] = [self.variant] * R
        for slot in range(R):
            self._set_variant(slot, self.variant)
        self.slots = torch.arange(R, device=dev)
        self.beta_schedule = torch.zeros(R, **fl)
        self.lr_schedule = torch.zeros(R, **fl)
        self._update_schedules()
        self.uniforms = torch.zeros(R, UNIFORM_BLOCK, **fl)
        self.uniform_column = UNIFORM_BLOCK  # refill on the first act()
        self.pending: Pending | None = None
        self._pending_next: tuple | None = None

    def _set_variant(self, slot: int, variant: Variant) -> None:
        """Per action taken (5, 12): each net's learning-rate multiplier, and its target as a multiple of T;
        the preference clip (inf = off) and whether compensation runs."""
        rate = np.zeros((core.ACTIONS, core.NETS))
        goal = np.zeros((core.ACTIONS, core.NETS))
        keep = np.zeros((core.ACTIONS, core.NETS))
        decay = variant.untrained_decay
        for a in range(core.ACTIONS):
            taken = np.eye(core.ACTIONS)[a]
            rate[a, core.V] = variant.value_lr_scale if variant.value_trace == 0 else 0.0  # else via the trace
            rate[a, core.Q] = taken + decay * (1 - taken)
            rate[a, core.N] = (1 - taken) + decay * taken
            goal[a, core.V] = 1.0
            goal[a, core.Q] = taken
            goal[a, core.N] = -(1 - taken)
            if variant.actor_critic:
                keep[a, core.Q] = taken
                keep[a, core.N] = 1 - taken
        self.rate_table[slot] = torch.tensor(rate, dtype=self.dtype)
        self.goal_table[slot] = torch.tensor(goal, dtype=self.dtype)
        self.keep_table[slot] = torch.tensor(keep, dtype=self.dtype)
        self.clip[slot] = variant.preference_clip if variant.preference_clip > 0 else float("inf")
        self.compensation[slot] = float(variant.compensation)
        self.beta_gain[slot] = variant.beta_gain
        self.beta_end[slot], self.lr_end[slot] = variant.beta_end, variant.lr_end
        self.input_scale[slot] = 2.0 if variant.centre_inputs else 1.0
        self.input_shift[slot] = -1.0 if variant.centre_inputs else 0.0
        self.trace_decay[slot] = core.GAMMA * variant.value_trace
        self.trace_scale[slot] = variant.value_lr_scale if variant.value_trace > 0 else 0.0
        self.ptrace_decay[slot] = core.GAMMA * variant.preference_trace
        self.ptrace_scale[slot] = variant.preference_trace_scale if variant.preference_trace > 0 else 0.0
        self.slot_variant[slot] = variant
        self._refresh_flags()

    # --- runs in slots -------------------------------------------------------------------------------

    def _update_schedules(self) -> None:
        # Beta and learning rate change only when a trial ends: computed then, not every step.
        t = (self.trial - 1).to(self.dtype)
        self.beta_schedule = core.beta_at(t, self.trials, self.beta_end) * self.beta_gain
        self.lr_schedule = core.learning_rate_at(t, self.trials, self.lr_end) * self.active.to(self.dtype)

    def _refill_uniforms(self) -> None:
        # Column c holds the uniform for step counter + (c - uniform_column) of each run.
        ahead = torch.arange(UNIFORM_BLOCK, device=self.device)
        self.uniforms = action_uniforms(self.key[:, None], self.counter[:, None] + ahead).to(self.dtype)
        self.uniform_column = 0

    def _refresh_flags(self) -> None:
        # Skip whole blocks of work when no slot needs them.
        self.any_compensation = any(v.compensation for v in self.slot_variant)
        self.clip_any = any(v.preference_clip > 0 for v in self.slot_variant)
        self.actor_critic_any = any(v.actor_critic for v in self.slot_variant)
        self.trace_any = any(v.value_trace > 0 for v in self.slot_variant)
        self.centre_any = any(v.centre_inputs for v in self.slot_variant)
        self.ptrace_any = any(v.preference_trace > 0 for v in self.slot_variant)
        uses = self.learns_social & self.active
        self.policy_any = bool(self.policy_feedback.any())
        self.shaping_any = bool((uses & (self.model_use == MODEL_USE.index("shaping"))).any())
        self.bias_any = bool((uses & (self.model_use == MODEL_USE.index("bias"))).any())

    refusal = staticmethod(torch_engine_refusal)  # why this engine cannot run a setting; None when it can

    def load_run(self, slot: int, seed: int, setting: Setting, variant: str | Variant | None = None) -> None:
        """Start a fresh run (initial weights and action stream from `seed`) in `slot`; `variant` (default:
        the engine's) may differ per slot. A setting with feedback "credit" is refused (`ConfigError`): its
        credit assignment is implemented in the reference learner and the CPU engine only."""
        why = self.refusal(setting)
        if why is not None:
            raise ConfigError(why)
        self._set_variant(slot, self.variant if variant is None else get_variant(variant))
        w = core.initial_weights(seed)
        fl = dict(dtype=self.dtype, device=self.device)
        self.w1t[slot] = torch.tensor(w["w1"].reshape(NH, core.INPUTS).T, **fl)
        self.b1[slot] = torch.tensor(w["b1"].reshape(NH), **fl)
        self.w2[slot] = torch.tensor(w["w2"], **fl)
        self.b2[slot] = torch.tensor(w["b2"], **fl)
        self.key[slot] = core.seed_key(seed)
        self.counter[slot] = 0
        self.trial[slot] = 1
        self.step_in_trial[slot] = 0
        self.magnitude[slot] = setting.magnitude
        first, last = setting.window if setting.window is not None else (0, -1)
        self.window_first[slot], self.window_last[slot] = first, last
        self.learns_social[slot] = setting.learns_social_model
        self.policy_feedback[slot] = setting.feedback == "policy"
        self.model_use[slot] = MODEL_USE.index(setting.model_use)
        self.bias_gain[slot] = setting.bias_gain
        self.train_everywhere[slot] = setting.model_training == "window"
        self.active[slot] = True
        self.beta_scale[slot] = 1.0
        self.lr_scale[slot] = 1.0
        self.env_total[slot] = self.social_total[slot] = 0.0
        self.social_events[slot] = 0
        mask = torch.zeros(self.runs, dtype=torch.bool, device=self.device)
        mask[slot] = True
        self._clear_traces(slot)
        self._refresh_flags()
        self.world.reset(mask)
        self.s[slot] = self.start_percept * self.input_scale[slot] + self.input_shift[slot]
        self.z[slot] = self.s[slot] @ self.w1t[slot] + self.b1[slot]
        self._update_schedules()
        if self.uniform_column < UNIFORM_BLOCK:
            ahead = torch.arange(UNIFORM_BLOCK - self.uniform_column, device=self.device)
            self.uniforms[slot, self.uniform_column :] = action_uniforms(self.key[slot].expand(len(ahead)), ahead).to(
                self.dtype
            )

    def deactivate(self, slot: int) -> None:
        """A slot with no run: it keeps stepping (the batch stays one shape) but learns nothing."""
        self.active[slot] = False
        self._refresh_flags()
        self._update_schedules()

    def outputs(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(hidden (R, 12, 24), outputs (R, 12)) of all nets from pre-activations (R, 288)."""
        hidden = torch.sigmoid(z).view(self.runs, core.NETS, core.HIDDEN)
        return hidden, (hidden * self.w2).sum(dim=2) + self.b2

    # --- one step: act, then learn ---------------------------------------------------------------------

    def act(self) -> Pending:
        """Choose and apply one action per run; the transition waits for `learn()`."""
        beta = self.beta_schedule * self.beta_scale
        hidden, out = self.outputs(self.z)
        preferences = out[:, core.Q] + out[:, core.N]
        if self.clip_any:
            preferences = torch.maximum(torch.minimum(preferences, self.clip[:, None]), -self.clip[:, None])
        choice = preferences
        if self.bias_any:
            # model_use "bias" after the window: P_a + k * R_social(s'_a), s'_a one step ahead.
            biased = self.learns_social & (self.model_use == MODEL_USE.index("bias")) & (self.trial > self.window_last)
            if bool(biased.any()):
                ahead = self.world.look_ahead(self.dtype)
                if self.centre_any:
                    ahead = ahead * self.input_scale[:, None, None] + self.input_shift[:, None, None]
                z_ahead = torch.baddbmm(self.b1[:, None, SOCIAL_COLUMNS], ahead, self.w1t[:, :, SOCIAL_COLUMNS])
                social_ahead = (torch.sigmoid(z_ahead) * self.w2[:, None, core.SOCIAL]).sum(dim=2) + self.b2[
                    :, core.SOCIAL, None
                ]
                choice = preferences + torch.where(biased[:, None], self.bias_gain[:, None] * social_ahead, 0.0)
        logits = beta[:, None] * choice
        weights = torch.exp(logits - logits.max(dim=1, keepdim=True).values)
        cumulative = torch.cumsum(weights, dim=1)
        if self.uniform_column == UNIFORM_BLOCK:
            self._refill_uniforms()
        u = self.uniforms[:, self.uniform_column]
        action = (cumulative[:, :-1] <= (u * cumulative[:, -1])[:, None]).sum(dim=1).clamp(max=core.ACTIONS - 1)
        env_reward, food = self.world.step(action)
        s_next = self.world.percept(self.dtype)
        if self.centre_any:
            s_next = s_next * self.input_scale[:, None] + self.input_shift[:, None]
        z_next = torch.baddbmm(self.b1.unsqueeze(1), s_next.unsqueeze(1), self.w1t).squeeze(1)
        hidden_next, out_next = self.outputs(z_next)
        in_social = self.social_table[self.world.padded_cell_index()]
        in_window = (self.trial >= self.window_first) & (self.trial <= self.window_last)
        self.pending = Pending(
            action, env_reward, food, in_social, in_window, preferences, out[:, core.V], out_next[:, core.V]
        )
        self._pending_next = (hidden, out, s_next, z_next, hidden_next, out_next)
        return self.pending

    def learn(self, human: torch.Tensor | None = None, extra_reward: torch.Tensor | None = None) -> Learned:
        """Train on the pending transitions. `human` (R,) in {-1, 0, +1}; `extra_reward` (R,) is added to r."""
        p = self.pending
        if p is None:
            raise RuntimeError("learn() called without a pending act()")
        hidden, out, s_next, z_next, hidden_next, out_next = self._pending_next
        self.pending = self._pending_next = None
        dt, R = self.dtype, self.runs

        # Social feedback only in `e` inside the window, through the slot's channels (rig.agent.reference).
        if human is None:
            r_human = torch.zeros(R, dtype=dt, device=self.device)
        else:
            r_human = torch.where(p.in_social_cell & p.in_window, self.magnitude * human.to(dt), 0.0)
        after_window = self.learns_social & (self.trial > self.window_last)
        model_reward = after_window & (self.model_use == MODEL_USE.index("reward"))
        social_reward = torch.where(model_reward, out_next[:, core.SOCIAL], r_human)  # as recorded
        into_r = torch.where(self.policy_feedback & ~model_reward, 0.0, social_reward)
        r = p.env_reward.to(dt) + into_r
        if extra_reward is not None:
            r = r + extra_reward.to(dt)
        v_next = torch.where(p.food, 0.0, out_next[:, core.V])
        target = torch.minimum(
            torch.maximum(r + core.GAMMA * v_next, torch.minimum(r, v_next)), torch.maximum(r, v_next)
        )
        if self.shaping_any:
            shaping = after_window & (self.model_use == MODEL_USE.index("shaping"))
            phi_next = torch.where(p.food, 0.0, out_next[:, core.SOCIAL])
            shaped = core.GAMMA * phi_next - out[:, core.SOCIAL]
            target = torch.where(shaping, target + shaped, target)
            social_reward = torch.where(shaping, shaped, social_reward)

        # Which nets learn, toward what, at which rate (R, 12).
        lr = self.lr_schedule * self.lr_scale
        rate = lr[:, None] * self.rate_table[self.slots, p.action]
        sign = self.goal_table[self.slots, p.action]
        goal = target[:, None] * sign
        if self.actor_critic_any:
            keep = self.keep_table[self.slots, p.action]
            delta = (target - out[:, core.V])[:, None]
            goal = goal + keep * (out + sign * delta - goal)
        if self.policy_any:  # feedback "policy": Q_a <- (its target) + r_human, for the taken action only
            goal[self.slots, core.Q.start + p.action] += torch.where(self.policy_feedback, r_human, 0.0)

        # First SGD step, on s (gradients with the weights before the step).
        if self.ptrace_any:
            pnets = slice(core.Q.start, core.N.stop)
            p_hidden_grad = self.w2[:, pnets] * hidden[:, pnets] * (1.0 - hidden[:, pnets])
        e1 = rate * (out - goal)
        d1 = (e1[:, :, None] * self.w2 * hidden * (1.0 - hidden)).reshape(R, NH)
        self.w2 -= e1[:, :, None] * hidden
        self.b2 -= e1
        z_next = z_next - d1 * ((self.s * s_next).sum(dim=1, keepdim=True) + 1.0)

        # Second SGD step, on s': compensation toward the recorded X(s'), and R_social toward r_human.
        learns_now = self.learns_social & p.in_window & (self.train_everywhere | p.in_social_cell)
        if self.any_compensation or bool(learns_now.any()):
            rate2 = rate * self.compensation[:, None]
            rate2[:, core.SOCIAL] = torch.where(learns_now, lr, 0.0)
            goal2 = out_next.clone()
            goal2[:, core.SOCIAL] = r_human
            hidden2, out2 = self.outputs(z_next)
            e2 = rate2 * (out2 - goal2)
            d2 = (e2[:, :, None] * self.w2 * hidden2 * (1.0 - hidden2)).reshape(R, NH)
            self.w2 -= e2[:, :, None] * hidden2
            self.b2 -= e2
            self.b1 -= d1 + d2
            self.w1t.baddbmm_(torch.stack((self.s, s_next), dim=2), torch.stack((d1, d2), dim=1), alpha=-1.0)
            z_next = z_next - d2 * ((s_next * s_next).sum(dim=1, keepdim=True) + 1.0)
        else:
            self.b1 -= d1
            self.w1t.addcmul_(self.s.unsqueeze(2), d1.unsqueeze(1), value=-1.0)

        if self.trace_any:
            z_next = self._trace_value_update(hidden, out, target, lr, s_next, z_next)
        if self.ptrace_any:
            z_next = self._trace_preference_update(hidden, out, target, lr, sign, p_hidden_grad, s_next, z_next)

        # Counters, totals, and the trials that end here.
        self.counter += 1
        self.uniform_column += 1
        self.step_in_trial += 1
        self.env_total += p.env_reward
        self.social_total += social_reward.to(torch.float64)
        self.social_events += (r_human != 0).long()
        ended = p.food | (self.step_in_trial >= self.cap)
        self.s, self.z = s_next, z_next
        records = []
        if bool(ended.any()):
            records = self._end_trials(ended, p.food)
        return Learned(target, target - out[:, core.V], social_reward, ended, records)

    def _trace_value_update(self, hidden, out, target, lr, s_next, z_next) -> torch.Tensor:
        # V's gradient at s with the weights before this step (its stacked update had rate 0 in trace slots).
        v_hidden = hidden[:, core.V]
        v_hidden_grad = self.w2[:, core.V] * v_hidden * (1.0 - v_hidden)
        decay = self.trace_decay
        self.trace_w1.mul_(decay[:, None, None]).addcmul_(self.s[:, :, None], v_hidden_grad[:, None, :])
        self.trace_b1.mul_(decay[:, None]).add_(v_hidden_grad)
        self.trace_w2.mul_(decay[:, None]).add_(v_hidden)
        self.trace_b2.mul_(decay).add_(1.0)
        step = lr * self.trace_scale * (target - out[:, core.V])
        v = slice(0, core.HIDDEN)  # V's hidden units are the first block of the stack
        self.w1t[:, :, v].addcmul_(step[:, None, None], self.trace_w1)
        self.b1[:, v].addcmul_(step[:, None], self.trace_b1)
        self.w2[:, core.V].addcmul_(step[:, None], self.trace_w2)
        self.b2[:, core.V].addcmul_(step, self.trace_b2)
        z_next = z_next.clone()
        z_next[:, v] += step[:, None] * (torch.bmm(s_next.unsqueeze(1), self.trace_w1).squeeze(1) + self.trace_b1)
        return z_next

    def _trace_preference_update(self, hidden, out, target, lr, sign, p_hidden_grad, s_next, z_next):
        # Q_a / N_b move along their decayed traces by +-lr*scale*delta, then add this step's gradient (taken
        # with the weights before the step) when trained toward T / -T now (goal sign != 0).
        R, P, H = self.runs, 2 * core.ACTIONS, core.HIDDEN
        pnets = slice(core.Q.start, core.N.stop)
        cols = slice(core.Q.start * H, core.N.stop * H)
        decay = self.ptrace_decay
        self.ptrace_w1.mul_(decay[:, None, None])
        self.ptrace_b1.mul_(decay[:, None])
        self.ptrace_w2.mul_(decay[:, None, None])
        self.ptrace_b2.mul_(decay[:, None])
        step = (lr * self.ptrace_scale * (target - out[:, core.V]))[:, None] * self.ptrace_sign  # (R, 10)
        step_cols = step[:, :, None].expand(R, P, H).reshape(R, P * H)
        self.w1t[:, :, cols].addcmul_(step_cols[:, None, :], self.ptrace_w1)
        self.b1[:, cols].addcmul_(step_cols, self.ptrace_b1)
        self.w2[:, pnets].addcmul_(step[:, :, None], self.ptrace_w2)
        self.b2[:, pnets].addcmul_(step, self.ptrace_b2)
        z_next = z_next.clone()
        z_next[:, cols] += step_cols * (torch.bmm(s_next.unsqueeze(1), self.ptrace_w1).squeeze(1) + self.ptrace_b1)
        trained = sign[:, pnets].abs()  # (R, 10): 1 where trained toward +-T
        grad = (trained[:, :, None] * p_hidden_grad).reshape(R, P * H)
        self.ptrace_w1.addcmul_(self.s[:, :, None], grad[:, None, :])
        self.ptrace_b1.add_(grad)
        self.ptrace_w2.addcmul_(trained[:, :, None], hidden[:, pnets])
        self.ptrace_b2.add_(trained)
        return z_next

    def _clear_traces(self, slots) -> None:
        for trace in (
            self.trace_w1,
            self.trace_b1,
            self.trace_w2,
            self.trace_b2,
            self.ptrace_w1,
            self.ptrace_b1,
            self.ptrace_w2,
            self.ptrace_b2,
        ):
            trace[slots] = 0.0

    def _end_trials(self, ended: torch.Tensor, food: torch.Tensor) -> list[EndedTrial]:
        slots = ended.nonzero().squeeze(1)
        rows = zip(
            slots.tolist(),
            self.trial[slots].tolist(),
            self.step_in_trial[slots].tolist(),
            (~food[slots]).tolist(),
            self.env_total[slots].tolist(),
            self.social_total[slots].tolist(),
            self.social_events[slots].tolist(),
        )
        records = [EndedTrial(*row) for row in rows if bool(self.active[row[0]])]
        self.trial += ended.long()
        self._update_schedules()
        self.step_in_trial[slots] = 0
        self.env_total[slots] = 0.0
        self.social_total[slots] = 0.0
        self.social_events[slots] = 0
        self.world.reset(ended)
        self._clear_traces(slots)
        self.s[slots] = self.start_percept * self.input_scale[slots, None] + self.input_shift[slots, None]
        self.z[slots] = torch.bmm(self.s[slots].unsqueeze(1), self.w1t[slots]).squeeze(1) + self.b1[slots]
        return records

    def weights(self, slot: int) -> dict[str, np.ndarray]:
        """One run's weights in `core.initial_weights` layout, float64 numpy."""
        return {
            "w1": self.w1t[slot].T.reshape(core.NETS, core.HIDDEN, core.INPUTS).double().cpu().numpy(),
            "b1": self.b1[slot].reshape(core.NETS, core.HIDDEN).double().cpu().numpy(),
            "w2": self.w2[slot].double().cpu().numpy(),
            "b2": self.b2[slot].double().cpu().numpy(),
        }

    # --- checkpoints ----------------------------------------------------------------------------------

    TENSORS = (
        "w1t",
        "b1",
        "w2",
        "b2",
        "key",
        "counter",
        "trial",
        "step_in_trial",
        "magnitude",
        "window_first",
        "window_last",
        "learns_social",
        "policy_feedback",
        "model_use",
        "bias_gain",
        "train_everywhere",
        "active",
        "beta_scale",
        "lr_scale",
        "env_total",
        "social_total",
        "social_events",
        "s",
        "z",
        "rate_table",
        "goal_table",
        "clip",
        "compensation",
        "beta_gain",
        "keep_table",
        "trace_decay",
        "trace_scale",
        "input_scale",
        "input_shift",
        "trace_w1",
        "trace_b1",
        "trace_w2",
        "trace_b2",
        "ptrace_decay",
        "ptrace_scale",
        "ptrace_w1",
        "ptrace_b1",
        "ptrace_w2",
        "ptrace_b2",
        "beta_end",
        "lr_end",
    )  # every per-slot tensor (leading dimension R)

    # Tensors added after checkpoints existed: one from before them keeps what load_run() set.
    LATER_TENSORS = ("policy_feedback", "model_use", "bias_gain", "train_everywhere", "beta_end", "lr_end")

    def keep_slots(self, slots: list[int]) -> None:
        """Shrink the batch to `slots` (in this order; slot slots[k] becomes k). A run's numbers do not
        depend on its slot or the batch size, so this only makes the remaining runs cheaper to step."""
        if self.pending is not None:
            raise RuntimeError("keep_slots() between act() and learn()")
        index = torch.tensor(slots, dtype=torch.long, device=self.device)
        for name in self.TENSORS:
            setattr(self, name, getattr(self, name)[index].clone())
        self.world.position = self.world.position[index].clone()
        self.world.heading = self.world.heading[index].clone()
        self.world.runs = self.runs = len(slots)
        self.slot_variant = [self.slot_variant[k] for k in slots]
        self.slots = torch.arange(self.runs, device=self.device)
        self._refresh_flags()
        self._update_schedules()
        self.uniform_column = UNIFORM_BLOCK

    def _config(self) -> dict:
        return dict(
            runs=self.runs,
            trials=self.trials,
            cap=self.cap,
            variant=dataclasses.asdict(self.variant),
            dtype=str(self.dtype),
            maze=self.maze.render(),
        )

    def state_dict(self) -> dict:
        """Everything that determines the future of every slot (tensors on CPU, plain values otherwise)."""
        if self.pending is not None:
            raise RuntimeError("state_dict() between act() and learn(); checkpoint after learn()")
        state = {name: getattr(self, name).cpu().clone() for name in self.TENSORS}
        state.update(
            slot_variant=[dataclasses.asdict(v) for v in self.slot_variant],
            world_position=self.world.position.cpu().clone(),
            world_heading=self.world.heading.cpu().clone(),
            config=self._config(),
        )
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore `state_dict()` output exactly; `ValueError` when it belongs to a differently built engine."""
        config = state["config"]
        for name, value in self._config().items():
            stored = config.get(name)
            if name == "variant" and isinstance(stored, dict):
                stored = stored_variant(stored)
            if stored != value:
                raise ValueError(f"checkpoint was made with {name}={stored!r}, this engine has {value!r}")
        for name in self.TENSORS:
            current = getattr(self, name)
            if name in self.LATER_TENSORS and name not in state:
                # A checkpoint from before the channels or the schedule switches: keep what load_run() set
                # from the run's setting and variant (right for LiveRun, whose one slot holds the
                # checkpoint's own setting and variant).
                continue
            value = state[name]
            if not isinstance(value, torch.Tensor) or value.shape != current.shape or value.dtype != current.dtype:
                raise ValueError(
                    f"checkpoint tensor {name} is {tuple(value.shape)} {value.dtype}, "
                    f"expected {tuple(current.shape)} {current.dtype}"
                )
            setattr(self, name, value.to(self.device).clone())
        self.world.position = state["world_position"].to(self.device).clone()
        self.slot_variant = [Variant(**v) for v in state["slot_variant"]]
        self._refresh_flags()
        self.world.heading = state["world_heading"].to(self.device).clone()
        self.pending = self._pending_next = None
        self._update_schedules()
        self.uniform_column = UNIFORM_BLOCK
