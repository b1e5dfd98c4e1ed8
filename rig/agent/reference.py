"""The learner of docs/design.md section 3, written plainly for one agent: read this one to see the algorithm.

Eleven small MLPs (V, Q_a and N_a for the 5 actions), each 24-24-1 with sigmoid hidden units, trained by
per-sample SGD on squared error. Each step, with transition (s, a, r, s'):

    v' = 0 if s' ends the trial else V(s')
    T  = r + gamma * v', clipped into [min(r, v'), max(r, v')]            ("topped")
    V   <- T;   Q_a <- T;   N_b <- -T for every b != a
    compensation: for each trained X, record X(s'), train X on (s, target), then on (s', recorded)
    P_a(s) = Q_a(s) + N_a(s);   p(a) ~ exp(beta * P_a(s))

Social feedback (docs/design.md section 4): r_human = m * human when s' is in a social cell `e` and the trial is inside the
setting's window (m = the setting's magnitude). The setting's channels decide where it goes:

    feedback "reward" (the paper's):  r = r_env + r_human, before topping
    feedback "policy":                r = r_env;  Q_a <- T + r_human for the taken action a only
                                      (V and N_b keep their targets T and -T)
    feedback "credit":                the policy channel, the reading shared by the W = credit_window
                                      latest paced steps (TAMER-style credit for late feedback):
                                      Q_a <- T + r_human / W now, then for each of the W - 1 paced steps
                                      j before (latest first) one plain SGD step
                                      Q_{a_j}(s_j) <- Q_{a_j}(s_j) + r_human / W

With `learns_social_model`, R_social is trained toward r_human on s' during the window (every window step,
or with model_training "social-cell" only on steps whose s' is in `e`), and after the window is used as
    model_use "reward" (the paper's): r = r_env + R_social(s'), before topping
    model_use "shaping":              T <- topped(T) + gamma * Phi(s') - Phi(s),  Phi = R_social, Phi = 0
                                      when s' ends the trial (potential-based, added after topping)
    model_use "bias":                 p(a) ~ exp(beta * (P_a(s) + k * R_social(s'_a))), s'_a the percept
                                      after taking a from s (a one-step look-ahead), k = bias_gain;
                                      learning is untouched
    model_use "none":                 not used
Why these channels (the topped target passes a fear face in full but a happy one only while
V(s') < r_human) is measured in docs/experiments.md.

The batched engine (`rig.agent.batched`) must produce the same actions and weights as this file; the
numbers it shares with it (initial weights, action uniforms, schedules) come from `rig.agent.core`.
Switches from `rig.agent.variants.Variant` appear here as plain `if`s.
"""

from __future__ import annotations

import copy

import numpy as np

from rig.agent import core
from rig.messages import TrialRecord
from rig.agent.variants import Variant, get_variant
from rig.settings import Setting
from rig.world.gridworld import World
from rig.world.maze import Maze


def sigmoid(z: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-z))


class MLP:
    """24 inputs, 24 sigmoid hidden units, 1 linear output; loss 0.5 * (output - target)^2."""

    def __init__(self, w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: float):
        self.w1, self.b1, self.w2, self.b2 = w1.copy(), b1.copy(), w2.copy(), float(b2)

    def __call__(self, s: np.ndarray) -> float:
        return float(self.w2 @ sigmoid(self.w1 @ s + self.b1) + self.b2)

    def gradient(self, s: np.ndarray) -> dict[str, np.ndarray]:
        """d output / d weights at s."""
        hidden = sigmoid(self.w1 @ s + self.b1)
        hidden_grad = self.w2 * hidden * (1.0 - hidden)
        return {"w1": np.outer(hidden_grad, s), "b1": hidden_grad, "w2": hidden, "b2": np.array(1.0)}

    def add(self, step: dict[str, np.ndarray]) -> None:
        self.w1 += step["w1"]
        self.b1 += step["b1"]
        self.w2 += step["w2"]
        self.b2 += float(step["b2"])

    def train(self, s: np.ndarray, target: float, learning_rate: float) -> None:
        hidden = sigmoid(self.w1 @ s + self.b1)
        error = float(self.w2 @ hidden + self.b2) - target
        hidden_error = error * self.w2 * hidden * (1.0 - hidden)  # with the output weights before this step
        self.w2 -= learning_rate * error * hidden
        self.b2 -= learning_rate * error
        self.w1 -= learning_rate * np.outer(hidden_error, s)
        self.b1 -= learning_rate * hidden_error


class ReferenceLearner:
    """One run: a world, eleven nets (plus R_social), and the trial counters."""

    def __init__(
        self,
        maze: Maze,
        setting: Setting,
        *,
        variant: str | Variant = "paper",
        seed: int = 0,
        trials: int = 200,
        cap: int = 5000,
    ):
        self.maze, self.setting, self.variant = maze, setting, get_variant(variant)
        self.seed, self.trials, self.cap = seed, trials, cap
        w = core.initial_weights(seed)
        nets = [MLP(w["w1"][k], w["b1"][k], w["w2"][k], w["b2"][k]) for k in range(core.NETS)]
        self.value = nets[core.V]
        self.q = nets[core.Q]
        self.n = nets[core.N]
        self.social = nets[core.SOCIAL]
        self.key = core.seed_key(seed)
        self.world = World(maze)
        self.value_trace = self._zero_trace()
        self.preference_traces = self._zero_preference_traces()
        self.trial = 1  # numbered from 1, as the settings' windows are
        self.step_in_trial = 0
        self.counter = 0  # steps over the whole run: picks this step's action uniform
        self.paced = 0  # steps in `e` inside the window so far: the steps a person sees and judges
        self.credit_history: list[tuple[np.ndarray, int]] = []  # feedback "credit": the latest paced (s, a)
        self._new_trial_totals()

    def _new_trial_totals(self) -> None:
        self.env_reward = self.social_reward = 0.0
        self.social_events = 0

    @property
    def finished(self) -> bool:
        return self.trial > self.trials

    def state(self) -> np.ndarray:
        """The nets' input: the percept, or 2 * percept - 1 with centre_inputs."""
        percept = self.world.percept()
        return 2.0 * percept - 1.0 if self.variant.centre_inputs else percept

    def preferences(self, s: np.ndarray) -> np.ndarray:
        p = np.array([self.q[a](s) + self.n[a](s) for a in range(core.ACTIONS)])
        if self.variant.preference_clip > 0:
            p = np.clip(p, -self.variant.preference_clip, self.variant.preference_clip)
        return p

    def step(
        self, human: float = 0.0, extra_reward: float = 0.0, beta_scale: float = 1.0, lr_scale: float = 1.0
    ) -> TrialRecord | None:
        """One action and one learning step; the finished trial's record when this step ended it."""
        t = self.trial - 1
        beta = core.beta_at(t, self.trials, self.variant.beta_end) * self.variant.beta_gain * beta_scale
        learning_rate = core.learning_rate_at(t, self.trials, self.variant.lr_end) * lr_scale

        s = self.state()
        preferences = self.preferences(s)
        if self.setting.uses_model("bias", self.trial):
            preferences = preferences + self.setting.bias_gain * np.array(
                [self.social(s_a) for s_a in self.look_ahead()]
            )
        probabilities = np.exp(beta * (preferences - preferences.max()))
        probabilities /= probabilities.sum()
        action = core.pick_action(probabilities, core.action_uniform(self.key, self.counter))
        env_reward, reached_food = self.world.step(action)
        s_next = self.state()
        self.counter += 1
        self.step_in_trial += 1

        # Social feedback: only in `e`, only inside the window; then the setting's channels (docstring).
        in_window = self.setting.in_window(self.trial)
        in_social_cell = self.world.cell in self.maze.social
        paced = in_social_cell and in_window
        r_human = self.setting.magnitude * human if paced else 0.0
        credit = self.setting.feedback == "credit"
        share = r_human / self.setting.credit_window if credit else r_human
        policy_feedback = share if self.setting.feedback in ("policy", "credit") else 0.0
        social_reward = r_human  # what the trial records report: the social signal applied this step
        reward_social = r_human if self.setting.feedback == "reward" else 0.0  # the part that goes into r
        if self.setting.learns_social_model and in_window:
            if self.setting.model_training == "window" or in_social_cell:
                self.social.train(s_next, r_human, learning_rate)
        elif self.setting.uses_model("reward", self.trial):
            social_reward = reward_social = self.social(s_next)
        r = env_reward + reward_social + extra_reward

        v_next = 0.0 if reached_food else self.value(s_next)
        target = r + core.GAMMA * v_next
        target = min(max(target, min(r, v_next)), max(r, v_next))
        if self.setting.uses_model("shaping", self.trial):
            phi_next = 0.0 if reached_food else self.social(s_next)
            social_reward = core.GAMMA * phi_next - self.social(s)
            target += social_reward

        value_rate = learning_rate * self.variant.value_lr_scale
        if self.variant.value_trace > 0:
            # TD(lambda) for V: decay the trace, add this gradient, step along the trace by the TD error.
            delta = target - self.value(s)
            decay = core.GAMMA * self.variant.value_trace
            gradient = self.value.gradient(s)
            for k in self.value_trace:
                self.value_trace[k] = decay * self.value_trace[k] + gradient[k]
            trained = []
        else:
            trained = [(self.value, target, value_rate)]
        if self.variant.preference_trace > 0:
            # Lambda-return for Q and N: gradients and V's TD error with the weights before this step.
            preference_delta = target - self.value(s)
            preference_nets = [*self.q, *self.n]
            preference_gradients = [net.gradient(s) for net in preference_nets]
            preference_decay = core.GAMMA * self.variant.preference_trace
            for trace in self.preference_traces:
                for k in trace:
                    trace[k] = preference_decay * trace[k]
        if self.variant.actor_critic:
            # Preferences accumulate the TD error instead of regressing onto T (all read before training).
            delta = target - self.value(s)
            trained += [(self.q[action], self.q[action](s) + delta + policy_feedback, learning_rate)]
            trained += [(self.n[b], self.n[b](s) - delta, learning_rate) for b in range(core.ACTIONS) if b != action]
        else:
            trained += [(self.q[action], target + policy_feedback, learning_rate)]
            trained += [(self.n[b], -target, learning_rate) for b in range(core.ACTIONS) if b != action]
        if self.variant.untrained_decay > 0:
            decay_rate = learning_rate * self.variant.untrained_decay
            trained += [(self.n[action], 0.0, decay_rate)]
            trained += [(self.q[b], 0.0, decay_rate) for b in range(core.ACTIONS) if b != action]
        for net, net_target, rate in trained:
            if self.variant.compensation:
                recorded = net(s_next)
                net.train(s, net_target, rate)
                net.train(s_next, recorded, rate)
            else:
                net.train(s, net_target, rate)
        if self.variant.value_trace > 0:
            self.value.add({k: value_rate * delta * e for k, e in self.value_trace.items()})
        if self.variant.preference_trace > 0:
            # Each Q_a / N_b moves along its (decayed) trace by +delta / -delta, then adds this step's gradient
            # to its trace if it was trained toward T / -T now.
            trace_rate = learning_rate * self.variant.preference_trace_scale
            for j, (net, trace, gradient) in enumerate(
                zip(preference_nets, self.preference_traces, preference_gradients)
            ):
                sign = 1.0 if j < core.ACTIONS else -1.0
                net.add({k: trace_rate * sign * preference_delta * e for k, e in trace.items()})
                trained_now = (j == action) if j < core.ACTIONS else (j - core.ACTIONS != action)
                if trained_now:
                    for k in trace:
                        trace[k] = trace[k] + gradient[k]

        if credit and paced:
            # Late readings reach the moves they judge: the W - 1 paced steps before this one, latest first.
            if r_human != 0.0:
                for s_j, a_j in reversed(self.credit_history):
                    self.q[a_j].train(s_j, self.q[a_j](s_j) + share, learning_rate)
            self.credit_history = (
                (self.credit_history + [(s.copy(), action)])[-(self.setting.credit_window - 1) :]
                if self.setting.credit_window > 1
                else []
            )
        self.paced += int(paced)

        self.env_reward += env_reward
        self.social_reward += social_reward
        self.social_events += int(r_human != 0.0)
        self.last_action = action
        capped = not reached_food and self.step_in_trial >= self.cap
        if not (reached_food or capped):
            return None
        record = TrialRecord(
            setting=self.setting.name,
            run=0,
            trial=self.trial,
            steps=self.step_in_trial,
            capped=capped,
            env_reward=self.env_reward,
            social_reward=self.social_reward,
            social_events=self.social_events,
        )
        self.trial += 1
        self.step_in_trial = 0
        self._new_trial_totals()
        self.world.reset()
        self.value_trace = self._zero_trace()
        self.preference_traces = self._zero_preference_traces()
        return record

    def look_ahead(self) -> list[np.ndarray]:
        """The nets' input after each action from the current pose (the world is left as it is)."""
        states = []
        for a in range(core.ACTIONS):
            world = copy.copy(self.world)
            world.step(a)
            percept = world.percept()
            states.append(2.0 * percept - 1.0 if self.variant.centre_inputs else percept)
        return states

    def _zero_trace(self) -> dict[str, np.ndarray]:
        return {
            "w1": np.zeros_like(self.value.w1),
            "b1": np.zeros_like(self.value.b1),
            "w2": np.zeros_like(self.value.w2),
            "b2": np.array(0.0),
        }

    def _zero_preference_traces(self) -> list[dict[str, np.ndarray]]:
        return [self._zero_trace() for _ in range(2 * core.ACTIONS)]

    def weights(self) -> dict[str, np.ndarray]:
        """All 12 nets' weights in `core.initial_weights` layout (for comparing with the batched engine)."""
        nets = [self.value, *self.q, *self.n, self.social]
        return {
            "w1": np.stack([m.w1 for m in nets]),
            "b1": np.stack([m.b1 for m in nets]),
            "w2": np.stack([m.w2 for m in nets]),
            "b2": np.array([m.b2 for m in nets]),
        }
