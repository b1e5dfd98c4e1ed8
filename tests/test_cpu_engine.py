"""The CPU engine's runs depend on their seeds alone; its observer table answers as the scripted observer;
its checkpoints resume exactly. (Equivalence with the reference learner: tests/test_learner_equivalence.py.)"""

import numpy as np
import pytest
import torch

from rig.agent.cpu_engine import CpuRunner
from rig.agent.runner import BatchRunner, RunSpec
from rig.checkpoint import CheckpointError
from rig.world.scripted_observer import ScriptedObserver
from rig.settings import Setting, get_setting
from rig.world.maze import load_maze

MAZE = load_maze("reference")
OBSERVER = ScriptedObserver(MAZE)
# Short windows in 150-step trials, so that a few hundred steps per run meet the observer and the model.
SETTINGS = [
    get_setting("non-social"),
    Setting("c-early", magnitude=2.0, window=(2, 5), learns_social_model=True),
    Setting("bias-early", magnitude=2.0, window=(2, 4), feedback="policy", learns_social_model=True, model_use="bias"),
]
SPECS = [RunSpec(setting, run, 40 + run) for setting in SETTINGS for run in range(4)]


def key(record):
    return (record.setting, record.run, record.trial)


def finish(runner, chunks):
    records, k = [], 0
    while not runner.finished:
        records += runner.advance(chunks[k % len(chunks)])
        k += 1
    return sorted(records, key=key)


def make(specs=SPECS, **kw):
    return CpuRunner(MAZE, specs, trials=8, cap=150, observer=OBSERVER, **kw)


def test_a_runs_numbers_depend_on_its_seed_alone():
    one = make(threads=1)
    records = finish(one, [10_000])
    assert sum(r.social_events for r in records) > 0, "no run met the observer: test too weak"
    # Two threads, the runs in reverse order, the steps split unevenly into calls: the same bits.
    other = make(specs=SPECS[::-1], threads=2)
    assert finish(other, [3, 101, 17]) == records
    n = len(SPECS)
    for k in range(n):
        for name, weights in one.weights(k).items():
            assert np.array_equal(weights, other.weights(n - 1 - k)[name]), name


def test_the_observer_table_answers_as_the_scripted_observer():
    # The torch engine calls the observer itself; the CPU engine reads its table. Same runs, same rows.
    specs = [RunSpec(SETTINGS[1], run, 40 + run) for run in range(3)]
    cpu = finish(make(specs=specs), [500])
    torch_runner = BatchRunner(MAZE, specs, slots=3, trials=8, cap=150, observer=OBSERVER, dtype=torch.float64)
    batched = []
    while not torch_runner.finished:
        batched += torch_runner.advance(500)
    batched = sorted(batched, key=key)
    assert [(key(r), r.steps, r.social_events) for r in cpu] == [(key(r), r.steps, r.social_events) for r in batched]
    assert sum(r.social_events for r in cpu) > 0
    for mine, theirs in zip(cpu, batched):
        assert mine.social_reward == pytest.approx(theirs.social_reward, abs=1e-9)


def test_reaction_table_matches_the_observer_at_random_points():
    table = OBSERVER.reaction_table()
    rng = np.random.default_rng(0)
    x = torch.tensor(rng.uniform(0, MAZE.width * 20, 4000), dtype=torch.float32)
    y = torch.tensor(rng.uniform(0, MAZE.height * 20, 4000), dtype=torch.float32)
    heading = torch.tensor(rng.integers(0, 16, 4000))
    social = OBSERVER.in_social_cell(x, y)
    expected = OBSERVER(x, y, heading)
    looked_up = torch.tensor(table[torch.floor(y).long(), torch.floor(x).long(), heading]) * social
    assert torch.equal(looked_up.long(), expected)
    assert (expected != 0).any()


def test_checkpoint_resumes_exactly(tmp_path):
    whole = finish(make(), [400])
    first = make()
    records = first.advance(400)
    first.save(tmp_path / "cpu.pt")
    resumed = make()
    resumed.load(tmp_path / "cpu.pt")
    assert sorted(records + finish(resumed, [400]), key=key) == whole


def test_a_checkpoint_for_other_runs_is_refused(tmp_path):
    make().save(tmp_path / "cpu.pt")
    with pytest.raises(CheckpointError, match="different list of runs"):
        make(specs=SPECS[:3]).load(tmp_path / "cpu.pt")


def test_another_observer_is_refused():
    with pytest.raises(TypeError, match="torch engine"):
        CpuRunner(MAZE, SPECS, observer=lambda x, y, h: torch.zeros_like(h))


def test_float32_learns_as_float64_does():
    # A short, weak form of bench/precision.py (200 runs, trials 181-200, TOST at +-5%): the same seeds in
    # both precisions learn, and to the same mean steps within 10%, though the runs themselves part.
    setting = get_setting("non-social")
    specs = [RunSpec(setting, run, run) for run in range(16)]
    steps = {}
    for precision in ("float64", "float32"):
        runner = CpuRunner(MAZE, specs, trials=40, precision=precision)
        matrix = np.zeros((len(specs), 40))
        for record in finish(runner, [5000]):
            matrix[record.run, record.trial - 1] = record.steps
        steps[precision] = matrix
    for matrix in steps.values():
        assert matrix[:, 20:].mean() < 0.8 * matrix[:, :5].mean(), "no learning: the check would say nothing"
    assert not np.array_equal(steps["float32"], steps["float64"])
    assert steps["float32"][:, 20:].mean() == pytest.approx(steps["float64"][:, 20:].mean(), rel=0.1)


def test_a_checkpoint_from_before_precisions_is_float64(tmp_path):
    from rig.checkpoint_validation import check_cpu_runner_state

    runner = make()
    runner.advance(100)
    state = runner.state_dict()
    del state["config"]["precision"]
    check_cpu_runner_state(state, make())  # raises where it does not fit
    resumed = make()
    resumed.load_state_dict(state)
    assert np.array_equal(resumed.w1, runner.w1)
    with pytest.raises(ValueError, match="precision='float64', this engine has 'float32'"):
        make(precision="float32").load_state_dict(state)


def test_a_checkpoint_of_the_other_precision_is_refused(tmp_path):
    make(precision="float32").save(tmp_path / "cpu.pt")
    with pytest.raises(CheckpointError, match="precision='float32', this engine has 'float64'"):
        make().load(tmp_path / "cpu.pt")


def test_an_unknown_precision_is_refused_with_the_allowed_ones():
    with pytest.raises(ValueError, match="precision must be one of float64, float32, got 'float16'"):
        make(precision="float16")
