"""LiveRun: one run on the CPU kernel, act then learn, the same trial rows as that seed's run in the batch
engines; torch-engine live checkpoints (sessions before the kernel) resume on the torch engine."""

import numpy as np
import pytest

from rig import checkpoint
from rig.agent.cpu_engine import CpuRunner
from rig.agent.live import LiveRun
from rig.agent.live_torch import TorchLiveRun
from rig.agent.runner import BatchRunner, RunSpec
from rig.settings import Setting, get_setting
from rig.world.maze import load_maze

MAZE = load_maze("reference")
EARLY = Setting("early", magnitude=2.0, window=(1, 2))


def play(run, human_in_cell=0.0):
    records, steps = [], []
    while not run.finished:
        pending = run.act()
        result = run.learn(human=human_in_cell if pending.in_social_cell else 0.0)
        steps.append((pending, result))
        if result.trial_record:
            records.append(result.trial_record)
    return records, steps


def test_matches_the_batch_runner_for_the_same_seed():
    setting = get_setting("non-social")
    runner = BatchRunner(
        MAZE, [RunSpec(setting, 0, 21), RunSpec(setting, 1, 22), RunSpec(setting, 2, 23)], slots=2, trials=3, cap=120
    )
    batch = []
    while not runner.finished:
        batch += runner.advance(500)
    live_records, _ = play(LiveRun(MAZE, setting, trials=3, cap=120, seed=23, run=2))
    assert live_records == sorted((r for r in batch if r.run == 2), key=lambda r: r.trial)


def test_social_reward_only_in_cell_inside_window():
    records, steps = play(LiveRun(MAZE, EARLY, trials=4, cap=150, seed=3), human_in_cell=1.0)
    applied = [(p, r) for p, r in steps if r.social_reward != 0]
    assert applied, "never reached the social cell: test too weak"
    assert all(p.in_social_cell and p.in_window and p.cell in MAZE.social for p, _ in applied)
    assert all(r.social_reward == 2.0 for _, r in applied)
    assert [r.social_events for r in records[2:]] == [0, 0]
    assert sum(r.social_events for r in records) == len(applied)
    assert records[0].social_reward == 2.0 * records[0].social_events


def test_pending_step_describes_the_move():
    run = LiveRun(MAZE, get_setting("non-social"), seed=1)
    pending = run.act()
    assert (pending.trial, pending.step) == (1, 1)
    assert (pending.x, pending.y, pending.heading) == run.pose
    assert len(pending.preferences) == 5 and np.isfinite(pending.value)
    result = run.learn()
    assert result.td_error == pytest.approx(result.target - result.value, abs=1e-6)
    assert run.step == 1


def test_learning_rate_hook_scales_updates():
    frozen = LiveRun(MAZE, get_setting("non-social"), seed=5)
    frozen.set_meta(lr_scale=0.0)
    before = frozen.weights()
    for _ in range(20):
        frozen.act()
        frozen.learn(extra_reward=1.0)
    assert all(np.array_equal(before[k], frozen.weights()[k]) for k in before)
    learning = LiveRun(MAZE, get_setting("non-social"), seed=5)
    for _ in range(20):
        learning.act()
        learning.learn(extra_reward=1.0)
    assert not np.array_equal(before["w2"], learning.weights()["w2"])


def test_call_order_is_enforced():
    run = LiveRun(MAZE, get_setting("non-social"), trials=1, cap=3)
    with pytest.raises(RuntimeError, match="without act"):
        run.learn()
    run.act()
    with pytest.raises(RuntimeError, match="twice"):
        run.act()
    run.learn()
    run.act(), run.learn(), run.act()
    assert run.learn().trial_record.capped
    assert run.finished
    with pytest.raises(RuntimeError, match="finished"):
        run.act()


def test_records_do_not_depend_on_slots_or_shrinking():
    setting = get_setting("non-social")
    specs = [RunSpec(setting, run, seed=60 + run) for run in range(5)]

    def records(slots):
        # With 4 slots, run 4 starts when runs 0-3 end, leaving 3 of 4 slots idle: the batch shrinks.
        runner = BatchRunner(MAZE, specs, slots=slots, trials=2, cap=150)
        out = []
        while not runner.finished:
            out += runner.advance(300)
        return sorted(out, key=lambda r: (r.run, r.trial)), runner.engine.runs

    wide, wide_slots_at_end = records(4)
    narrow, _ = records(1)
    assert wide == narrow
    assert wide_slots_at_end < 4  # the batch shrank once most slots were idle


def test_a_face_drives_the_policy_bias_channel_and_it_resumes_exactly(tmp_path):
    # The live agent runs the batched engine, so every channel is there; its checkpoint keeps the setting.
    setting = Setting(
        "early-policy-bias", magnitude=2.0, window=(1, 1), feedback="policy", learns_social_model=True, model_use="bias"
    )
    whole, _ = play(LiveRun(MAZE, setting, trials=4, cap=150, seed=3), human_in_cell=1.0)
    first = LiveRun(MAZE, setting, trials=4, cap=150, seed=3)
    records = []
    while first.trial <= 2:
        pending = first.act()
        result = first.learn(human=1.0 if pending.in_social_cell else 0.0)
        records += [result.trial_record] if result.trial_record else []
    first.save(tmp_path / "live.pt")
    resumed = LiveRun.load(tmp_path / "live.pt", MAZE)
    assert resumed.setting == setting
    rest, _ = play(resumed, human_in_cell=1.0)
    assert records + rest == whole
    assert whole[0].social_events > 0  # the face counted in the window


def test_a_checkpoint_from_before_the_schedule_switches_resumes_exactly(tmp_path):
    # a torch-engine live checkpoint (every session before the kernel): it resumes on that engine
    setting = get_setting("non-social")
    whole, _ = play(TorchLiveRun(MAZE, setting, trials=3, cap=120, seed=5))
    first = TorchLiveRun(MAZE, setting, trials=3, cap=120, seed=5)
    records = []
    while first.trial <= 1:
        first.act()
        result = first.learn()
        records += [result.trial_record] if result.trial_record else []
    state = first.state_dict()
    for variant in (state["variant"], state["engine"]["config"]["variant"], *state["engine"]["slot_variant"]):
        del variant["beta_end"], variant["lr_end"]  # what such a checkpoint holds
    del state["engine"]["beta_end"], state["engine"]["lr_end"]
    checkpoint.save(tmp_path / "old.pt", "LiveRun", state)
    resumed = LiveRun.load(tmp_path / "old.pt", MAZE)
    rest, _ = play(resumed)
    assert records + rest == whole and resumed.on_torch


def test_the_live_run_gives_the_cpu_engines_rows_for_the_same_readings():
    # The kernel's own step, split: a seed and a reading per step give exactly that run's rows in the CPU
    # engine (float64), through a social window and trials that reach the food.
    readings = np.random.default_rng(4).choice([-1.0, 0.0, 1.0], size=20_000)
    live, counter, records = LiveRun(MAZE, EARLY, trials=3, cap=3000, seed=8), 0, []
    while not live.finished:
        live.act()
        result = live.learn(human=readings[counter])
        counter += 1
        records += [result.trial_record] if result.trial_record else []
    runner = CpuRunner(MAZE, [RunSpec(EARLY, 0, 8)], trials=3, cap=3000, humans=readings[None, :])
    batch = []
    while not runner.finished:
        batch += runner.advance(5000)
    assert records == batch
    assert not all(r.capped for r in records) and records[0].social_events > 0  # not a trivially equal pair


def test_the_live_run_takes_the_torch_engines_actions_and_publishes_what_it_did():
    # Today's live agent (the torch engine, float32) and the kernel (float64) choose the same actions over
    # the first few hundred steps; the published numbers agree to float32's rounding.
    kernel, torch_run = LiveRun(MAZE, EARLY, seed=11), TorchLiveRun(MAZE, EARLY, seed=11)
    for _ in range(300):
        a, b = kernel.act(), torch_run.act()
        assert (a.action, a.trial, a.step, a.cell, a.in_social_cell, a.in_window) == (
            b.action,
            b.trial,
            b.step,
            b.cell,
            b.in_social_cell,
            b.in_window,
        )
        assert (a.x, a.y, a.heading) == pytest.approx((b.x, b.y, b.heading), abs=1e-4)
        assert a.preferences == pytest.approx(b.preferences, abs=1e-4) and a.value == pytest.approx(b.value, abs=1e-4)
        human = 1.0 if a.in_social_cell else 0.0
        x, y = kernel.learn(human, extra_reward=0.25), torch_run.learn(human, extra_reward=0.25)
        assert (x.target, x.td_error, x.next_value, x.social_reward) == pytest.approx(
            (y.target, y.td_error, y.next_value, y.social_reward), abs=1e-4
        )
