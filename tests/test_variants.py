"""Variant lookup and validation."""

import pytest

import dataclasses

from rig.agent.variants import PAPER, VARIANTS, Variant, get_variant, stored_variant
from rig.config import ConfigError


def test_paper_is_design_section_3_as_written():
    paper = get_variant("paper")
    assert paper == PAPER and paper.compensation and paper.preference_clip == 0
    assert (paper.value_lr_scale, paper.untrained_decay, paper.beta_gain, paper.value_trace) == (1.0, 0.0, 1.0, 0.0)
    assert not paper.actor_critic and not paper.centre_inputs


def test_default_exists_and_differs_from_paper():
    assert {"paper", "default"} <= set(VARIANTS)
    assert get_variant("default") != get_variant("paper")


def test_unknown_name_lists_allowed():
    with pytest.raises(ConfigError, match=r"unknown learner variant 'nope'; allowed: paper, .*default"):
        get_variant("nope")


@pytest.mark.parametrize(
    "changes,key",
    [
        (dict(preference_clip=-1), "preference_clip"),
        (dict(value_lr_scale=0), "value_lr_scale"),
        (dict(untrained_decay=2), "untrained_decay"),
        (dict(beta_gain=0), "beta_gain"),
        (dict(value_trace=1.0, compensation=False), "value_trace"),
        (dict(value_trace=0.5), "needs compensation = False"),
        (dict(beta_end=0), "beta_end"),
        (dict(lr_end=0), "lr_end"),
    ],
)
def test_bad_switches_are_refused_by_name(changes, key):
    with pytest.raises(ConfigError, match=key):
        Variant("bad", **changes)


def test_a_stored_variant_from_before_a_switch_gets_its_default():
    old = dataclasses.asdict(get_variant("default"))
    del old["beta_end"], old["lr_end"]  # as a checkpoint made before the schedule switches holds it
    assert stored_variant(old) == dataclasses.asdict(get_variant("default"))
