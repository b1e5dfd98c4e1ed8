"""The synthetic face source: stickers where the geometry says, expressions that move them, pose, hue."""

import time

import numpy as np
import pytest

from rig.recognition.face_geometry import NEUTRAL_POINTS, blend_points, normalise
from rig.recognition.sources import ExpressionScript, SyntheticFaceSource, parse_script
from rig.recognition.synthetic import MIN_STICKER_GAP, FaceIdentity, FaceScene, project, render
from rig.recognition.tracking import TrackerSettings, detect_blobs


def sticker_mask_centres(image, hue=110):
    blobs, _ = detect_blobs(image, TrackerSettings(sticker_hue=hue))
    return blobs


def nearest_error(found, true):
    return max(np.hypot(*(found - t).T).min() for t in true)


def test_frontal_neutral_face_has_nine_stickers_at_the_model_positions():
    image, centres = render({"neutral": 1.0}, FaceScene(), np.random.default_rng(0))
    assert image.shape == (480, 640, 3) and image.dtype == np.uint8
    np.testing.assert_allclose(centres, NEUTRAL_POINTS + (320, 250))
    found = sticker_mask_centres(image)
    assert len(found) == 9
    assert nearest_error(found, centres) < 0.5


def test_expressions_move_the_stickers_the_way_the_face_model_says():
    neutral, happy, fear = (render({e: 1.0}, FaceScene())[1] for e in ("neutral", "happy", "fear"))
    assert happy[5, 1] < neutral[5, 1] - 8 and happy[5, 0] < neutral[5, 0]  # left corner up and out
    assert (fear[1:5, 1] < neutral[1:5, 1] - 8).all()  # every brow sticker raised
    assert fear[8, 1] > neutral[8, 1] + 10  # jaw drop
    half = render({"happy": 0.5, "neutral": 0.5}, FaceScene())[1]
    np.testing.assert_allclose(half, (happy + neutral) / 2)


def test_blend_weights_are_normalised_and_empty_is_neutral():
    np.testing.assert_allclose(blend_points({"happy": 2.0}), blend_points({"happy": 1.0}))
    np.testing.assert_allclose(blend_points({}), NEUTRAL_POINTS)


def test_head_pose_moves_rotates_and_scales_but_normalisation_undoes_roll_and_scale():
    scene = FaceScene(center=(250, 200), roll_deg=20, scale=0.8)
    _, centres = render({"happy": 1.0}, scene)
    assert abs(centres[0, 0] - 250) < 1e-9 and abs(centres[0, 1] - 200) < 1e-9
    np.testing.assert_allclose(normalise(centres), normalise(blend_points({"happy": 1.0})), atol=1e-9)
    found = sticker_mask_centres(render({"happy": 1.0}, scene, np.random.default_rng(1))[0])
    assert len(found) == 9 and nearest_error(found, centres) < 0.5


def test_yaw_shifts_the_nose_more_than_the_face_plane():
    frontal = project(NEUTRAL_POINTS, FaceScene())
    turned = project(NEUTRAL_POINTS, FaceScene(yaw_deg=10))
    nose_shift = turned[0, 0] - frontal[0, 0]
    brow_shift = turned[1, 0] - frontal[1, 0]
    assert nose_shift > 3 and abs(brow_shift) < 1.5


def test_sticker_hue_is_configurable_and_only_found_at_that_hue():
    image, centres = render({"neutral": 1.0}, FaceScene(sticker_hue=60), np.random.default_rng(2))  # green
    assert len(sticker_mask_centres(image, hue=110)) == 0
    found = sticker_mask_centres(image, hue=60)
    assert len(found) == 9 and nearest_error(found, centres) < 0.5


def test_lighting_blur_and_noise_change_pixels_but_keep_stickers_trackable():
    rng = np.random.default_rng(3)
    clean, centres = render({"fear": 1.0}, FaceScene(), rng)
    rough, _ = render({"fear": 1.0}, FaceScene(gain=0.65, gradient=0.4, blur_sigma=1.2, noise_sigma=10), rng)
    assert np.abs(clean.astype(int) - rough.astype(int)).mean() > 10
    found = sticker_mask_centres(rough)
    assert len(found) == 9 and nearest_error(found, centres) < 1.0


def test_seeded_renders_are_reproducible():
    scene = FaceScene(noise_sigma=6)
    a = render({"happy": 1.0}, scene, np.random.default_rng(7))[0]
    b = render({"happy": 1.0}, scene, np.random.default_rng(7))[0]
    assert np.array_equal(a, b)


def test_random_identities_differ_and_never_let_stickers_touch():
    a, b = FaceIdentity.random(1), FaceIdentity.random(2)
    assert np.abs(a.base - b.base).max() > 1
    for seed in range(30):
        identity = FaceIdentity.random(seed)
        for expression in ("neutral", "happy", "fear"):
            points = blend_points({expression: 1.0}, identity.base, identity.amplitude)
            gaps = np.hypot(*(points[:, None] - points[None]).transpose(2, 0, 1))
            assert gaps[np.triu_indices(9, 1)].min() >= MIN_STICKER_GAP


@pytest.mark.parametrize(
    "text, expected",
    [
        ("neutral:2,happy:1.5", [({"neutral": 1.0}, 2.0), ({"happy": 1.0}, 1.5)]),
        ("happy=0.7+fear=0.3:1", [({"happy": 0.7, "fear": 0.3}, 1.0)]),
    ],
)
def test_expression_scripts_parse(text, expected):
    assert parse_script(text) == expected


@pytest.mark.parametrize("text", ["", "happy", "angry:1", "happy:0", "happy:-1", "happy:x"])
def test_bad_expression_scripts_are_refused(text):
    with pytest.raises(ValueError):
        parse_script(text)


def test_script_loops_over_time():
    script = ExpressionScript(parse_script("neutral:1,happy:2"))
    assert script.at(0.5) == {"neutral": 1.0}
    assert script.at(1.5) == {"happy": 1.0}
    assert script.at(3.2) == {"neutral": 1.0}


def test_synthetic_source_paces_frames_and_follows_set_expression():
    source = SyntheticFaceSource(fps=50, noise=0, motion=0)
    source.open()
    start = time.monotonic()
    frames = [source.read() for _ in range(10)]
    elapsed = time.monotonic() - start
    assert elapsed >= 9 / 50 * 0.9  # paced like a 50 fps camera, not as fast as it can render
    assert [f.index for f in frames] == list(range(1, 11))
    assert source.last_blend == {"neutral": 1.0}
    source.set_expression({"fear": 1.0})
    frame = source.read()
    assert source.last_blend == {"fear": 1.0}
    found = sticker_mask_centres(frame.image)
    fear_centres = render({"fear": 1.0}, source.scene_at(0.0))[1]
    assert nearest_error(found, fear_centres) < 0.6
    source.close()
