"""Virtual participants (rig.participants): population files, the model's behaviour, the live class against
the CPU engine's kernel, and `earl reproduce --population ideal` against the scripted observer."""

import csv
import dataclasses

import numpy as np
import pytest

from rig.agent.core import run_seed
from rig.agent.cpu_engine import CpuRunner
from rig.agent.runner import RunSpec
from rig.experiment import reproduce
from rig.participants import (
    PARAMETERS,
    PopulationError,
    VirtualParticipant,
    dominant_expression,
    load_population,
    shipped_populations,
)
from rig.settings import Setting
from rig.world.maze import load_maze
from rig.world.scripted_observer import ScriptedObserver

MAZE = load_maze("reference")
IDEAL = load_population("ideal")


def person(**changes):
    """Participant 0 of `ideal` with some parameters changed."""
    p = IDEAL.participant(0, seed=0)
    return dataclasses.replace(p, values={**p.values, **changes})


def faces(params, judgements, pace=1.0):
    vp = VirtualParticipant(params, pace_seconds=pace)
    return [vp.react(j) for j in judgements]


def readings(params, judgements):
    vp = VirtualParticipant(params)
    return [vp.dominant(j) for j in judgements]


JUDGEMENTS = list(np.random.default_rng(1).choice([-1, 0, 1], size=400))


def test_shipped_populations_load_and_cover_every_parameter():
    assert {"ideal", "typical", "tired", "inattentive"} <= set(shipped_populations())
    for name in shipped_populations():
        population = load_population(name)
        assert set(population.ranges) == set(PARAMETERS)
        for params in population.draw(5, seed=3):
            params.row(1.0)  # within the model's history at the rig's pace


def test_a_participant_depends_on_population_seed_and_index_only():
    typical = load_population("typical")
    assert typical.draw(10, seed=4)[3] == typical.draw(4, seed=4)[3] == typical.participant(3, seed=4)
    assert typical.participant(3, seed=4).values != typical.participant(3, seed=5).values
    assert typical.participant(3, seed=4).values != typical.participant(2, seed=4).values
    again = faces(typical.participant(3, seed=4), JUDGEMENTS)
    assert faces(typical.participant(3, seed=4), JUDGEMENTS) == again


@pytest.mark.parametrize(
    "body,message",
    [
        ("[parameters]\nattention = 1.5\n", "parameters.attention .* must be a number in \\[0, 1\\]"),
        ("[parameters]\nattention = [0.9, 0.1]\n", "parameters.attention = \\[0.9, 0.1\\] has low > high"),
        ("[parameters]\nattentoin = 1.0\n", "unknown keys \\['attentoin'\\]"),
        ("[parameters]\nattention = 1.0\n", "lacks consistency"),
        ("[parameters]\nfatigue_half_life_min = 0\n", "fatigue_half_life_min .* must be a number > 0"),
        ("colour = 1\n[parameters]\n", "unknown keys \\['colour'\\]"),
        ("[parameters\n", "population file"),
    ],
)
def test_bad_population_files_name_the_key_and_what_is_allowed(tmp_path, body, message):
    base = {k: (1.0 if k in ("attention", "consistency") else v[0]) for k, v in IDEAL.ranges.items()}
    lines = body.split("\n")
    if lines[0] == "[parameters]":  # the rest of a valid file under the line tested
        given = {line.split(" = ")[0] for line in lines[1:] if " = " in line}
        keep = "lacks" not in message and "unknown" not in message
        body += "".join(f"{k} = {v}\n" for k, v in base.items() if keep and k not in given)
    path = tmp_path / "people.toml"
    path.write_text(body.replace("inf", "inf"))
    with pytest.raises(PopulationError, match=message):
        load_population(path)
    with pytest.raises(PopulationError, match="not a shipped population"):
        load_population("nobody")


def test_ideal_shows_every_judgement_at_once():
    assert faces(IDEAL.participant(7, seed=2), JUDGEMENTS) == [
        ({1: "happy", -1: "fear", 0: "neutral"}[j], 1.0 if j else 0.0) for j in JUDGEMENTS
    ]


def test_a_delay_moves_the_reading_to_the_step_it_lands_on():
    late = person(delay_median_s=1.5, delay_sigma=0.0, delay_max_s=3.0)  # d = floor(1.5 s / 1 s) = 1
    assert readings(late, JUDGEMENTS) == [0] + JUDGEMENTS[:-1]
    later = person(delay_median_s=2.5, delay_sigma=0.0, delay_max_s=3.0)
    assert readings(later, JUDGEMENTS) == [0, 0] + JUDGEMENTS[:-2]


def test_onset_keeps_a_late_reaction_below_the_dominant_threshold_until_it_rises():
    # Delay 0.8 s, onset 0.5 s: at the readout 0.2 s after the start the face is at 40%: neutral; next step
    # (1.2 s) it is at its apex, held 1.5 s, and shows.
    slow = person(delay_median_s=0.8, delay_sigma=0.0, delay_max_s=3.0, onset_s=0.5, hold_s=1.5)
    shown = faces(slow, [1, 0, 0, 0])
    assert shown[0] == ("happy", pytest.approx(0.4))
    assert [dominant_expression(*f) for f in shown] == ["neutral", "happy", "neutral", "neutral"]


def test_attention_consistency_and_positivity_bias():
    nonzero = [j for j in JUDGEMENTS if j]
    assert readings(person(attention=0.0), JUDGEMENTS) == [0] * len(JUDGEMENTS)
    assert readings(person(consistency=0.0), nonzero) == [-j for j in nonzero]
    assert readings(person(positivity_bias=1.0), JUDGEMENTS) == [max(j, 0) for j in JUDGEMENTS]
    half = readings(person(attention=0.5), nonzero)
    assert 0.4 < np.mean(np.array(half) != 0) < 0.6


def test_fatigue_fades_attention_and_consistency_with_paced_time():
    tired = person(fatigue_half_life_min=2.0)  # 120 paced steps of 1 s per half-life
    happy = [1] * 1200
    shown = np.array(readings(tired, happy))
    early, late = shown[:120], shown[-120:]  # 0-2 minutes, then after 5 half-lives
    assert np.mean(early != 0) > 0.6 and np.mean(late != 0) < 0.1
    start, later = shown[:30], shown[240:720]  # consistency: about 0.96 in the first half minute, ~0.6 later
    assert np.mean(start[start != 0] == 1) > 0.9
    assert 0.5 < np.mean(later[later != 0] == 1) < 0.75


def test_spontaneous_expressions_come_without_a_judgement_and_are_mostly_smiles():
    smiley = person(spontaneous_per_min=20.0, spontaneous_happy=0.8)
    shown = np.array(readings(smiley, [0] * 3000))
    rate = np.mean(shown != 0) * 60  # per minute of paced time
    assert 10 < rate < 25
    assert 0.7 < np.mean(shown[shown != 0] == 1) < 0.9


def test_the_dominant_rule():
    assert dominant_expression("happy", 0.51) == "happy"
    assert dominant_expression("happy", 0.5) == "neutral"
    assert dominant_expression("fear", 0.9) == "fear"
    assert dominant_expression("neutral", 1.0) == "neutral"


def test_reset_starts_the_session_again():
    vp = VirtualParticipant(load_population("typical").participant(1, seed=0))
    first = [vp.react(j) for j in JUDGEMENTS]
    vp.reset()
    assert [vp.react(j) for j in JUDGEMENTS] == first
    with pytest.raises(ValueError, match="judgement"):
        vp.react(2)


def test_the_live_class_shows_what_the_kernel_read():
    # Offline run k with participant k of `typical`: the Python class fed the run's paced judgements gives
    # the readings the learner took, step for step.
    setting = Setting("early", magnitude=2.0, window=(1, 6), feedback="policy")
    population = load_population("typical")
    specs = [RunSpec(setting, k, run_seed(0, k)) for k in range(3)]
    people = [population.participant(k, seed=0) for k in range(3)]
    runner = CpuRunner(
        MAZE, specs, observer=ScriptedObserver(MAZE), trials=10, cap=300, participants=people, log_paced=5000, threads=2
    )
    while not runner.finished:
        runner.advance(500)
    for k in range(3):
        paced = int(runner.pstate[k, 0])
        assert paced > 30, "too few paced steps: test too weak"
        judgements, taken = runner.paced[k, :paced, 0], runner.paced[k, :paced, 1]
        assert np.any(judgements != taken)  # the participant is no ideal observer
        assert readings(people[k], [int(j) for j in judgements]) == taken.tolist()


def test_reproduce_with_the_ideal_population_gives_the_observers_rows(tmp_path):
    common = [
        "--arms",
        "a,c-credit-bias",
        "--pairs",
        "2",
        "--stop-after-trial",
        "31",
        "--no-progress",
        "--threads",
        "2",
    ]
    assert reproduce.main(["--out", str(tmp_path / "observer"), *common]) == 0
    assert reproduce.main(["--out", str(tmp_path / "ideal"), *common, "--population", "ideal"]) == 0
    assert reproduce.main(["--out", str(tmp_path / "typical"), *common, "--population", "typical"]) == 0

    def rows(name):
        with open(tmp_path / name / "trials.csv") as f:  # rows come in the order runs finish them
            return sorted(csv.reader(f))

    assert rows("ideal") == rows("observer")
    assert rows("typical") != rows("observer")
    social = [r for r in rows("ideal") if r[0] not in ("non-social", "setting")]
    assert sum(int(r[-1]) for r in social) > 0, "no social events: test too weak"
    # A directory made with one population is not continued with another.
    assert reproduce.main(["--out", str(tmp_path / "ideal"), *common, "--population", "typical"]) == 2


def test_reproduce_refuses_participants_and_credit_on_the_torch_engine(tmp_path, capsys):
    assert (
        reproduce.main(
            [
                "--out",
                str(tmp_path / "x"),
                "--arms",
                "a",
                "--pairs",
                "2",
                "--engine",
                "torch",
                "--population",
                "typical",
            ]
        )
        == 2
    )
    assert "CPU engine only" in capsys.readouterr().err
    assert (
        reproduce.main(["--out", str(tmp_path / "y"), "--arms", "c-credit-bias", "--pairs", "2", "--engine", "torch"])
        == 2
    )
    assert "CPU engine only" in capsys.readouterr().err
    assert reproduce.main(["--out", str(tmp_path / "z"), "--arms", "a", "--pairs", "2", "--population", "nobody"]) == 2
    assert "not a shipped population" in capsys.readouterr().err


def test_the_participant_model_imports_no_torch():
    import subprocess
    import sys

    code = "import sys, rig.participants; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "False"


def test_a_checkpoint_with_participants_and_credit_resumes_exactly(tmp_path):
    setting = Setting("credit-early", magnitude=2.0, window=(1, 6), feedback="credit", credit_window=3)
    specs = [RunSpec(setting, k, run_seed(0, k)) for k in range(3)]
    people = [load_population("typical").participant(k, seed=0) for k in range(3)]

    def make(participants=people):
        return CpuRunner(
            MAZE, specs, observer=ScriptedObserver(MAZE), trials=8, cap=300, participants=participants, threads=2
        )

    def finish(runner):
        records = []
        while not runner.finished:
            records += runner.advance(300)
        return sorted((r.run, r.trial, r.steps, r.social_events) for r in records)

    whole = finish(make())
    first = make()
    records = first.advance(1500)
    assert first.pstate[:, 0].min() > 0, "a run had no paced step before the checkpoint: test too weak"
    first.save(tmp_path / "cpu.pt")
    resumed = make()
    resumed.load(tmp_path / "cpu.pt")
    assert sorted([(r.run, r.trial, r.steps, r.social_events) for r in records] + finish(resumed)) == whole
    other = [load_population("tired").participant(k, seed=0) for k in range(3)]
    with pytest.raises(Exception, match="participants"):
        make(other).load(tmp_path / "cpu.pt")


def test_the_kernel_cache_is_dropped_when_the_participant_model_changes(tmp_path):
    from rig.agent.cpu_engine import drop_stale_kernel_cache

    model = tmp_path / "model.py"
    model.write_text("version 1")
    cached = [tmp_path / "cpu_kernel.advance-1.py311.nbi", tmp_path / "cpu_kernel._run-2.py311.1.nbc"]
    other = tmp_path / "other_module.f-1.py311.nbi"
    for f in [*cached, other]:
        f.write_text("x")
    assert drop_stale_kernel_cache(tmp_path, model)  # no stamp yet: built with an unknown model
    assert not any(f.exists() for f in cached) and other.exists()
    for f in cached:
        f.write_text("x")
    assert not drop_stale_kernel_cache(tmp_path, model)  # same model: kept
    assert all(f.exists() for f in cached)
    model.write_text("version 2")
    assert drop_stale_kernel_cache(tmp_path, model)
    assert not any(f.exists() for f in cached)


def test_a_directory_names_the_population_it_was_made_with():
    args = reproduce.build_parser().parse_args(["--out", "x", "--arms", "a", "--pairs", "2", "--population", "tired"])
    protocol = reproduce.protocol_from_args(args)[0]
    plain = reproduce.build_parser().parse_args(["--out", "x", "--arms", "a", "--pairs", "2"])
    other = reproduce.protocol_from_args(plain)[0]
    [message] = protocol.differences(other.to_json())
    assert message.startswith(
        "--population: DIR was made with the scripted observer, this command with population 'tired'"
    )
    assert protocol.differences(protocol.to_json()) == []
    assert reproduce.population_of(protocol).participant(2, 0) == load_population("tired").participant(2, 0)
