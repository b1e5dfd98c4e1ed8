"""The markerless tracker: dlib's 68 landmarks on a real photograph (skimage's astronaut), warped to
happy- and fear-like geometry. This checks the chain on geometry it was not calibrated on; it says
nothing about accuracy on real people's expressions."""

import subprocess
import sys

import numpy as np
import pytest

from rig.config import ConfigError, build_config
from rig.recognition.evaluation import calibrate_renders, cuts_and_jumps, evaluate_renders, evaluate_sequence
from rig.recognition.face_geometry import POINT_NAMES
from rig.recognition.from_config import make_tracker
from rig.recognition.landmarks import STICKER_LANDMARKS, LandmarkTracker
from rig.recognition.photo_face import no_face_frame, photograph, render_photo
from rig.recognition.synthetic import FaceScene, random_scene


def photo_renderer(motion, noise):
    return lambda expression, rng: render_photo({expression: 1.0}, random_scene(rng, motion=motion, noise=noise), rng)


def test_the_nine_points_are_read_off_the_landmarks_in_sticker_order():
    tracker = LandmarkTracker()
    c = tracker.track(render_photo({"neutral": 1.0}, FaceScene()))
    assert c.complete and c.confidence == 1.0
    np.testing.assert_allclose(c.image_points, tracker.last_landmarks[list(STICKER_LANDMARKS)])
    p = dict(zip(POINT_NAMES, c.image_points))
    assert p["brow_left_outer"][0] < p["brow_left_inner"][0] < p["brow_right_inner"][0] < p["brow_right_outer"][0]
    assert max(p[n][1] for n in POINT_NAMES if n.startswith("brow")) < p["nose"][1] < p["upper_lip"][1]
    assert p["upper_lip"][1] < p["lower_lip"][1] and p["mouth_left"][0] < p["nose"][0] < p["mouth_right"][0]


def test_the_detector_runs_every_n_frames_and_landmarks_follow_the_head_in_between():
    tracker, fresh = LandmarkTracker(detect_every=5), LandmarkTracker(detect_every=1)
    worst = 0.0
    for n in range(10):
        image = render_photo({"happy": 1.0}, FaceScene(center=(320 + 3 * n, 250 + n), roll_deg=0.5 * n))
        carried = tracker.track(image)
        detected = fresh.track(image)
        assert carried.found
        worst = max(worst, float(np.abs(carried.image_points - detected.image_points).max()))
    assert tracker.detections == 2 and fresh.detections == 10
    assert worst < 3.0  # pixels: tracking in a carried box finds the same points as a fresh detection


@pytest.mark.parametrize(
    "image",
    [
        np.zeros((480, 640, 3), np.uint8),
        np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8),
        np.zeros((0, 0, 3), np.uint8),
        np.zeros((480, 640), np.uint8),
    ],
)
def test_no_face_and_garbage_frames_give_no_face(image):
    assert not LandmarkTracker().track(image).found


def test_a_face_that_leaves_is_lost_at_once_not_at_the_next_detection():
    tracker = LandmarkTracker(detect_every=30)
    assert tracker.track(render_photo({"neutral": 1.0}, FaceScene())).found
    assert tracker.track(render_photo({"neutral": 1.0}, FaceScene(center=(321, 250)))).found  # carried
    assert not tracker.track(np.full((480, 640, 3), 128, np.uint8)).found  # the presence check, same frame
    assert not tracker.track(no_face_frame(np.random.default_rng(0))).found


@pytest.mark.parametrize("check", [True, False])
def test_cuts_to_no_face_frames_and_head_jumps_on_a_landmark_video(check):
    """Issue: between detections nothing checked the face was still there: cuts to frames without a face
    read as expressions, and after a jump wrong landmarks were tracked until the next detection."""
    rng = np.random.default_rng(2027)
    prototypes = calibrate_renders(photo_renderer(0.3, 0.5), LandmarkTracker(detect_every=1), rng, frames=3)
    frames = cuts_and_jumps(
        lambda e, scene, r: render_photo({e: 1.0}, scene, r),
        no_face_frame,
        rng,
        segments=6,
        per_segment=22,
        cut_frames=6,
    )
    result = evaluate_sequence(prototypes, frames, LandmarkTracker(detect_every=10, check_presence=check))
    if check:
        assert result.no_face_read == 0 and result.face_missed == 0, result.line()
        assert result.correct >= 0.97 * result.face_frames, result.line()
    else:  # what the check is for: without it this very video reads cut frames as a face
        assert result.no_face_read > 0, result.line()


def test_calibrated_landmarks_recognise_warped_expressions_under_head_motion_and_noise():
    tracker = LandmarkTracker(detect_every=1)
    prototypes = calibrate_renders(photo_renderer(0.3, 0.5), tracker, np.random.default_rng(1), frames=5)
    result = evaluate_renders(prototypes, photo_renderer(1.0, 1.0), tracker, np.random.default_rng(2), per_expression=8)
    assert result.no_face == 0 and result.accuracy >= 0.9, result.table()


def test_the_camera_builds_the_tracker_named_by_the_config():
    assert isinstance(make_tracker(build_config({"camera": {"tracker": "landmarks"}}).camera), LandmarkTracker)
    with pytest.raises(ConfigError, match="camera.tracker"):
        build_config({"camera": {"tracker": "eyes"}})


def test_the_sticker_camera_does_not_load_dlib():
    code = (
        "import sys, processes.camera, rig.recognition.from_config as f, rig.config as c; "
        "f.make_tracker(c.build_config({}).camera); print('dlib' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "False", out.stderr


def test_the_photograph_is_warped_only_where_the_expression_moves_the_face():
    image, landmarks = photograph()
    happy = render_photo({"happy": 1.0}, FaceScene(center=(256, 256), width=512, height=512, scale=1 / 1.8))
    neutral = render_photo({"neutral": 1.0}, FaceScene(center=(256, 256), width=512, height=512, scale=1 / 1.8))
    difference = np.abs(happy.astype(int) - neutral.astype(int)).sum(axis=2)
    mouth = landmarks[48:68].mean(axis=0).astype(int)
    assert difference[mouth[1] - 10 : mouth[1] + 10, mouth[0] - 30 : mouth[0] + 30].mean() > 5
    assert difference[:40].mean() < 1  # the top of the image (background) did not move
