"""Statistics and findings on synthetic results where the right answer is known by construction."""

import json

import numpy as np
import pytest
from scipy import stats

from rig.experiment import analysis
from rig.experiment.analysis import (
    analyse,
    compare,
    finding_verdicts,
    learning_curve,
    moving_average,
    paired_log_ratios,
    paired_window,
    steps_matrix,
    trial_windows,
)
from rig.experiment.figure import figure2, plot_figure2
from rig.experiment import power
from rig.experiment.report import build_summary, render_markdown, write_summary
from rig.settings import Setting, load_settings

TRIALS = 200
SETTINGS = load_settings()


def learning(rng, runs: int) -> np.ndarray:
    """(runs, TRIALS) steps: a learning curve from about 2400 to 600 with run-to-run noise."""
    base = 600 + 1800 * np.exp(-np.arange(TRIALS) / 40)
    return base * rng.lognormal(0.0, 0.35, size=(runs, TRIALS))


def with_effect(matrix: np.ndarray, first: int, last: int, factor: float) -> np.ndarray:
    out = matrix.copy()
    out[:, first - 1 : last] *= factor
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
    assert trial_windows(a, 200) == {"before": (1, 19), "during": (20, 30), "post": (31, 45), "after": (31, 200)}
    assert trial_windows(a, 25) == {"before": (1, 19), "during": (20, 25), "post": None, "after": None}
    assert trial_windows(a, 10) == {"before": (1, 10), "during": None, "post": None, "after": None}
    assert trial_windows(Setting("x", 1.0, (1, 5)), 8) == {
        "before": None,
        "during": (1, 5),
        "post": (6, 8),
        "after": (6, 8),
    }


def test_compare_gives_cliffs_delta_and_one_sided_p():
    social = np.array([[1.0], [2.0], [3.0]])
    non_social = np.array([[4.0], [5.0], [6.0], [7.0]])
    c = compare(social, non_social, (1, 1))
    assert c.cliffs_delta == -1.0  # every social run below every non-social one
    assert c.p_social_fewer < c.p_two_sided
    assert compare(non_social, social, (1, 1)).cliffs_delta == 1.0
    assert compare(social, social, (1, 1)).cliffs_delta == 0.0
    assert not compare(social[:1], non_social, (1, 1)).testable


def make_matrices(rng, drop_ab: float, kept_c: float, pairs: int = 30) -> dict[str, np.ndarray]:
    """Arms paired with the non-social runs: the same run (same noise) until the window, then scaled by
    the effect with fresh noise (as a social signal changes the run from the window on)."""
    non_social = learning(rng, pairs)
    matrices = {"non-social": non_social}
    for name, factor, until in (("a", drop_ab, None), ("b", drop_ab, None), ("c", kept_c, TRIALS)):
        first, last = SETTINGS[name].window
        arm = non_social.copy()
        arm[:, first - 1 :] = learning(rng, pairs)[:, first - 1 :]
        matrices[name] = with_effect(arm, first, until or last, factor)
    return matrices


def verdicts(matrices):
    results = analyse(matrices, {k: SETTINGS[k] for k in ("non-social", "a", "b", "c")}, "non-social", TRIALS)
    return {(a.setting.name, w): c.verdict for a in results for w, c in a.windows.items() if c is not None}, results


def test_a_drop_during_the_window_and_recovery_after_it_make_findings_1_and_2_hold(rng):
    found, results = verdicts(make_matrices(rng, drop_ab=0.5, kept_c=0.5))
    assert found[("a", "during")] == found[("b", "during")] == "holds"
    assert found[("a", "post")] == found[("b", "post")] == "equivalent"
    assert found[("c", "after")] == "holds"
    assert found[("a", "before")] == "identical"  # the same runs until the window opens
    assert finding_verdicts(results) == {
        1: {"a": "holds", "b": "holds"},
        2: {"a": "equivalent", "b": "equivalent"},
        3: {"c": "holds"},
    }


def test_no_effect_does_not_hold_and_harm_is_reversed(rng):
    found, results = verdicts(make_matrices(rng, drop_ab=1.0, kept_c=1.6))
    assert found[("a", "during")] == "does not hold"
    assert found[("c", "after")] == "reversed"
    assert finding_verdicts(results)[2]["a"].startswith("not testable (finding 1 does not hold)")


def test_a_benefit_that_persists_is_not_equivalent_after_the_window(rng):
    matrices = make_matrices(rng, drop_ab=1.0, kept_c=1.0)
    first, _ = SETTINGS["a"].window
    matrices["a"] = with_effect(matrices["a"], first, TRIALS, 0.5)  # stays low for ever
    found, _ = verdicts(matrices)
    assert found[("a", "during")] == "holds" and found[("a", "post")] == "not shown equivalent"


def test_too_few_pairs_is_not_testable(rng):
    matrices = {k: v[:1] for k, v in make_matrices(rng, drop_ab=0.5, kept_c=0.5).items()}
    found, _ = verdicts(matrices)
    assert set(found.values()) == {"not testable"}


def test_pairs_are_run_k_with_run_k():
    non_social = np.arange(1.0, 41.0).reshape(4, 10) * 100
    arm = non_social * np.array([[0.5], [0.5], [2.0], [0.5]])  # rows differ a lot; ratios do not
    d = paired_log_ratios(arm, non_social, (1, 10))
    np.testing.assert_allclose(d, np.log([0.5, 0.5, 2.0, 0.5]))
    w = paired_window("during", arm, non_social, (1, 10), 1)
    assert w.pairs == 4 and w.better == 3 and w.ratio == pytest.approx(np.exp(np.log([0.5, 0.5, 2, 0.5]).mean()))


def test_wilcoxon_matches_the_exact_answer_and_scipy():
    d = np.arange(1.0, 11.0) / 10  # 10 positive differences, no ties: two-sided exact p = 2 / 2**10
    assert analysis.wilcoxon_p(d) == pytest.approx(2 / 1024)
    mixed = np.array([0.12, -0.31, 0.25, 0.4, 0.52, -0.05, 0.61, 0.33, -0.18, 0.07])
    assert analysis.wilcoxon_p(mixed) == pytest.approx(stats.wilcoxon(mixed).pvalue)
    # The negative differences have ranks 6 (0.31), 1 (0.05) and 4 (0.18): W- = 11 = min(W+, W-).
    assert stats.wilcoxon(mixed).statistic == pytest.approx(11.0)
    assert analysis.wilcoxon_p(np.zeros(5)) is None and analysis.wilcoxon_p(d[:1]) is None


def test_bootstrap_ci_of_the_ratio():
    assert analysis.bootstrap_ratio_ci(np.full(12, np.log(0.5))) == pytest.approx((0.5, 0.5))
    rng = np.random.default_rng(1)
    covered = 0
    for _ in range(40):
        d = rng.normal(np.log(0.8), 0.3, size=30)
        low, high = analysis.bootstrap_ratio_ci(d, resamples=2000)
        covered += low <= 0.8 <= high
    assert 33 <= covered <= 40  # a 95% interval of the geometric mean


def test_holm_adjusts_step_down_and_keeps_order():
    assert analysis.holm([0.01, 0.04, 0.03, None]) == pytest.approx([0.03, 0.06, 0.06, None])
    assert analysis.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])
    assert analysis.holm([]) == []


def test_equivalence_test_within_twenty_percent():
    near_one = np.log(np.array([0.97, 1.02, 1.05, 0.95, 1.0, 1.03, 0.98, 1.01, 0.99, 1.04]))
    assert analysis.equivalence_p(near_one) == pytest.approx(1 / 1024)  # every d inside, n = 10: exact
    far = np.log(np.full(10, 1.5)) + np.linspace(-0.01, 0.01, 10)
    assert analysis.equivalence_p(far) > 0.5
    # Against scipy's one-sided tests directly.
    d = np.log(np.array([0.9, 1.1, 1.25, 0.85, 1.0, 1.15, 0.7, 1.05]))
    expected = max(
        stats.wilcoxon(d - np.log(0.8), alternative="greater").pvalue,
        stats.wilcoxon(d - np.log(1.2), alternative="less").pvalue,
    )
    assert analysis.equivalence_p(d) == pytest.approx(expected)


def test_summary_files_and_figure_are_written(tmp_path, rng):
    matrices = make_matrices(rng, drop_ab=0.5, kept_c=1.0)
    _, results = verdicts(matrices)
    meta = {
        "variant": "default",
        "seed": 3,
        "runs": 30,
        "social_runs": 30,
        "trials": TRIALS,
        "cap": 5000,
        "maze": "reference",
        "timing": {"compute_seconds": 12.5, "sessions": 2, "agent_steps": 1000, "steps_per_second": 80.0},
    }
    summary = build_summary(results, meta, {"a": {"capped": 1, "trials": 3000}})
    write_summary(tmp_path, summary)
    loaded = json.loads((tmp_path / "summary.json").read_text())
    assert loaded["findings"]["1"]["verdicts"] == {"a": "holds", "b": "holds"}
    assert loaded["findings"]["3"]["verdicts"] == {"c": "does not hold"}
    during = loaded["arms"]["b"]["windows"]["during"]
    assert during["trials"] == [20, 25] and during["pairs"] == 30 and during["verdict"] == "holds"
    assert during["ci_low"] < during["ratio"] < during["ci_high"] and during["p_holm"] >= during["p_paired"]
    text = (tmp_path / "summary.md").read_text()
    assert "scripted" in text and "| variant | `default` |" in text and "| seed | `3` |" in text
    assert "| b | during | 20-25 | 1 | 30 |" in text
    assert text == render_markdown(loaded)
    plot_figure2(tmp_path / "figure2.png", matrices, SETTINGS, "non-social", "synthetic")
    assert (tmp_path / "figure2.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_alpha_is_the_documented_level():
    assert analysis.ALPHA == 0.05


def test_social_model_quality_on_a_constant_model():
    from rig.experiment.social_model import quality
    from rig.world.maze import load_maze

    weights = {"w1": np.zeros((24, 24)), "b1": np.zeros(24), "w2": np.zeros(24), "b2": np.array(0.5)}
    q = quality(load_maze("reference"), [weights, weights], magnitude=2.0, centre_inputs=False)
    assert q["runs"] == 2 and q["maze_mean"] == pytest.approx(0.5)
    assert q["e_happy"] == q["e_fear"] == q["e_neutral"] == pytest.approx(0.5)
    # At `e`: headings 10-13 happy (+2), 0-7 fear (-2), the other 4 neutral (docs/experiments.md).
    assert q["e_rmse"] == pytest.approx(np.sqrt((4 * 1.5**2 + 8 * 2.5**2 + 4 * 0.5**2) / 16))
    assert "  #" in q["map_text"][0] and "+50" in "".join(q["map_text"])


# --- "does not hold" with few pairs: the power and the pairs needed (rig.experiment.power) ---------------


def test_pairs_needed_reach_the_stated_power_by_simulation():
    """The pairs `pairs_needed` names give about 80% power to the very test the verdict uses (paired
    Wilcoxon at alpha / m), and the pairs of a --quick run far less: checked by simulation, not by formula."""
    sim = np.random.default_rng(5)
    dz, alpha = 0.5, analysis.ALPHA / 5
    n = power.pairs_needed(dz, alpha)
    assert 40 <= n <= 80

    def rejection_rate(pairs):
        return np.mean([stats.wilcoxon(sim.normal(dz, 1.0, pairs)).pvalue < alpha for _ in range(600)])

    assert 0.72 <= rejection_rate(n) <= 0.88
    assert rejection_rate(8) < 0.2 and power.power_of(dz, 8, alpha) < 0.2


def test_effect_size_comes_back_from_the_bootstrap_ci(rng):
    d = rng.normal(np.log(0.9), 0.2, 200)
    low, high = analysis.bootstrap_ratio_ci(d)
    dz = power.effect_size(200, float(np.exp(d.mean())), low, high)
    assert dz == pytest.approx(d.mean() / d.std(ddof=1), rel=0.1)
    assert power.effect_size(1, 0.9, 0.8, 1.0) is None and power.effect_size(8, 0.9, float("nan"), 1.0) is None


def test_a_summary_says_what_does_not_hold_means_with_its_pairs(tmp_path, rng):
    """8 pairs of a small real effect: every "does not hold" comes with its power and the pairs needed."""
    matrices = {name: m[:8] for name, m in make_matrices(rng, drop_ab=0.9, kept_c=0.95).items()}
    _, results = verdicts(matrices)
    summary = build_summary(results, {"runs": 8, "social_runs": 8, "trials": TRIALS}, {})
    failing = [
        (arm, w)
        for arm, a in summary["arms"].items()
        for w, c in a["windows"].items()
        if c is not None and c["finding"] is not None and c["verdict"] == "does not hold"
    ]
    assert failing, "the fixture should give at least one 'does not hold'"
    notes = {(n["arm"], n["window"]): n for n in summary["does_not_hold"]}
    assert set(notes) == set(failing)
    for note in notes.values():
        assert note["pairs"] == 8 and note["alpha"] == pytest.approx(analysis.ALPHA / 5)
        assert note["power"] < 0.8 and (note["pairs_needed"] is None or note["pairs_needed"] > 8)
    text = render_markdown(summary)
    assert '"does not hold" is not "no effect"' in text
    arm, window = failing[0]
    assert f"- {arm}, {window} window (finding" in text and "pairs had a power of" in text


@pytest.mark.parametrize("arms, rows, cols", [(3, 1, 3), (4, 2, 2), (6, 2, 3), (9, 3, 3)])
def test_figure2_is_a_grid_not_a_strip(tmp_path, rng, arms, rows, cols):
    """Nine settings made a 4,968 x 504 strip; the panels go in rows of at most 3."""
    import struct
    from rig.experiment.figure import grid_shape

    settings = {
        "non-social": Setting("non-social"),
        **{f"s{k}": Setting(f"s{k}", magnitude=0.5, window=(20, 30)) for k in range(arms)},
    }
    matrices = {name: rng.uniform(100, 3000, size=(3, 40)) for name in settings}
    assert grid_shape(arms) == (rows, cols)
    plot_figure2(tmp_path / "f.png", matrices, settings, "non-social", "synthetic")
    width, height = struct.unpack(">II", (tmp_path / "f.png").read_bytes()[16:24])  # the PNG's IHDR
    assert width / height < 3.6, (width, height)  # the strip of nine was 9.9 times wider than high
    assert width == pytest.approx(4.6 * cols * 120, rel=0.02)  # 120 dpi, 4.6 inches a column


def test_figure2_draws_no_panel_for_settings_without_runs(tmp_path, rng):
    """--social-runs 0: the social settings have empty matrices; one panel shows the non-social runs."""
    import struct

    empty = {name: np.zeros((0, 1)) for name, s in SETTINGS.items() if s.social}
    matrices = {"non-social": rng.uniform(100, 3000, size=(200, 1)), **empty}
    figure = figure2(
        matrices,
        SETTINGS,
        "non-social",
        "a title long enough to be wrapped over several lines in a figure of one panel, which is 4.6 inches wide",
    )
    drawn = [ax for ax in figure.axes if ax.axison]
    assert len(drawn) == 1 and drawn[0].get_title() == "setting non-social (no social runs)"
    assert [t for t in drawn[0].get_xticks()] == [1]  # one trial: one tick, not 0.96, 0.98, ...
    plot_figure2(tmp_path / "f.png", matrices, SETTINGS, "non-social", "synthetic")
    width, _ = struct.unpack(">II", (tmp_path / "f.png").read_bytes()[16:24])
    assert width == pytest.approx(4.6 * 120, rel=0.02)


@pytest.mark.parametrize("arms", [0, 1, 3, 11, 12])
def test_figure2_fixed_layout_keeps_every_text_inside_the_figure_and_apart(rng, arms):
    """The fixed layout must hold what constrained layout made room for: wide y tick labels, the y label,
    titles, the wrapped suptitle; no panel's labels run into another panel."""
    names = [f"c-credit-b{k:03d}" for k in range(arms)]  # as long as the shipped c-credit-bias
    settings = {
        "non-social": Setting("non-social"),
        **{name: Setting(name, magnitude=2.0, window=(29, 45), learns_social_model=True) for name in names},
    }
    matrices = {name: rng.uniform(100, 40_000, size=(3, 50)) for name in settings}  # labels up to -10000
    title = (
        "variant default, seed 0, 200 non-social / 15 social runs, 200 trials, cap 50000, maze reference; "
        "observer: scripted (not human data)"
    )
    figure = figure2(matrices, settings, "non-social", title)
    renderer = figure.canvas.get_renderer()
    figure.draw(renderer)
    page = figure.bbox
    boxes = [ax.get_tightbbox(renderer) for ax in figure.axes if ax.axison]
    for box in [*boxes, figure._suptitle.get_window_extent(renderer)]:
        assert page.x0 <= box.x0 and box.x1 <= page.x1 and page.y0 <= box.y0 and box.y1 <= page.y1, box
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not a.overlaps(b), (a, b)
    title_box = figure._suptitle.get_window_extent(renderer)
    assert all(title_box.y0 >= box.y1 for box in boxes)
