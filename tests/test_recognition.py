"""Sticker tracking and expression recognition on real OpenCV renders."""

import cv2
import numpy as np
import pytest

from rig.messages import EXPRESSIONS
from rig.recognition.evaluation import calibrate_synthetic, evaluate
from rig.recognition.face_geometry import canonical_prototypes
from rig.recognition.prototypes import Prototypes
from rig.recognition.recognizer import NO_FACE, Recognizer
from rig.recognition.synthetic import STICKER_RADIUS, FaceIdentity, FaceScene, random_scene, render
from rig.recognition.tracking import StickerTracker, TrackerSettings, label_nine


def cover(image, point, radius=STICKER_RADIUS + 3):
    """Hide one sticker, as a finger would (skin-coloured disc)."""
    cv2.circle(image, (round(point[0]), round(point[1])), int(radius), (150, 180, 225), -1)


def test_labels_match_the_true_stickers_under_head_motion_and_noise():
    rng = np.random.default_rng(10)
    tracker = StickerTracker()
    worst = 0.0
    for n in range(40):
        identity = FaceIdentity.random(n)
        image, true = render(
            {"happy": rng.random(), "fear": rng.random(), "neutral": rng.random()},
            random_scene(rng).with_(identity=identity),
            rng,
        )
        tracker.reset()
        c = tracker.track(image)
        assert c.complete and c.confidence == 1.0
        worst = max(worst, float(np.hypot(*(c.image_points - true).T).max()))
    assert worst < 1.5  # pixels: every sticker got its own label, centred


def test_labelling_is_independent_of_blob_order():
    _, true = render({"fear": 1.0}, FaceScene(roll_deg=25))
    shuffled = true[np.random.default_rng(0).permutation(9)]
    np.testing.assert_allclose(label_nine(shuffled), true)


def test_normalised_points_do_not_depend_on_position_roll_or_scale():
    tracker = StickerTracker()
    a = tracker.track(render({"happy": 1.0}, FaceScene())[0])
    b = tracker.track(render({"happy": 1.0}, FaceScene(center=(220, 300), roll_deg=-18, scale=0.75))[0])
    assert np.abs(a.points - b.points).max() < 0.03
    assert abs(b.roll - np.radians(-18)) < 0.02 and abs(b.scale / a.scale - 0.75) < 0.02


def test_a_hidden_sticker_gives_partial_tracking_after_a_full_frame():
    tracker = StickerTracker()
    scene = FaceScene()
    full, _ = render({"happy": 1.0}, scene)
    assert tracker.track(full).complete
    image, true = render({"happy": 1.0}, scene.with_(center=(325, 252)))
    cover(image, true[6])  # right mouth corner
    c = tracker.track(image)
    assert c.found and not c.complete
    assert c.confidence == pytest.approx(8 / 9)
    assert not c.present[6] and np.isnan(c.points[6]).all()
    np.testing.assert_allclose(c.image_points[c.present], true[c.present], atol=0.6)
    reading = Recognizer(Prototypes.built_in()).recognise(c)
    assert reading.dominant == "happy" and reading.confidence == pytest.approx(8 / 9)


def test_a_hidden_nose_is_followed_from_the_other_points():
    tracker = StickerTracker()
    tracker.track(render({"fear": 1.0}, FaceScene())[0])
    image, true = render({"fear": 1.0}, FaceScene(center=(330, 255)))
    cover(image, true[0])
    c = tracker.track(image)
    assert c.found and not c.present[0]
    assert Recognizer(Prototypes.built_in()).recognise(c).dominant == "fear"


def test_missing_stickers_without_a_recent_full_frame_mean_no_face():
    image, true = render({"neutral": 1.0}, FaceScene())
    cover(image, true[3])
    c = StickerTracker().track(image)
    assert not c.found and c.confidence == 0.0
    reading = Recognizer(Prototypes.built_in()).recognise(c)
    assert not reading.found and reading.intensities == NO_FACE and reading.dominant == "neutral"


def test_tracking_ends_after_track_frames_without_a_face():
    tracker = StickerTracker(TrackerSettings(track_frames=3))
    tracker.track(render({"neutral": 1.0}, FaceScene())[0])
    image, true = render({"neutral": 1.0}, FaceScene())
    cover(image, true[2])
    blank = np.zeros_like(image)
    assert [tracker.track(blank).found for _ in range(3)] == [False] * 3
    assert not tracker.track(image).found  # nothing recent to match the 8 stickers to


def test_a_covered_sticker_is_survived_for_seconds_while_the_head_moves():
    """90 frames (3 s at 30 fps) with the left brow's inner sticker covered, the head swaying and turning."""
    rng = np.random.default_rng(5)
    tracker = StickerTracker()
    recognizer = Recognizer(Prototypes.built_in())
    assert tracker.track(render({"neutral": 1.0}, FaceScene(), rng)[0]).complete
    correct = 0
    for n in range(90):
        t = n / 30
        expression = EXPRESSIONS[(n // 30) % 3]
        scene = FaceScene(
            center=(320 + 40 * np.sin(t), 250 + 20 * np.sin(1.3 * t)),
            roll_deg=10 * np.sin(0.8 * t),
            scale=1 + 0.1 * np.sin(0.5 * t),
            noise_sigma=3,
        )
        image, true = render({expression: 1.0}, scene, rng)
        cover(image, true[2])
        c = tracker.track(image)
        assert c.found and c.missing == ["brow_left_inner"] and c.confidence == pytest.approx(8 / 9)
        np.testing.assert_allclose(c.image_points[c.present], true[c.present], atol=0.8)
        correct += recognizer.recognise(c).dominant == expression
    assert correct >= 81  # 90 %


def test_a_large_jump_with_a_sticker_sized_distractor_falls_back_to_the_most_sticker_like_blobs():
    tracker = StickerTracker()
    assert tracker.track(render({"neutral": 1.0}, FaceScene(center=(200, 200)))[0]).complete
    image, true = render({"happy": 1.0}, FaceScene(center=(430, 300)))  # jumped beyond the matching gate
    cv2.circle(image, (600, 60), int(STICKER_RADIUS), (255, 60, 20), -1, cv2.LINE_AA)  # a 10th "sticker"
    cv2.rectangle(image, (40, 420), (48, 460), (255, 60, 20), -1)  # a blue pen: sticker-sized, not round
    c = tracker.track(image)
    assert c.complete
    np.testing.assert_allclose(c.image_points, true, atol=0.6)


def test_too_few_stickers_are_no_face_even_with_history():
    tracker = StickerTracker()
    tracker.track(render({"neutral": 1.0}, FaceScene())[0])
    image, true = render({"neutral": 1.0}, FaceScene())
    for k in (1, 2, 3, 4):  # all four brow stickers hidden: 5 left, fewer than min_points
        cover(image, true[k])
    assert not tracker.track(image).found


def test_extra_blue_blobs_are_ignored():
    image, true = render({"happy": 1.0}, FaceScene(), np.random.default_rng(4))
    cv2.rectangle(image, (10, 380), (150, 470), (255, 60, 20), -1)  # a big blue mug: too large
    cv2.circle(image, (600, 40), 1, (255, 60, 20), -1)  # a blue speck: too small
    c = StickerTracker().track(image)
    assert c.complete
    np.testing.assert_allclose(c.image_points, true, atol=0.6)


def test_a_sticker_sized_distractor_is_rejected_by_matching_the_last_face():
    tracker = StickerTracker()
    tracker.track(render({"neutral": 1.0}, FaceScene())[0])
    image, true = render({"neutral": 1.0}, FaceScene())
    cv2.circle(image, (560, 420), int(STICKER_RADIUS), (255, 60, 20), -1, cv2.LINE_AA)  # a 10th "sticker"
    c = tracker.track(image)
    assert c.complete
    np.testing.assert_allclose(c.image_points, true, atol=0.6)


@pytest.mark.parametrize(
    "image",
    [
        np.zeros((480, 640, 3), np.uint8),
        np.full((480, 640, 3), (255, 60, 20), np.uint8),  # the whole frame is blue
        np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8),
        np.zeros((0, 0, 3), np.uint8),
        np.zeros((480, 640), np.uint8),  # grey, not BGR
    ],
)
def test_garbage_frames_give_no_face_not_an_exception(image):
    c = StickerTracker().track(image)
    assert not c.found
    assert Recognizer(Prototypes.built_in()).recognise(c).intensities == NO_FACE


def test_nine_blobs_that_are_not_a_face_are_rejected():
    image = np.full((480, 640, 3), 120, np.uint8)
    for k in range(9):  # a row of blue dots
        cv2.circle(image, (60 + 60 * k, 240), 6, (255, 60, 20), -1)
    assert not StickerTracker().track(image).found


def test_wrong_hue_setting_finds_nothing_and_the_right_one_tracks():
    image, true = render({"happy": 1.0}, FaceScene(sticker_hue=175), np.random.default_rng(5))  # red
    assert not StickerTracker().track(image).found
    # The hue range 160..190 wraps around 180; red stickers need a saturation above the lips'.
    c = StickerTracker(TrackerSettings(sticker_hue=175, min_saturation=170)).track(image)
    assert c.complete
    np.testing.assert_allclose(c.image_points, true, atol=0.6)


def test_intensities_are_normalised_and_follow_the_distance_formula():
    tracker = StickerTracker()
    recognizer = Recognizer(Prototypes.built_in(), temperature=0.05)
    c = tracker.track(render({"happy": 1.0}, FaceScene())[0])
    reading = recognizer.recognise(c)
    assert sum(reading.intensities.values()) == pytest.approx(1.0)
    assert reading.dominant == "happy" and reading.intensities["happy"] > 0.8
    d = np.array([reading.distances[e] for e in EXPRESSIONS])
    expected = np.exp(-d / 0.05) / np.exp(-d / 0.05).sum()
    np.testing.assert_allclose([reading.intensities[e] for e in EXPRESSIONS], expected)
    w = np.array([0, 1, 1, 1, 1, 1.5, 1.5, 1, 1])
    happy = canonical_prototypes()["happy"]
    manual = np.sqrt((w * ((c.points - happy) ** 2).sum(axis=1)).sum() / w.sum())
    assert reading.distances["happy"] == pytest.approx(manual)


def test_blends_rank_the_stronger_expression_first():
    tracker, recognizer = StickerTracker(), Recognizer(Prototypes.built_in())
    for strong, weak in (("happy", "neutral"), ("fear", "neutral"), ("neutral", "happy"), ("neutral", "fear")):
        pure = recognizer.recognise(tracker.track(render({strong: 1.0}, FaceScene())[0]))
        mixed = recognizer.recognise(tracker.track(render({strong: 0.75, weak: 0.25}, FaceScene())[0]))
        assert mixed.dominant == strong
        assert mixed.intensities[weak] > pure.intensities[weak] + 0.01
    even = recognizer.recognise(tracker.track(render({"happy": 0.5, "neutral": 0.5}, FaceScene())[0]))
    assert abs(even.intensities["happy"] - even.intensities["neutral"]) < 0.2


def test_point_weights_decide_which_stickers_count():
    c = StickerTracker().track(render({"fear": 1.0}, FaceScene(identity=FaceIdentity.random(3)))[0])
    mouth_only = Recognizer(Prototypes.built_in(), weights=(0, 0, 0, 0, 0, 1, 1, 1, 1)).recognise(c)
    brows_only = Recognizer(Prototypes.built_in(), weights=(0, 1, 1, 1, 1, 0, 0, 0, 0)).recognise(c)
    assert mouth_only.distances["fear"] != pytest.approx(brows_only.distances["fear"])
    assert mouth_only.dominant == brows_only.dominant == "fear"
    with pytest.raises(ValueError):
        Recognizer(Prototypes.built_in(), weights=(1, 1))
    with pytest.raises(ValueError):
        Recognizer(Prototypes.built_in(), weights=(0,) * 9)


def test_accuracy_on_faces_not_used_for_calibration_with_noise_and_head_motion():
    """150 balanced test faces of a simulated user, after calibrating on other renders; chance is 33%."""
    rng = np.random.default_rng(2026)
    identity = FaceIdentity.random(77)
    prototypes = calibrate_synthetic(identity, rng, frames=8)
    result = evaluate(prototypes, identity, rng, per_expression=50, motion=1.0, noise=1.0)
    assert result.total == 150
    assert result.accuracy >= 0.90, result.table()
    assert (result.confusion.diagonal() >= 40).all(), result.table()  # no expression is sacrificed
