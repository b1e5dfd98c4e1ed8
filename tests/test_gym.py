"""The Gymnasium env over the single-agent world."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rig.world  # noqa: F401  (registers the env)
from rig.world import ENV_ID
from rig.world.gym_env import ContinuousGridworldEnv


def test_registered_and_passes_env_checker():
    env = gymnasium.make(ENV_ID)
    check_env(env.unwrapped)
    assert env.observation_space == gymnasium.spaces.Box(0.0, 1.0, (24,), np.float32)
    assert env.action_space == gymnasium.spaces.Discrete(5)


def test_reset_gives_start_percept_and_pose():
    env = ContinuousGridworldEnv()
    obs, info = env.reset(seed=3)
    assert obs.shape == (24,) and obs.dtype == np.float32
    assert (info["x"], info["y"], info["heading"]) == (150.0, 70.0, 8)
    assert obs[0] == 1.0  # path straight ahead


def test_food_terminates_with_reward_ten():
    env = ContinuousGridworldEnv()
    env.reset()
    env.world.x, env.world.y, env.world.heading = 41.0, 130.0, 8
    _, reward, terminated, truncated, info = env.step(0)
    assert (reward, terminated, truncated, info["cell"]) == (10.0, True, False, (1, 6))


def test_truncates_at_max_steps_and_rejects_bad_actions():
    env = ContinuousGridworldEnv(max_steps=4)
    env.reset()
    flags = [env.step(1)[2:4] for _ in range(4)]  # turning in place never finds food
    assert flags == [(False, False)] * 3 + [(False, True)]
    with pytest.raises(ValueError, match="0..4"):
        env.step(7)


def test_ansi_render_marks_agent_heading():
    env = ContinuousGridworldEnv(render_mode="ansi")
    env.reset()
    text = env.render()
    assert text.splitlines()[3] == "###e...←##"
