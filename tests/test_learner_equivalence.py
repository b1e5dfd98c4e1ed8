"""The batched engine and the CPU engine hold to the plain reference learner: same seed, same actions, same
weights."""

import functools
import itertools

import numpy as np
import pytest
import torch

from rig.agent import core
from rig.agent.batched import BatchedLearner, action_uniforms
from rig.agent.cpu_engine import CpuRunner
from rig.agent.reference import ReferenceLearner
from rig.agent.runner import RunSpec
from rig.agent.variants import Variant, get_variant
from rig.settings import Setting, get_setting
from rig.world.maze import load_maze

MAZE = load_maze("reference")
SOCIAL_C = Setting("c-early", magnitude=2.0, window=(2, 5), learns_social_model=True)


ALL_SWITCHES = Variant(
    "all-switches",
    compensation=True,
    preference_clip=0.4,
    value_lr_scale=2.0,
    untrained_decay=0.2,
    beta_gain=1.5,
    actor_critic=True,
)


def _variant(variant):
    return {
        "all-switches": ALL_SWITCHES,
        "traced": TRACED,
        "centred": CENTRED,
        "preference-traced": PREFERENCE_TRACED,
        "scheduled": SCHEDULED,
    }.get(variant, variant)


def inputs(steps, runs, hooks, always_react=False):
    """The human reactions and extra rewards (steps, runs) that every engine and the reference see;
    `always_react`: no neutral reactions (a run that meets `e` once still gets a social event)."""
    rng = np.random.default_rng(5)
    humans = rng.choice([-1.0, 1.0] if always_react else [-1.0, 0.0, 1.0], size=(steps, runs))
    extras = rng.normal(0, 0.05, size=(steps, runs)) if hooks else np.zeros((steps, runs))
    return humans, extras


@functools.cache
def reference_run(variant, setting, *, runs, slot, steps, trials, cap, hooks, always_react=False):
    """The reference learner (seed 11) driven by column `slot` of `inputs`: (learner, actions, records).
    Cached: the engines' tests compare with the same run (treat the result as read-only)."""
    reference = ReferenceLearner(MAZE, setting, variant=_variant(variant), seed=11, trials=trials, cap=cap)
    humans, extras = inputs(steps, runs, hooks, always_react)
    actions, records = [], []
    kw = dict(beta_scale=0.7, lr_scale=1.3) if hooks else {}
    for n in range(steps):
        record = reference.step(human=humans[n, slot], extra_reward=extras[n, slot], **kw)
        if record:
            records.append(record)
        actions.append(reference.last_action)
    return reference, actions, records


def run_both(variant, setting, *, runs, slot, steps, dtype=torch.float64, trials=200, cap=5000, hooks=False):
    """Step the reference and slot `slot` of an R-run engine with the same inputs; returns both plus the
    action lists and the reference's trial records."""
    reference, ref_actions, records = reference_run(
        variant, setting, runs=runs, slot=slot, steps=steps, trials=trials, cap=cap, hooks=hooks
    )
    variant = _variant(variant)
    engine = BatchedLearner(MAZE, runs, variant=variant, trials=trials, cap=cap, dtype=dtype)
    for k in range(runs):
        engine.load_run(k, 100 + k, setting)
    engine.load_run(slot, 11, setting)
    humans, extras = inputs(steps, runs, hooks)
    if hooks:
        engine.beta_scale[slot], engine.lr_scale[slot] = 0.7, 1.3
    return reference, engine, ref_actions, step_torch(engine, humans, extras)[slot].tolist(), records


def step_torch(engine: BatchedLearner, humans: np.ndarray, extras: np.ndarray) -> np.ndarray:
    """Step `engine` once per row of the (steps, runs) inputs; its actions, (runs, steps)."""
    actions = []
    for n in range(len(humans)):
        pending = engine.act()
        engine.learn(torch.tensor(humans[n]), torch.tensor(extras[n]))
        actions.append(pending.action.tolist())
    return np.array(actions).T


def assert_same_weights(reference, engine, slot, atol, rtol=0.0):
    mine, theirs = reference.weights(), engine.weights(slot)
    for name in mine:
        np.testing.assert_allclose(theirs[name], mine[name], atol=atol, rtol=rtol, err_msg=name)


TRACED = Variant("traced", compensation=False, preference_clip=0.5, value_lr_scale=1.5, value_trace=0.8)
CENTRED = Variant("centred", compensation=False, preference_clip=0.5, centre_inputs=True, value_trace=0.5)
# Every switch that can go with preference_trace (which excludes compensation and actor_critic).
PREFERENCE_TRACED = Variant(
    "preference-traced",
    compensation=False,
    preference_clip=0.5,
    value_lr_scale=0.5,
    value_trace=0.8,
    untrained_decay=0.2,
    beta_gain=1.5,
    centre_inputs=True,
    preference_trace=0.9,
    preference_trace_scale=2.0,
)
# The schedule switches (they act from the second trial on: the tests using it run trials of <= 60 steps).
SCHEDULED = Variant(
    "scheduled",
    compensation=False,
    preference_clip=0.5,
    value_lr_scale=0.5,
    value_trace=0.8,
    beta_end=30.0,
    lr_end=0.05,
)


@pytest.mark.xdist_group("reference-actions")  # one worker: the engines compare with the same cached references
@pytest.mark.parametrize("variant", ["paper", "default", "all-switches", "traced", "centred", "preference-traced"])
@pytest.mark.parametrize("runs,slot", [(1, 0), (8, 5)])
def test_same_actions_and_weights(variant, runs, slot):
    reference, engine, ref_actions, engine_actions, _ = run_both(
        variant, get_setting("non-social"), runs=runs, slot=slot, steps=400
    )
    assert engine_actions == ref_actions
    assert len(set(ref_actions)) == 5  # the test exercised every action
    assert_same_weights(reference, engine, slot, atol=1e-10)
    before = core.initial_weights(11)["w1"]
    assert np.abs(reference.weights()["w1"] - before).max() > 1e-3  # and learning happened


@pytest.mark.parametrize("variant", ["paper", "traced"])
def test_same_through_social_window_and_social_model(variant):
    # Trials of 150 steps, window on trials 2-5: in-window social reward and R_social training, then the
    # learned social reward after the window; trial ends also reset the value trace.
    reference, engine, ref_actions, engine_actions, records = run_both(
        variant, SOCIAL_C, runs=4, slot=2, steps=900, trials=10, cap=150
    )
    assert engine_actions == ref_actions
    # Over 900 steps rounding differences (summation order) grow, about 1e-16 -> 1e-12 -> 1e-9 at steps
    # 300 / 600 / 900 for "traced"; a real difference would be of the size of a learning step (1e-3).
    assert_same_weights(reference, engine, 2, atol=1e-7)
    assert sum(r.social_events for r in records) > 0, "the agent never met the social cell: test too weak"
    assert any(r.trial > 5 and r.social_reward != 0 for r in records)  # R_social used after the window
    assert np.abs(reference.weights()["w1"][core.SOCIAL] - core.initial_weights(11)["w1"][core.SOCIAL]).max() > 0


def test_same_with_the_schedule_switches():
    # 400 steps of trials capped at 60 out of 10: beta and the learning rate move on every trial end.
    reference, engine, ref_actions, engine_actions, records = run_both(
        "scheduled", get_setting("non-social"), runs=3, slot=1, steps=400, trials=10, cap=60
    )
    assert engine_actions == ref_actions
    assert_same_weights(reference, engine, 1, atol=1e-10)
    assert len(records) >= 6
    plain = reference_run(
        SCHEDULED.with_changes(beta_end=6.0, lr_end=0.001),
        get_setting("non-social"),
        runs=3,
        slot=1,
        steps=400,
        trials=10,
        cap=60,
        hooks=False,
    )[1]
    assert plain != ref_actions  # the switches changed the run: an engine that ignored them would fail


def test_same_with_emotion_hooks():
    reference, engine, ref_actions, engine_actions, _ = run_both(
        "default", get_setting("non-social"), runs=3, slot=1, steps=300, hooks=True
    )
    assert engine_actions == ref_actions
    assert_same_weights(reference, engine, 1, atol=1e-10)


def test_float32_engine_follows_reference():
    reference, engine, ref_actions, engine_actions, _ = run_both(
        "default", get_setting("non-social"), runs=8, slot=3, steps=300, dtype=torch.float32
    )
    assert engine_actions == ref_actions
    assert_same_weights(reference, engine, 3, atol=1e-4)


def test_action_uniforms_agree_between_numpy_and_torch():
    keys = [core.seed_key(s) for s in (0, 1, 2**31 + 5)]
    counters = [0, 1, 10**6]
    batched = action_uniforms(torch.tensor(keys), torch.tensor(counters)).tolist()
    assert batched == [core.action_uniform(k, c) for k, c in zip(keys, counters)]
    u = action_uniforms(torch.full((20000,), keys[0]), torch.arange(20000))
    assert 0.0 <= float(u.min()) and float(u.max()) < 1.0
    assert abs(float(u.mean()) - 0.5) < 0.01  # uniform enough to pick actions by


# --- social channels (rig/settings.toml, rig/agent/reference.py) --------------------------------
# Each arm's channel in a short window (trials 2-5 of 150-step trials) so that 900 steps cover the window
# and the use of the learned model after it.
CHANNELS = {
    "policy": Setting("policy", magnitude=2.0, window=(2, 5), feedback="policy"),
    "policy-bias": Setting(
        "policy-bias",
        magnitude=2.0,
        window=(2, 5),
        feedback="policy",
        learns_social_model=True,
        model_use="bias",
        bias_gain=0.25,
    ),
    "shaping": Setting("shaping", magnitude=2.0, window=(2, 5), learns_social_model=True, model_use="shaping"),
    "policy-reward-cell": Setting(
        "policy-reward-cell",
        magnitude=2.0,
        window=(2, 5),
        feedback="policy",
        learns_social_model=True,
        model_training="social-cell",
    ),
    "none": Setting("none", magnitude=2.0, window=(2, 5), learns_social_model=True, model_use="none"),
}


# Every (variant, channel) pair in one batch: slot k runs CHANNEL_CASES[k] (seed 11) on column k of the
# inputs, so one engine run serves every comparison (the torch engine's step costs per call, not per
# slot). It also holds that slots with other settings and variants do not disturb one another.
CHANNEL_CASES = [(variant, channel) for variant in ("paper", "default", "preference-traced") for channel in CHANNELS]
CHANNEL_RUN = dict(steps=900, trials=10, cap=150)


def channel_reference(slot: int):
    variant, channel = CHANNEL_CASES[slot]
    return reference_run(
        variant, CHANNELS[channel], runs=len(CHANNEL_CASES), slot=slot, hooks=False, always_react=True, **CHANNEL_RUN
    )


@functools.cache
def torch_channels() -> tuple[BatchedLearner, np.ndarray]:
    """The torch engine over CHANNEL_CASES: (engine, actions (slots, steps))."""
    runs, steps = len(CHANNEL_CASES), CHANNEL_RUN["steps"]
    engine = BatchedLearner(MAZE, runs, trials=CHANNEL_RUN["trials"], cap=CHANNEL_RUN["cap"], dtype=torch.float64)
    for slot, (variant, channel) in enumerate(CHANNEL_CASES):
        engine.load_run(slot, 11, CHANNELS[channel], _variant(variant))
    return engine, step_torch(engine, *inputs(steps, runs, False, always_react=True))


@pytest.mark.xdist_group("reference-channels")  # one worker: the engines compare with the same cached references
@pytest.mark.parametrize("slot", range(len(CHANNEL_CASES)), ids=["-".join(reversed(c)) for c in CHANNEL_CASES])
def test_same_through_every_social_channel(slot):
    setting = CHANNELS[CHANNEL_CASES[slot][1]]
    reference, ref_actions, records = channel_reference(slot)
    engine, actions = torch_channels()
    assert actions[slot].tolist() == ref_actions
    assert_same_weights(reference, engine, slot, atol=1e-7)
    assert sum(r.social_events for r in records) > 0, "the agent never met the social cell: test too weak"
    assert any(r.trial > 5 for r in records), "the test never left the window"
    if setting.model_use == "shaping":
        assert any(r.trial > 5 and r.social_reward != 0 for r in records)  # the shaping term was applied


def test_policy_channel_with_actor_critic_and_compensation():
    # Q_a <- Q_a(s) + delta + r_human under actor_critic (all-switches itself never reaches `e` in 900 steps).
    variant = Variant("actor-critic", compensation=True, preference_clip=0.5, actor_critic=True, untrained_decay=0.2)
    setting = Setting("policy-first", magnitude=2.0, window=(1, 5), feedback="policy")
    reference, engine, ref_actions, engine_actions, records = run_both(
        variant, setting, runs=3, slot=1, steps=900, trials=10, cap=150
    )
    assert engine_actions == ref_actions
    assert_same_weights(reference, engine, 1, atol=1e-7)
    assert sum(r.social_events for r in records) > 0, "the agent never met the social cell: test too weak"


def test_the_channels_change_learning_where_they_should():
    # Same seed, same human: the policy channel leaves V untouched until the choice differs, the bias
    # changes only the choice after the window, and every channel differs from the paper's.
    results = {}
    for name, setting in {"reward": SOCIAL_C, **CHANNELS}.items():
        reference, actions, records = reference_run(
            "default", setting, runs=1, slot=0, steps=900, trials=10, cap=150, hooks=False
        )
        results[name] = (actions, reference.weights(), records)
    paper_actions = results["reward"][0]
    for name in CHANNELS:
        assert results[name][0] != paper_actions, f"channel {name} behaved like the paper's"
    # policy-bias and policy share the window (same training); only after it do their choices part.
    bias_records, policy_records = results["policy-bias"][2], results["policy"][2]
    first_after = sum(r.steps for r in policy_records if r.trial <= 5)
    assert results["policy-bias"][0][:first_after] == results["policy"][0][:first_after]
    assert results["policy-bias"][0][first_after:] != results["policy"][0][first_after:]
    assert all(r.social_reward == 0.0 for r in bias_records if r.trial > 5)  # bias is no reward


def test_look_ahead_matches_stepping_each_action():
    from rig.world.batched_world import BatchedWorld
    from rig.world.gridworld import World

    world, batched = World(MAZE), BatchedWorld(MAZE, 2)
    rng = np.random.default_rng(3)
    for _ in range(60):  # wander, so that some look-aheads run into walls
        a = int(rng.integers(5))
        world.step(a)
        batched.step(torch.tensor([a, a]))
        ahead = batched.look_ahead()
        reference = ReferenceLearner(MAZE, SOCIAL_C, variant="paper")
        reference.world = world
        for k, s_a in enumerate(reference.look_ahead()):
            np.testing.assert_array_equal(ahead[0, k].numpy(), s_a)


# --- the CPU engine (rig.agent.cpu_engine) ------------------------------------------------------------------
# The same reference runs (cached), compared with run `slot` of a CpuRunner whose other runs have their own
# seeds; the engine advances in uneven chunks on 2 threads, so neither changes a run's numbers.


def run_cpu(variant, setting, *, runs, slot, steps, trials=200, cap=5000, precision="float64"):
    reference, ref_actions, records = reference_run(
        variant, setting, runs=runs, slot=slot, steps=steps, trials=trials, cap=cap, hooks=False
    )
    humans, _ = inputs(steps, runs, False)
    specs = [RunSpec(setting, k, 11 if k == slot else 100 + k) for k in range(runs)]
    engine = CpuRunner(
        MAZE,
        specs,
        variant=_variant(variant),
        trials=trials,
        cap=cap,
        humans=humans.T,
        threads=2,
        log_actions=steps,
        precision=precision,
    )
    engine_records = [r for r in advance_unevenly(engine, steps) if r.run == slot]
    return reference, engine, ref_actions, engine.actions[slot].tolist(), records, engine_records


def advance_unevenly(engine: CpuRunner, steps: int) -> list:
    """Advance `engine` `steps` steps in chunks of 1, 37 and 150 in turn (a chunk's end must not matter);
    the trial records, in order."""
    records, done, chunks = [], 0, itertools.cycle((1, 37, 150))
    while done < steps:
        chunk = min(next(chunks), steps - done)
        records += engine.advance(chunk)
        done += chunk
    return records


def assert_same_records(engine_records, records):
    assert [(r.trial, r.steps, r.capped, r.social_events) for r in engine_records] == [
        (r.trial, r.steps, r.capped, r.social_events) for r in records
    ]
    for mine, theirs in zip(engine_records, records):
        assert mine.env_reward == theirs.env_reward
        assert mine.social_reward == pytest.approx(theirs.social_reward, abs=1e-9)


@pytest.mark.xdist_group("reference-actions")  # one worker: the engines compare with the same cached references
@pytest.mark.parametrize("variant", ["paper", "default", "all-switches", "traced", "centred", "preference-traced"])
@pytest.mark.parametrize("runs,slot", [(1, 0), (8, 5)])
def test_cpu_engine_same_actions_and_weights(variant, runs, slot):
    reference, engine, ref_actions, engine_actions, records, engine_records = run_cpu(
        variant, get_setting("non-social"), runs=runs, slot=slot, steps=400
    )
    assert engine_actions == ref_actions
    assert len(set(ref_actions)) == 5
    assert_same_weights(reference, engine, slot, atol=1e-10)
    assert_same_records(engine_records, records)


@pytest.mark.parametrize("variant", ["default", "all-switches", "traced", "preference-traced"])
def test_cpu_engine_float32_follows_reference(variant):
    # float32 weights and arithmetic: the same actions as the float64 reference for a few hundred steps,
    # weights to float32's rounding (grown by learning), and not float64's: the mode did run in float32.
    reference, engine, ref_actions, engine_actions, records, engine_records = run_cpu(
        variant, get_setting("non-social"), runs=3, slot=1, steps=400, precision="float32"
    )
    assert engine.w1.dtype == np.float32
    assert engine_actions == ref_actions
    assert len(set(ref_actions)) == 5
    assert_same_weights(reference, engine, 1, atol=1e-4)
    mine, theirs = reference.weights()["w1"], engine.weights(1)["w1"]
    assert np.abs(mine - theirs).max() > 1e-9
    assert [(r.trial, r.steps) for r in engine_records] == [(r.trial, r.steps) for r in records]


def test_cpu_engine_same_with_the_schedule_switches():
    reference, engine, ref_actions, engine_actions, records, engine_records = run_cpu(
        "scheduled", get_setting("non-social"), runs=3, slot=1, steps=400, trials=10, cap=60
    )
    assert engine_actions == ref_actions
    assert_same_weights(reference, engine, 1, atol=1e-10)
    assert_same_records(engine_records, records)
    assert len(records) >= 6


@pytest.mark.parametrize("variant", ["paper", "traced"])
def test_cpu_engine_same_through_social_window_and_social_model(variant):
    reference, engine, ref_actions, engine_actions, records, engine_records = run_cpu(
        variant, SOCIAL_C, runs=4, slot=2, steps=900, trials=10, cap=150
    )
    assert engine_actions == ref_actions
    assert_same_weights(reference, engine, 2, atol=1e-10)
    assert_same_records(engine_records, records)
    assert any(r.trial > 5 and r.social_reward != 0 for r in records)


@functools.cache
def cpu_channels() -> tuple[CpuRunner, dict[int, list]]:
    """The CPU engine over CHANNEL_CASES, in uneven chunks: (engine, trial records by slot)."""
    runs, steps = len(CHANNEL_CASES), CHANNEL_RUN["steps"]
    humans, _ = inputs(steps, runs, False, always_react=True)
    specs = [
        RunSpec(CHANNELS[channel], slot, 11, variant=get_variant(_variant(variant)))
        for slot, (variant, channel) in enumerate(CHANNEL_CASES)
    ]
    engine = CpuRunner(
        MAZE, specs, trials=CHANNEL_RUN["trials"], cap=CHANNEL_RUN["cap"], humans=humans.T, threads=2, log_actions=steps
    )
    records: dict[int, list] = {slot: [] for slot in range(runs)}
    for r in advance_unevenly(engine, steps):
        records[r.run].append(r)
    return engine, records


@pytest.mark.xdist_group("reference-channels")  # one worker: the engines compare with the same cached references
@pytest.mark.parametrize("slot", range(len(CHANNEL_CASES)), ids=["-".join(reversed(c)) for c in CHANNEL_CASES])
def test_cpu_engine_same_through_every_social_channel(slot):
    reference, ref_actions, records = channel_reference(slot)
    engine, engine_records = cpu_channels()
    assert engine.actions[slot].tolist() == ref_actions
    assert_same_weights(reference, engine, slot, atol=1e-10)
    assert_same_records(engine_records[slot], records)
    assert sum(r.social_events for r in records) > 0, "the agent never met the social cell: test too weak"


# feedback "credit" (TAMER-style credit over the latest paced steps): the reference and the CPU engine only;
# the torch engine refuses it.
CREDIT = {
    "credit-2": Setting("credit-2", magnitude=2.0, window=(1, 6), feedback="credit", credit_window=2),
    "credit-4-bias": Setting(
        "credit-4-bias",
        magnitude=2.0,
        window=(1, 6),
        feedback="credit",
        credit_window=4,
        learns_social_model=True,
        model_use="bias",
    ),
}


@pytest.mark.parametrize("variant", ["paper", "default", "traced", "preference-traced"])
@pytest.mark.parametrize("channel", list(CREDIT))
def test_cpu_engine_same_through_the_credit_channel(variant, channel):
    reference, engine, ref_actions, engine_actions, records, engine_records = run_cpu(
        variant, CREDIT[channel], runs=3, slot=1, steps=900, trials=10, cap=150
    )
    assert engine_actions == ref_actions
    assert_same_weights(reference, engine, 1, atol=1e-10)
    assert_same_records(engine_records, records)
    # Readings were credited to earlier paced steps: more paced steps than the window, several readings.
    assert reference.paced > CREDIT[channel].credit_window, "too few paced steps: test too weak"
    assert sum(r.social_events for r in records) >= 3, "the agent met the social cell too rarely: test too weak"


def test_credit_changes_learning_and_a_window_of_one_is_the_policy_channel():
    def actions(setting):
        return reference_run("default", setting, runs=1, slot=0, steps=900, trials=10, cap=150, hooks=False)[1]

    one = Setting("credit-1", magnitude=2.0, window=(1, 6), feedback="credit", credit_window=1)
    policy = Setting("policy-1-6", magnitude=2.0, window=(1, 6), feedback="policy")
    assert actions(one) == actions(policy)
    assert actions(CREDIT["credit-2"]) != actions(policy)


def test_the_torch_engine_refuses_the_credit_channel():
    from rig.config import ConfigError

    engine = BatchedLearner(MAZE, 1, variant="default")
    with pytest.raises(ConfigError, match="credit"):
        engine.load_run(0, 1, CREDIT["credit-2"])


def test_cpu_engine_policy_channel_with_actor_critic_and_compensation():
    variant = Variant("actor-critic", compensation=True, preference_clip=0.5, actor_critic=True, untrained_decay=0.2)
    setting = Setting("policy-first", magnitude=2.0, window=(1, 5), feedback="policy")
    reference, engine, ref_actions, engine_actions, records, engine_records = run_cpu(
        variant, setting, runs=3, slot=1, steps=900, trials=10, cap=150
    )
    assert engine_actions == ref_actions
    assert_same_weights(reference, engine, 1, atol=1e-10)
    assert_same_records(engine_records, records)
