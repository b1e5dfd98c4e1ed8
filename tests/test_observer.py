"""The scripted observer against headings worked out by hand.

At the social cell's centre (70, 70) of the reference maze the shortest path to the food leaves for the
wall corner (60, 100): angle atan2(-30, -10) = -108.43 degrees. Heading h points at 22.5*h degrees, so
h = 10..13 (-135, -112.5, -90, -67.5) are within 45 degrees, h = 8, 9, 14, 15 (71.6, 49.0, 63.4, 85.9 off)
are neutral and h = 0..7 (more than 90 off) are fear.
"""

import math

import pytest
import torch

from rig.world.scripted_observer import LABEL, ScriptedObserver
from rig.world.maze import load_maze, parse_maze


@pytest.fixture(scope="module")
def observer() -> ScriptedObserver:
    return ScriptedObserver(load_maze("reference"))


def test_reactions_at_the_social_cell_centre_for_every_heading(observer):
    headings = torch.arange(16)
    human = observer(torch.full((16,), 70.0), torch.full((16,), 70.0), headings)
    expected = [-1] * 8 + [0, 0, 1, 1, 1, 1, 0, 0]
    assert human.tolist() == expected
    assert human.dtype == torch.long


def test_one_agent_expression_names(observer):
    assert observer.expression(70.0, 70.0, 12) == "happy"
    assert observer.expression(70.0, 70.0, 4) == "fear"
    assert observer.expression(70.0, 70.0, 15) == "neutral"


def test_neutral_outside_the_social_cell_whatever_the_heading(observer):
    # The start (150, 70) and the bottom corridor (110, 130): heading away from the food, still neutral.
    for x, y in ((150.0, 70.0), (110.0, 130.0), (30.0, 130.0), (-3.0, 70.0)):
        human = observer(torch.full((16,), x), torch.full((16,), y), torch.arange(16))
        assert (human == 0).all()


def test_batch_mixes_agents_in_and_out_of_the_social_cell(observer):
    x = torch.tensor([70.0, 150.0, 65.0, 75.0])
    y = torch.tensor([70.0, 70.0, 62.0, 78.0])
    heading = torch.tensor([12, 12, 4, 11])
    assert observer(x, y, heading).tolist() == [1, 0, -1, 1]


def test_thresholds_are_inclusive_at_45_and_exclusive_at_90_degrees():
    # A straight corridor: from the social cell the path runs due west (180 degrees) to the food.
    observer = ScriptedObserver(parse_maze("#######\n#Fe..b#\n#######\n", name="corridor"))
    heading = torch.arange(16)
    human = observer(torch.full((16,), 50.0), torch.full((16,), 30.0), heading)
    off = [abs((22.5 * h - 180 + 180) % 360 - 180) for h in range(16)]
    expected = [1 if o <= 45 else (-1 if o > 90 else 0) for o in off]
    assert human.tolist() == expected
    assert human[6] == 1 and human[10] == 1  # exactly 45 degrees off
    assert human[4] == 0 and human[12] == 0  # exactly 90 degrees off


def test_angle_off_path_is_in_zero_to_pi(observer):
    x = torch.rand(500) * 200
    y = torch.rand(500) * 160
    off = observer.angle_off_path(x, y, torch.randint(0, 16, (500,)))
    defined = off[~torch.isnan(off)]
    assert len(defined) > 50 and (defined >= 0).all() and (defined <= math.pi + 1e-6).all()


def test_results_are_labelled_scripted(observer):
    assert observer.label == LABEL == "scripted"
