"""Statistics and findings on synthetic results where the right answer is known by construction."""

import json

import numpy as np
import pytest

from rig.experiment import analysis
from rig.experiment.analysis import (analyse, compare, learning_curve, moving_average, overall, steps_matrix,
                                     trial_windows)
from rig.experiment.figure import plot_figure2
from rig.experiment.report import build_summary, render_markdown, write_summary
from rig.experiment.settings import Setting, load_settings

TRIALS = 200
SETTINGS = load_settings()


def learning(rng, runs: int) -> np.ndarray:
    """(runs, TRIALS) steps: a learning curve from about 2400 to 600 with run-to-run noise."""
    base = 600 + 1800 * np.exp(-np.arange(TRIALS) / 40)
    return base * rng.lognormal(0.0, 0.35, size=(runs, TRIALS))


def with_effect(matrix: np.ndarray, first: int, last: int, factor: float) -> np.ndarray:
    out = matrix.copy()
    out[:, first - 1:last] *= factor
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def test_moving_average_is_centred_and_shrinks_at_the_ends():
    values = np.arange(1.0, 11.0)  # 1..10
    smoothed = moving_average(values, 6)
    # trial t averages trials t-3..t+2 (those that exist)
    assert smoothed[0] == pytest.approx(np.mean([1, 2, 3]))
    assert smoothed[5] == pytest.approx(np.mean([3, 4, 5, 6, 7, 8]))
    assert smoothed[9] == pytest.approx(np.mean([7, 8, 9, 10]))
    with_gap = values.copy()
    with_gap[4] = np.nan
    assert moving_average(with_gap, 6)[5] == pytest.approx(np.mean([3, 4, 6, 7, 8]))


def test_learning_curve_band_covers_the_true_mean_most_of_the_time(rng):
    runs = rng.normal(100.0, 20.0, size=(30, 400))
    curve = learning_curve(runs, width=1)
    covered = (curve.low <= 100.0) & (100.0 <= curve.high)
    assert 0.9 < covered.mean() < 0.99  # a 95% interval, per trial
    assert (curve.runs == 30).all()


def test_steps_matrix_places_rows_and_leaves_missing_trials_nan():
    m = steps_matrix(["a", "a", "b", "a"], [3, 1, 1, 3], [1, 2, 1, 2], [10, 20, 30, 40], "a", 3)
    assert m.shape == (2, 3)
    np.testing.assert_array_equal(m[0], [np.nan, 20, np.nan])  # run 1
    np.testing.assert_array_equal(m[1], [10, 40, np.nan])  # run 3


def test_trial_windows_split_the_run_and_clip_to_its_length():
    a = SETTINGS["a"]
    assert trial_windows(a, 200) == {"before": (1, 19), "during": (20, 30), "after": (31, 200)}
    assert trial_windows(a, 25) == {"before": (1, 19), "during": (20, 25), "after": None}
    assert trial_windows(a, 10) == {"before": (1, 10), "during": None, "after": None}
    assert trial_windows(Setting("x", 1.0, (1, 5)), 8) == {"before": None, "during": (1, 5), "after": (6, 8)}


def test_compare_gives_cliffs_delta_and_one_sided_p():
    social = np.array([[1.0], [2.0], [3.0]])
    non_social = np.array([[4.0], [5.0], [6.0], [7.0]])
    c = compare(social, non_social, (1, 1))
    assert c.cliffs_delta == -1.0  # every social run below every non-social one
    assert c.p_social_fewer < c.p_two_sided
    assert compare(non_social, social, (1, 1)).cliffs_delta == 1.0
    assert compare(social, social, (1, 1)).cliffs_delta == 0.0
    assert not compare(social[:1], non_social, (1, 1)).testable


def make_matrices(rng, drop_ab: float, kept_c: float) -> dict[str, np.ndarray]:
    matrices = {"non-social": learning(rng, 200)}
    for name in ("a", "b"):
        first, last = SETTINGS[name].window
        matrices[name] = with_effect(learning(rng, 15), first, last, drop_ab)
    first, last = SETTINGS["c"].window
    matrices["c"] = with_effect(learning(rng, 15), first, TRIALS, kept_c)
    return matrices


def verdicts(matrices):
    results = analyse(matrices, SETTINGS, "non-social", TRIALS)
    return {(f.number, f.setting): f.status for r in results for f in r.findings}, results


def test_a_drop_during_the_window_and_recovery_after_it_make_findings_1_and_2_hold(rng):
    found, results = verdicts(make_matrices(rng, drop_ab=0.4, kept_c=0.4))
    assert found == {(1, "a"): "holds", (2, "a"): "holds", (1, "b"): "holds", (2, "b"): "holds",
                     (3, "c"): "holds"}
    assert overall([f for r in results for f in r.findings], 1) == "holds"


def test_flat_social_curves_make_no_finding_hold(rng):
    found, results = verdicts(make_matrices(rng, drop_ab=1.0, kept_c=1.0))
    assert found[(1, "a")] == "does not hold" and found[(1, "b")] == "does not hold"
    assert found[(2, "a")] == "not testable"  # nothing to drift back from
    assert found[(3, "c")] == "does not hold"
    assert overall([f for r in results for f in r.findings], 1).startswith("does not hold")


def test_a_benefit_that_persists_breaks_finding_2(rng):
    matrices = make_matrices(rng, drop_ab=1.0, kept_c=1.0)
    first, _ = SETTINGS["a"].window
    matrices["a"] = with_effect(matrices["a"], first, TRIALS, 0.4)  # stays low for ever
    found, _ = verdicts(matrices)
    assert found[(1, "a")] == "holds" and found[(2, "a")] == "does not hold"


def test_before_the_window_identical_processes_are_not_told_apart(rng):
    _, results = verdicts(make_matrices(rng, drop_ab=0.4, kept_c=0.4))
    for r in results:
        assert r.windows["before"].p_two_sided > 0.001


def test_too_few_runs_is_not_testable(rng):
    matrices = make_matrices(rng, drop_ab=0.4, kept_c=0.4)
    matrices = {k: v[:1] for k, v in matrices.items()}
    found, results = verdicts(matrices)
    assert set(found.values()) == {"not testable"}
    assert overall([f for r in results for f in r.findings], 3) == "not testable"


def test_summary_files_and_figure_are_written(tmp_path, rng):
    matrices = make_matrices(rng, drop_ab=0.4, kept_c=1.0)
    _, results = verdicts(matrices)
    meta = {"variant": "default", "seed": 3, "runs": 200, "social_runs": 15, "trials": TRIALS, "cap": 5000,
            "maze": "reference", "timing": {"compute_seconds": 12.5, "sessions": 2, "agent_steps": 1000,
                                            "steps_per_second": 80.0}}
    summary = build_summary(results, meta, {"a": {"capped": 1, "trials": 3000}})
    write_summary(tmp_path, summary)
    loaded = json.loads((tmp_path / "summary.json").read_text())
    assert loaded["findings"]["1"]["verdict"] == "holds"
    assert loaded["findings"]["3"]["verdict"].startswith("does not hold")
    assert loaded["settings"]["b"]["windows"]["during"]["trials"] == [20, 25]
    text = (tmp_path / "summary.md").read_text()
    assert "scripted" in text and "| variant | `default` |" in text and "| seed | `3` |" in text
    assert text == render_markdown(loaded)
    plot_figure2(tmp_path / "figure2.png", matrices, SETTINGS, "non-social", "synthetic")
    assert (tmp_path / "figure2.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_alpha_is_the_documented_level():
    assert analysis.ALPHA == 0.05
