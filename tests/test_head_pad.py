"""PAD -> head pose mapping (rig.head.pad)."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_protocol.joints import JOINT_NAMES, NEUTRAL_RGB
from rig.head.pad import EMOTIONS, NEUTRAL_POSE, pad_to_pose

# In pose space a unit is a joint's half range: 0.5 is a quarter of a joint's travel on one joint, or
# about 0.2 on each of six, plainly visible on a head the size of a football.
MIN_DISTANCE = 0.5
MIN_JOINT_DISTANCE = 0.4  # without the eye colour: the face alone tells them apart


@pytest.mark.parametrize("a, b", list(itertools.combinations(EMOTIONS, 2)))
def test_named_emotions_give_visibly_different_poses(a, b):
    pa, pb = pad_to_pose(*EMOTIONS[a]), pad_to_pose(*EMOTIONS[b])
    assert np.linalg.norm(pa.vector() - pb.vector()) > MIN_DISTANCE
    ja = np.array([pa.joints[n] for n in JOINT_NAMES])
    jb = np.array([pb.joints[n] for n in JOINT_NAMES])
    assert np.linalg.norm(ja - jb) > MIN_JOINT_DISTANCE


def test_the_six_emotions_are_the_literature_ones():
    assert set(EMOTIONS) == {"happy", "afraid", "angry", "relaxed", "bored", "surprised"}
    assert EMOTIONS["angry"] == (-0.51, 0.59, 0.25)
    assert EMOTIONS["bored"] == (-0.65, -0.62, -0.33)


def test_neutral_pad_is_the_firmware_neutral():
    assert pad_to_pose(0, 0, 0) == NEUTRAL_POSE
    assert NEUTRAL_POSE.rgb == NEUTRAL_RGB


def test_expressions_read_the_right_way():
    happy, bored, afraid, surprised = (
        pad_to_pose(*EMOTIONS[name]) for name in ("happy", "bored", "afraid", "surprised")
    )
    assert happy.joints["lips"] > 0.5 > -0.5 > afraid.joints["lips"]  # smile / frown
    assert bored.joints["left_eyelid"] < 0 < surprised.joints["left_eyelid"]  # droopy / wide
    assert bored.joints["left_ear"] < 0 < happy.joints["left_ear"]
    assert sum(bored.rgb) < sum(surprised.rgb)  # calm eyes glow dimly


pad_value = st.floats(-1, 1)


@given(pad_value, pad_value, pad_value)
def test_poses_stay_in_range(p, a, d):
    pose = pad_to_pose(p, a, d)
    assert set(pose.joints) == set(JOINT_NAMES)
    assert all(-1 <= v <= 1 for v in pose.joints.values())
    assert all(0 <= c <= 255 for c in pose.rgb)


@given(pad_value, pad_value, pad_value, st.floats(-0.01, 0.01), st.floats(-0.01, 0.01), st.floats(-0.01, 0.01))
def test_mapping_is_continuous(p, a, d, dp, da, dd):
    """No seams: a PAD step s (at most 0.01 per axis) moves the joints by at most 2 s and each colour
    channel by at most 3 * 255 * s counts, plus one for rounding (measured worst cases: 1.6 s, 1.4 * 255 s)."""
    step = math.sqrt(dp * dp + da * da + dd * dd)
    here, there = pad_to_pose(p, a, d), pad_to_pose(p + dp, a + da, d + dd)
    joints = np.array([here.joints[n] - there.joints[n] for n in JOINT_NAMES])
    assert np.linalg.norm(joints) <= 2.0 * step + 1e-9
    colour = np.abs(np.array(here.rgb) - np.array(there.rgb))
    assert colour.max() <= 255 * 3 * step + 1


def test_out_of_range_and_nan_are_clipped():
    assert pad_to_pose(5, -5, 5) == pad_to_pose(1, -1, 1)
    assert pad_to_pose(float("nan"), 0, 0) == NEUTRAL_POSE
