"""`earl plan`: power by simulated studies over virtual participants, with `earl reproduce`'s analysis."""

import csv
import json

import numpy as np

from rig.experiment import plan
from rig.experiment.analysis import wilcoxon_p


def test_power_grows_with_n_for_a_real_effect_and_stays_low_without_one():
    rng = np.random.default_rng(2)
    windows = [
        ("helps", "after", 3, rng.normal(-0.3, 0.4, 60)),  # ratio about 0.74
        ("nothing", "during", 1, rng.normal(0.0, 0.4, 60)),
    ]
    power = plan.simulate_power(windows, (4, 12, 40), simulations=200, progress=False)
    helps, nothing = power[("helps", "after")], power[("nothing", "during")]
    assert helps[4] == 0.0  # Wilcoxon with 4 pairs cannot reach p < 0.05 (two-sided exact minimum 0.125)
    assert helps[12] < helps[40] and helps[40] > 0.9
    assert max(nothing.values()) < 0.25
    assert plan.n_for_power(helps) <= 40 and plan.n_for_power(nothing) is None


def test_n_for_power_is_where_the_curve_stays_above_the_target():
    assert plan.n_for_power({4: 0.1, 8: 0.85, 12: 0.7, 16: 0.9, 20: 0.95}) == 16
    assert plan.n_for_power({4: 0.9}) == 4
    assert plan.n_for_power({4: 0.1, 8: 0.5}) is None


def test_a_study_without_ties_gets_the_exact_test_of_earl_reproduce():
    d = np.random.default_rng(3).normal(-0.5, 0.5, 30)
    windows = [("arm", "after", 3, d)]
    pick = np.arange(10)  # distinct participants: no ties
    verdict = plan._study_verdicts(windows, pick)
    p = wilcoxon_p(d[pick])
    assert verdict == (["holds"] if p < 0.05 and d[pick].mean() < 0 else ["not shown"])


def test_earl_plan_end_to_end(tmp_path):
    out = tmp_path / "plan"
    argv = [
        "--out",
        str(out),
        "--arms",
        "a-policy",
        "--population",
        "typical",
        "--pool",
        "4",
        "--sizes",
        "4",
        "--simulations",
        "10",
        "--stop-after-trial",
        "32",
        "--threads",
        "2",
        "--no-progress",
    ]
    assert plan.main(argv) == 0
    summary = json.loads((out / "plan.json").read_text())
    assert [(w["arm"], w["window"]) for w in summary["windows"]] == [("a-policy", "during"), ("a-policy", "post")]
    assert all(set(w["power"]) == {"4"} for w in summary["windows"])
    with open(out / "power.csv") as f:
        assert len(list(csv.DictReader(f))) == 2
    assert (out / "power.png").stat().st_size > 1000
    assert "N for 80% power" in (out / "plan.md").read_text()
    assert plan.main(argv) == 0  # a second run continues the finished runs and rewrites the plan
    assert plan.main(["--out", str(tmp_path / "bad"), "--arms", "nothing", "--population", "typical"]) == 2
