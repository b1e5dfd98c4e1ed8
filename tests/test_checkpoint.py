"""Checkpoints resume exactly (run N == run k, save, load fresh, run N-k) and never load silently wrong."""

import pytest
import torch

from rig import checkpoint
from rig.checkpoint import CheckpointError
from rig.agent.live import LiveRun
from rig.agent.live_torch import TorchLiveRun
from rig.agent.runner import BatchRunner, RunSpec
from rig.agent.variants import Variant
from rig.settings import get_setting
from rig.world.maze import load_maze

MAZE = load_maze("reference")


ALL_STATE = Variant(
    "all-state",
    compensation=False,
    preference_clip=0.5,
    untrained_decay=0.1,
    beta_gain=1.2,
    value_trace=0.8,
    centre_inputs=True,
    preference_trace=0.7,
)  # every switch that keeps per-slot state


def make_runner(variant="default"):
    # 5 runs through 3 slots: the checkpoint falls while some runs are mid-trial and slots are refilled.
    specs = [RunSpec(get_setting("non-social"), run, seed=40 + run) for run in range(5)]
    return BatchRunner(MAZE, specs, slots=3, trials=3, cap=150, variant=variant)


def run_to_end(runner, chunk=250):
    records = []
    while not runner.finished:
        records += runner.advance(chunk)
    return records


@pytest.mark.parametrize("variant", ["default", "paper", ALL_STATE])
def test_runner_resumes_exactly(tmp_path, variant):
    straight = make_runner(variant)
    expected = run_to_end(straight)
    assert straight.runs_done == 5 and straight.trials_done == 15

    first = make_runner(variant)
    records = first.advance(600)  # runs 0-2 need at most 450 steps
    assert 0 < first.runs_done < 5  # runs in flight and refilled slots at the checkpoint
    first.save(tmp_path / "runner.pt")
    resumed = make_runner(variant)
    resumed.load(tmp_path / "runner.pt")
    records += run_to_end(resumed)
    assert records == expected
    for name in ("w1t", "b1", "w2", "b2", "trace_w1"):
        assert torch.equal(getattr(resumed.engine, name), getattr(straight.engine, name))


def test_live_run_resumes_exactly(tmp_path):
    def steps(run, n):
        out = []
        for _ in range(n):
            pending = run.act()
            out.append((pending, run.learn(human=1.0 if pending.in_social_cell else 0.0)))
        return out

    setting = get_setting("a")
    straight = LiveRun(MAZE, setting, trials=30, cap=60, seed=9)
    expected = steps(straight, 800)
    first = LiveRun(MAZE, setting, trials=30, cap=60, seed=9)
    got = steps(first, 567)
    first.save(tmp_path / "live.pt")
    resumed = LiveRun.load(tmp_path / "live.pt", MAZE)
    assert (resumed.trial, resumed.step, resumed.pose) == (first.trial, first.step, first.pose)
    got += steps(resumed, 800 - 567)
    assert got == expected


def test_corrupt_checkpoints_raise_typed_errors(tmp_path):
    live = LiveRun(MAZE, get_setting("non-social"), trials=3, cap=50)
    good = tmp_path / "good.pt"
    live.save(good)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all\x00\xff" * 10)
    with pytest.raises(CheckpointError, match="truncated.pt"):
        LiveRun.load(truncated, MAZE)
    with pytest.raises(CheckpointError, match="corrupt"):
        LiveRun.load(garbage, MAZE)
    with pytest.raises(CheckpointError, match="does not exist"):
        LiveRun.load(tmp_path / "missing.pt", MAZE)
    with pytest.raises(CheckpointError, match="not a 'BatchRunner'"):
        make_runner().load(good)
    other = tmp_path / "other.pt"
    torch.save({"something": 1}, other)
    with pytest.raises(CheckpointError, match="format"):
        LiveRun.load(other, MAZE)
    broken = tmp_path / "broken.pt"
    checkpoint.save(broken, "LiveRun", {"engine": {}})
    with pytest.raises(CheckpointError, match="usable LiveRun"):
        LiveRun.load(broken, MAZE)


def test_runner_refuses_checkpoint_of_other_runs(tmp_path):
    runner = make_runner()
    runner.advance(10)
    runner.save(tmp_path / "r.pt")
    specs = [RunSpec(get_setting("non-social"), run, seed=99) for run in range(5)]
    other = BatchRunner(MAZE, specs, slots=3, trials=4, cap=400)
    with pytest.raises(CheckpointError, match="different list of runs"):
        other.load(tmp_path / "r.pt")


def test_checkpoint_between_act_and_learn_is_refused():
    live = LiveRun(MAZE, get_setting("non-social"), trials=3, cap=50)
    live.act()
    with pytest.raises(RuntimeError, match="between act"):
        live.state_dict()


def test_a_live_checkpoint_from_before_the_channels_still_loads(tmp_path):
    # written by the torch engine's live run (before the kernel): LiveRun resumes it on that engine
    live = TorchLiveRun(MAZE, get_setting("c"), trials=3, cap=60, seed=4)
    for _ in range(30):
        live.act()
        live.learn(0.0)
    live.save(tmp_path / "new.pt")
    old = checkpoint.load(tmp_path / "new.pt", "LiveRun")
    for name in ("policy_feedback", "model_use", "bias_gain", "train_everywhere"):
        del old["engine"][name]
    old["setting"] = {k: old["setting"][k] for k in ("name", "magnitude", "window", "learns_social_model")}
    checkpoint.save(tmp_path / "old.pt", "LiveRun", old)
    resumed = LiveRun.load(tmp_path / "old.pt", MAZE)
    assert resumed.setting == get_setting("c") and resumed.step == live.step and resumed.on_torch
