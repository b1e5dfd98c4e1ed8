"""The equivalence gate: through the real camera path (router, camera and agent as processes, frame per
move), the ideal observer gives the learner exactly what the offline protocol gives it, so live run k
equals offline run k trial by trial. On a small maze (trials of tens to hundreds of steps, so 60 trials
take seconds); `earl gate` runs the same on the reference maze (docs/experiments.md has its figures)."""

from concurrent.futures import ThreadPoolExecutor

import pytest

from rig.experiment.gate import compare, run_arm

CORRIDOR = """\
#########
#F...e.b#
#.#######
#########
"""
ARMS = ("a", "b", "c", "c-policy-bias")


@pytest.mark.slow
def test_live_run_equals_offline_run_through_trial_30_for_four_settings(tmp_path):
    maze = tmp_path / "corridor.txt"
    maze.write_text(CORRIDOR)
    with ThreadPoolExecutor(2) as pool:
        results = list(
            pool.map(
                lambda arm: run_arm(arm, tmp_path / "gate", maze=str(maze), cap=1000, through=30, stall_s=600.0), ARMS
            )
        )
    for result in results:
        assert result.agrees, f"{result.arm}: " + "\n".join(result.differences[:10])
        events = sum(r["social_events"] for r in result.live)
        assert events >= 10, f"{result.arm}: only {events} social events; the gate proves too little"
        # every paced step was judged by the recognised frame of its own move, nothing else
        assert result.paced_steps > 0 and result.face_judged == result.paced_steps, result.arm


def test_compare_names_the_first_trials_that_differ():
    row = {"trial": 1, "steps": 10, "capped": False, "social_events": 2, "env_reward": 10.0, "social_reward": 1.0}
    assert compare([row], [row], 1) == []
    other = dict(row, social_events=1, social_reward=0.5)
    (line,) = compare([row], [other], 1)
    assert line.startswith("trial 1:") and "social_events live 2 offline 1" in line and "social_reward" in line
    assert compare([row], [dict(row, social_reward=1.0 + 1e-6)], 1) == []  # float32 against float64
    assert compare([row], [row], 2) == ["rows: live has 1, offline 1, wanted 2"]
