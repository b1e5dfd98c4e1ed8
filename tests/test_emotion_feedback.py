"""Emotion -> learning: the pure mapping, and that each switch changes what a real learner does."""

import math

import numpy as np
import pytest

from rig.agent.live import LiveRun
from rig.config import ConfigError, EmotionSection, load_config
from rig.emotion import NEUTRAL, Feedback, Transition, create_model, feedback
from rig.settings import get_setting
from rig.messages import EmotionState
from rig.world.maze import load_maze


def state(pleasure: float = 0.0, arousal: float = 0.0, dominance: float = 0.0) -> EmotionState:
    return EmotionState(model="test", pleasure=pleasure, arousal=arousal, dominance=dominance)


def test_everything_off_is_neutral_whatever_the_emotion():
    off = EmotionSection(as_intrinsic_reward=False, as_meta_parameter="none")
    for s in (state(1, 1, 1), state(-1, -1, -1), state(0.3, -0.7, 0.1), None):
        assert feedback(s, off) == NEUTRAL == Feedback(0.0, 1.0, 1.0)


def test_intrinsic_reward_is_scaled_pleasure():
    cfg = EmotionSection(as_intrinsic_reward=True, intrinsic_reward_scale=0.5)
    assert feedback(state(pleasure=0.8, arousal=0.9), cfg) == Feedback(extra_reward=0.4)
    assert feedback(state(pleasure=-0.6), cfg).extra_reward == pytest.approx(-0.3)
    assert feedback(None, cfg) == NEUTRAL  # nothing received yet


def test_beta_follows_pleasure_and_learning_rate_follows_arousal():
    beta = EmotionSection(as_meta_parameter="beta", meta_parameter_scale=0.5)
    assert feedback(state(pleasure=0.4, arousal=-1.0), beta) == Feedback(beta_scale=1.2)
    assert feedback(state(pleasure=-1.0), beta).beta_scale == pytest.approx(0.5)
    rate = EmotionSection(as_meta_parameter="learning_rate", meta_parameter_scale=1.0)
    assert feedback(state(pleasure=0.9, arousal=-0.25), rate) == Feedback(lr_scale=0.75)


def test_bad_axes_are_made_safe():
    cfg = EmotionSection(
        as_intrinsic_reward=True, intrinsic_reward_scale=1.0, as_meta_parameter="beta", meta_parameter_scale=1.0
    )
    # Out of range (a sender not using this codebase) is clamped; nan reads as neutral.
    assert feedback(state(pleasure=7.0), cfg) == Feedback(extra_reward=1.0, beta_scale=2.0)
    assert feedback(state(pleasure=math.nan), cfg) == NEUTRAL
    assert feedback(state(pleasure=-math.inf), cfg) == NEUTRAL
    assert feedback(state(pleasure=-5.0), cfg).beta_scale == 0.0  # never negative


def test_emotion_config_is_validated_with_the_key_named():
    with pytest.raises(ConfigError, match=r"emotion\.as_meta_parameter"):
        load_config(overrides=["emotion.as_meta_parameter=temperature"])
    with pytest.raises(ConfigError, match=r"emotion\.meta_parameter_scale"):
        load_config(overrides=["emotion.meta_parameter_scale=1.5"])
    assert load_config(overrides=["emotion.params={decay=0.5}"]).emotion.params == {"decay": 0.5}


# --- the switches on a real learner (LiveRun, the live agent's engine), no bus ----------------------

STEPS = 200
SEED = 3


def drive(cfg: EmotionSection | None, steps: int = STEPS) -> tuple[list[int], dict[str, np.ndarray]]:
    """Run a LiveRun for `steps`, as the agent process does: the latest emotion's feedback before each
    action, the model fed each learned transition. `cfg=None`: no emotion model at all."""
    run = LiveRun(load_maze("reference"), get_setting("non-social"), seed=SEED)
    model = create_model(cfg.model, cfg.params) if cfg is not None else None
    latest: EmotionState | None = None
    actions = []
    for _ in range(steps):
        if model is None:
            pending = run.act()
            result = run.learn(0.0)
        else:
            fb = feedback(latest, cfg)
            run.set_meta(beta_scale=fb.beta_scale, lr_scale=fb.lr_scale)
            pending = run.act()
            result = run.learn(0.0, extra_reward=fb.extra_reward)
            emotion = model.step(
                Transition(
                    env_reward=pending.env_reward,
                    social_reward=result.social_reward,
                    value=result.value,
                    next_value=result.next_value,
                    td_error=result.td_error,
                    done=pending.done,
                )
            )
            latest = emotion.to_message(cfg.model)
        actions.append(pending.action)
    return actions, run.weights()


@pytest.fixture(scope="module")
def without_emotion():
    return drive(None)


def same_weights(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("model", ["tdrl", "rolls"])
def test_switched_off_is_identical_to_no_emotion_at_all(without_emotion, model):
    actions, weights = drive(
        EmotionSection(model=model, as_expression=True, as_intrinsic_reward=False, as_meta_parameter="none")
    )
    assert actions == without_emotion[0]
    assert same_weights(weights, without_emotion[1])


@pytest.mark.parametrize(
    "cfg",
    [
        EmotionSection(model="tdrl", as_intrinsic_reward=True, intrinsic_reward_scale=0.1),
        EmotionSection(model="rolls", as_intrinsic_reward=True, intrinsic_reward_scale=0.1),
        EmotionSection(model="rolls", as_meta_parameter="beta", meta_parameter_scale=1.0),
        EmotionSection(model="rolls", as_meta_parameter="learning_rate", meta_parameter_scale=0.5),
    ],
    ids=["intrinsic-tdrl", "intrinsic-rolls", "beta-rolls", "learning-rate-rolls"],
)
def test_each_switch_changes_what_the_agent_does(without_emotion, cfg):
    actions, weights = drive(cfg)
    assert actions != without_emotion[0]
    assert not same_weights(weights, without_emotion[1])
