"""The shipped emotion models on hand-computed sequences, PAD bounds under random input, and the registry."""

import math
import sys
import textwrap

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.config import ConfigError
from rig.emotion import (
    ENTRY_POINT_GROUP,
    Emotion,
    RollsModel,
    TDRLModel,
    Transition,
    create_model,
    known_models,
    model_parameters,
    register,
    unregister,
)
from rig.emotion.dynamics import GEBHARD_PAD, accumulate, pad_from_intensities, squash
from rig.messages import AgentStep

QUIET = Transition()  # nothing happens: no reward, no surprise, zero value


def g(x: float, scale: float) -> float:
    """The appraisal squashing written out, so expected values below are computed by hand."""
    return 1.0 - math.exp(-x / scale)


# --- Rolls -----------------------------------------------------------------------------------------


def test_rolls_reward_presented_gives_pleasure_that_decays():
    model = RollsModel(decay=0.9, reward_scale=2.0)
    food = Transition(env_reward=10.0, value=8.0, next_value=0.0, td_error=2.0, done=True)
    first = model.step(food)
    assert first.intensities["pleasure"] == pytest.approx(g(10, 2))
    # The food was predicted (V(s) = 8) and came: no frustration, no fear, no relief.
    assert first.intensities["frustration"] == first.intensities["fear"] == first.intensities["relief"] == 0
    assert first.pleasure > 0
    for k in range(1, 6):
        later = model.step(QUIET)
        assert later.intensities["pleasure"] == pytest.approx(g(10, 2) * 0.9**k)
    assert 0 < later.pleasure < first.pleasure


def test_rolls_omission_of_an_expected_reward_gives_frustration():
    model = RollsModel(decay=0.9, reward_scale=2.0)
    # V(s) = 8 predicted the food now, but the trial ended without it: delta = 0 + 0 - 8.
    omitted = model.step(Transition(value=8.0, next_value=0.0, td_error=-8.0, done=True))
    assert omitted.intensities["frustration"] == pytest.approx(g(8, 2))
    assert omitted.intensities["pleasure"] == 0
    assert omitted.pleasure < 0 and omitted.arousal > 0  # anger's corner of PAD: unpleasant, aroused
    # Part of the prediction delivered: only the missing part frustrates.
    model.reset()
    partial = model.step(Transition(env_reward=3.0, value=8.0, next_value=0.0, td_error=-5.0, done=True))
    assert partial.intensities["frustration"] == pytest.approx(g(5, 2))
    assert partial.intensities["pleasure"] == pytest.approx(g(3, 2))


def test_rolls_termination_of_a_reward_gives_frustration():
    model = RollsModel(decay=0.5, reward_scale=2.0)
    model.step(Transition(social_reward=2.0))  # a happy face while in the social cell
    ended = model.step(QUIET)  # the agent left the cell: the reward stream stopped
    assert ended.intensities["frustration"] == pytest.approx(g(2, 2))
    assert ended.intensities["pleasure"] == pytest.approx(0.5 * g(2, 2))


def test_rolls_punisher_presented_gives_fear_and_its_termination_relief():
    model = RollsModel(decay=0.9, reward_scale=2.0)
    scared = model.step(Transition(social_reward=-2.0))  # a fearful face: a punisher
    assert scared.intensities["fear"] == pytest.approx(g(2, 2))
    assert scared.intensities["relief"] == 0
    assert scared.pleasure < 0
    relieved = model.step(QUIET)  # the punisher stopped
    assert relieved.intensities["relief"] == pytest.approx(g(2, 2))
    assert relieved.intensities["fear"] == pytest.approx(0.9 * g(2, 2))
    assert relieved.dominance > scared.dominance  # relief's corner: more in control than fear


def test_rolls_repeated_punishers_accumulate_and_omitted_punisher_relieves():
    model = RollsModel(decay=0.9, reward_scale=2.0)
    once = model.step(Transition(social_reward=-2.0))
    twice = model.step(Transition(social_reward=-2.0))
    u = g(2, 2)
    assert twice.intensities["fear"] == pytest.approx(0.9 * u + (1 - 0.9 * u) * u)
    assert twice.intensities["fear"] > once.intensities["fear"]
    assert twice.intensities["relief"] == 0  # the punisher continued: nothing terminated
    # An expected punisher (V(s) = -4) that does not come: delta = +4 -> relief, no pleasure.
    model.reset()
    spared = model.step(Transition(value=-4.0, next_value=0.0, td_error=4.0, done=True))
    assert spared.intensities["relief"] == pytest.approx(g(4, 2))
    assert spared.intensities["pleasure"] == 0


def test_rolls_trial_end_forgets_what_was_being_received():
    model = RollsModel(decay=0.9, reward_scale=2.0)
    model.step(Transition(env_reward=10.0, td_error=10.0, done=True))
    first_of_next_trial = model.step(QUIET)
    assert first_of_next_trial.intensities["frustration"] == 0  # food ending a trial is not a termination


def test_rolls_negative_value_is_a_secondary_punisher():
    model = RollsModel(reward_scale=2.0)
    assert model.step(Transition(value=0.0, next_value=-1.0, td_error=-0.99)).intensities["fear"] == pytest.approx(
        g(1, 2)
    )


# --- TDRL ------------------------------------------------------------------------------------------


def test_tdrl_positive_td_error_gives_joy_that_decays():
    model = TDRLModel(decay=0.8, td_scale=1.0)
    first = model.step(Transition(env_reward=10.0, value=0.0, td_error=10.0, done=True))
    assert first.intensities["joy"] == pytest.approx(g(10, 1))
    assert first.intensities["distress"] == 0
    assert first.intensities["hope"] == first.intensities["fear"] == 0  # trial over: nothing to anticipate
    for k in range(1, 4):
        assert model.step(QUIET).intensities["joy"] == pytest.approx(g(10, 1) * 0.8**k)


def test_tdrl_negative_td_error_gives_distress():
    model = TDRLModel(decay=0.9, td_scale=1.0)
    worse = model.step(Transition(value=2.0, next_value=1.0, td_error=-1.01))
    assert worse.intensities["distress"] == pytest.approx(g(1.01, 1))
    assert worse.intensities["joy"] == 0


def test_tdrl_hope_and_fear_follow_the_value():
    model = TDRLModel(anticipation_decay=0.5, value_scale=5.0)
    h1 = model.step(Transition(value=0.0, next_value=5.0, td_error=4.95)).intensities["hope"]
    assert h1 == pytest.approx(0.5 * g(5, 5))
    h2 = model.step(Transition(value=5.0, next_value=5.0, td_error=-0.05)).intensities["hope"]
    assert h2 == pytest.approx(0.5 * h1 + 0.5 * g(5, 5))
    model.reset()
    afraid = model.step(Transition(value=0.0, next_value=-5.0, td_error=-4.95))
    assert afraid.intensities["fear"] == pytest.approx(0.5 * g(5, 5))
    assert afraid.intensities["hope"] == 0
    assert afraid.pleasure < 0


def test_reset_returns_to_neutral():
    for model in (RollsModel(), TDRLModel()):
        model.step(Transition(env_reward=10.0, td_error=10.0, next_value=3.0))
        model.reset()
        calm = model.step(QUIET)
        assert calm.pad == (0.0, 0.0, 0.0)
        assert set(calm.intensities.values()) == {0.0}


def test_transition_from_agent_step():
    step = AgentStep(
        session="s",
        setting="a",
        run=3,
        trial=21,
        step=7,
        x=1.0,
        y=2.0,
        heading=8,
        cell=(1, 2),
        action=0,
        env_reward=0.0,
        social_reward=2.0,
        value=1.5,
        next_value=2.0,
        td_error=2.48,
        preferences=[0.0] * 5,
        in_social_cell=True,
        paced=True,
        done=False,
    )
    t = Transition.from_step(step)
    assert (t.reward, t.value, t.next_value, t.td_error) == (2.0, 1.5, 2.0, 2.48)
    assert (t.run, t.trial, t.step) == (3, 21, 7)
    assert t.expected_reward == pytest.approx(2.0 - 2.48)
    assert Transition(next_value=4.0, done=True).bootstrap == 0.0
    assert Transition(value=math.nan, td_error=math.inf).value == 0.0


# --- bounds under random transitions ---------------------------------------------------------------

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(min_value=-20, max_value=20))
transitions = st.builds(
    Transition,
    env_reward=numbers,
    social_reward=numbers,
    value=numbers,
    next_value=numbers,
    td_error=numbers,
    done=st.booleans(),
)
models = st.sampled_from(["rolls", "tdrl"])
params = st.fixed_dictionaries({}, optional={"decay": st.floats(0, 0.999), "pad_gain": st.floats(0.01, 100)})


@settings(max_examples=150, deadline=None)
@given(name=models, chosen=params, sequence=st.lists(transitions, min_size=1, max_size=40))
def test_pad_and_intensities_stay_in_range(name, chosen, sequence):
    model = create_model(name, chosen)
    for t in sequence:
        e = model.step(t)
        assert all(-1.0 <= axis <= 1.0 for axis in e.pad), e
        assert all(0.0 <= v <= 1.0 for v in e.intensities.values()), e


@given(previous=st.floats(0, 1), impulse=st.floats(0, 1), decay=st.floats(0, 0.999))
def test_accumulate_stays_in_unit_interval(previous, impulse, decay):
    assert 0.0 <= accumulate(previous, impulse, decay) <= 1.0


def test_pad_blend_of_one_emotion_points_at_its_centre():
    p, a, d = pad_from_intensities({"fear": 1.0}, GEBHARD_PAD, gain=1.0)
    assert (p, a, d) == pytest.approx(tuple(math.tanh(x) for x in GEBHARD_PAD["fear"]))
    assert squash(0.0, 1.0) == 0.0 and squash(-3.0, 1.0) == 0.0


# --- registry --------------------------------------------------------------------------------------


def test_known_models_include_both_theories():
    assert {"rolls", "tdrl"} <= set(known_models())
    assert model_parameters("rolls") == {"decay": 0.9, "reward_scale": 2.0, "pad_gain": 2.0}


def test_unknown_model_names_the_key_and_lists_known_ones():
    with pytest.raises(ConfigError) as err:
        create_model("plutchik")
    text = str(err.value)
    assert "emotion.model" in text and "'plutchik'" in text and "rolls" in text and "tdrl" in text


@pytest.mark.parametrize(
    "params, key",
    [
        ({"decay": 1.0}, "emotion.params.decay"),
        ({"reward_scale": 0}, "emotion.params.reward_scale"),
        ({"speed": 1.0}, "emotion.params.speed"),
        ({"decay": "fast"}, "emotion.params.decay"),
    ],
)
def test_bad_parameters_name_the_key(params, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        create_model("rolls", params)


@pytest.fixture
def scratch_names():
    """Names a test registers; unregistered afterwards so that other tests see only real models."""
    names: list[str] = []
    yield names
    for name in names:
        unregister(name)


def test_register_adds_a_model_without_editing_the_registry(scratch_names):
    scratch_names += ["test-constant"]

    @register("test-constant")
    class Constant:
        def __init__(self, level: float = 0.5) -> None:
            self.level = level

        def reset(self) -> None:
            pass

        def step(self, transition: Transition) -> Emotion:
            return Emotion(self.level, 0.0, 0.0, {"calm": 1.0})

    assert "test-constant" in known_models()
    assert create_model("test-constant", {"level": 0.25}).step(QUIET).pleasure == 0.25
    with pytest.raises(ValueError, match="already registered"):
        register("test-constant")(RollsModel)
    with pytest.raises(ValueError, match="lower-case"):
        register("Bad Name")


def test_register_rejects_objects_that_are_not_models(scratch_names):
    scratch_names += ["test-not-a-model"]
    register("test-not-a-model")(lambda: object())
    with pytest.raises(ConfigError, match="lacks reset"):
        create_model("test-not-a-model")


def test_entry_point_plugins_are_discovered(tmp_path, monkeypatch):
    """A researcher's installed package (a real dist-info on sys.path) provides a model by entry point."""
    (tmp_path / "earl_test_plugin.py").write_text(
        textwrap.dedent("""
        from rig.emotion import Emotion

        class Gloomy:
            def __init__(self, depth: float = 0.5):
                self.depth = depth
            def reset(self):
                pass
            def step(self, transition):
                return Emotion(-self.depth, 0.0, 0.0, {"gloom": self.depth})
        """)
    )
    dist = tmp_path / "earl_test_plugin-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: earl-test-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(
        f"[{ENTRY_POINT_GROUP}]\ngloomy = earl_test_plugin:Gloomy\nbroken = earl_test_plugin_missing:Nothing\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        assert {"gloomy", "broken"} <= set(known_models())
        assert create_model("gloomy", {"depth": 0.75}).step(QUIET).pleasure == -0.75
        with pytest.raises(ConfigError, match="failed to load"):
            create_model("broken")
    finally:
        sys.modules.pop("earl_test_plugin", None)
