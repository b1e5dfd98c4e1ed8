"""Recognition on a recorded video: `earl recognise` (every frame, deterministic) and
`earl calibrate --from-video` (ranges checked like the live wizard's captures)."""

import csv
import subprocess
import sys

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from rig.config import build_config
from rig.messages import EXPRESSIONS
from rig.recognition.calibrate_cli import main as calibrate_main
from rig.recognition.from_config import make_source
from rig.recognition.grabber import LatestFrameGrabber
from rig.recognition.offline import FrameRange, VideoError, parse_range
from rig.recognition.prototypes import CalibrationStore
from rig.recognition.recognise_cli import main as recognise_main
from rig.recognition.sources import VideoFileSource
from rig.recognition.synthetic import FaceIdentity, FaceScene, random_scene, render
from rig.recognition.tracking import StickerTracker

FRAMES_PER_EXPRESSION = 200  # the video: neutral 0-199, happy 200-399, fear 400-599 (30 fps, MJPG)


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """600 frames of simulated user 3, 320x240: 20 renders per expression (head motion, noise), each held
    10 frames, written as Motion-JPEG as a webcam recorder would."""
    path = tmp_path_factory.mktemp("video") / "session.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (320, 240))
    rng = np.random.default_rng(7)
    base = FaceScene(width=320, height=240, center=(160, 125), scale=0.5, identity=FaceIdentity.random(3))
    for expression in EXPRESSIONS:
        for _ in range(FRAMES_PER_EXPRESSION // 10):
            image, _ = render({expression: 1.0}, random_scene(rng, base, motion=0.15, noise=0.3), rng)
            for _ in range(10):
                writer.write(image)
    writer.release()
    return path


def earl(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "rig.cli", *args], capture_output=True, text=True, timeout=120, cwd=cwd
    )


def test_recognise_processes_every_frame_and_twice_gives_identical_output(video, tmp_path):
    outputs = []
    for n in range(2):
        out = tmp_path / f"run{n}.csv"
        proc = earl("recognise", str(video), "--out", str(out), "--set", f"camera.calibration_dir='{tmp_path}'")
        assert proc.returncode == 0, proc.stdout + proc.stderr
        outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1]
    rows = list(csv.DictReader(outputs[0].decode().splitlines()))
    assert [int(r["frame"]) for r in rows] == list(range(600))
    assert float(rows[300]["time_s"]) == pytest.approx(10.0)
    found = [r for r in rows if r["face_found"] == "True"]
    assert len(found) >= 590
    dominant = [r["dominant"] for r in found]
    truth = [EXPRESSIONS[int(r["frame"]) // FRAMES_PER_EXPRESSION] for r in found]
    assert np.mean(np.array(dominant) == np.array(truth)) > 0.9  # built-in prototypes, a simulated user
    first = rows[0]
    assert float(first["nose_nx"]) == 0.0 and float(first["nose_x"]) > 0 and first["missing"] == ""
    assert abs(sum(float(first[e]) for e in EXPRESSIONS) - 1) < 1e-5


def test_recognise_writes_parquet(video, tmp_path):
    out = tmp_path / "table.parquet"
    assert recognise_main([str(video), "--out", str(out), "--set", f"camera.calibration_dir='{tmp_path}'"]) == 0
    table = pq.read_table(out)
    assert table.num_rows == 600 and table.column("frame").to_pylist() == list(range(600))
    assert set(table.column("dominant").to_pylist()) == set(EXPRESSIONS)


def test_recognise_refuses_a_missing_video_and_an_odd_output(tmp_path, capsys):
    assert recognise_main([str(tmp_path / "nope.avi"), "--out", str(tmp_path / "x.csv")]) == 1
    assert "does not exist" in capsys.readouterr().err
    assert recognise_main([str(tmp_path / "nope.avi"), "--out", str(tmp_path / "x.xlsx")]) == 2
    assert ".csv or .parquet" in capsys.readouterr().err


class Result:
    def __init__(self, returncode, captured):
        self.returncode, self.stdout, self.stderr = returncode, captured.out, captured.err


def calibrate(video, tmp_path, neutral, happy, fear, capsys):
    code = calibrate_main(
        [
            "--user",
            "vera",
            "--from-video",
            str(video),
            "--neutral",
            neutral,
            "--happy",
            happy,
            "--fear",
            fear,
            "--set",
            f"camera.calibration_dir='{tmp_path}'",
        ]
    )
    return Result(code, capsys.readouterr())


def test_calibration_from_video_ranges_is_saved(video, tmp_path, capsys):
    proc = calibrate(video, tmp_path, "10-190", "7s-13s", "410-590", capsys)  # 7 s to 13 s = frames 210-390
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "saved to" in proc.stdout
    prototypes = CalibrationStore(tmp_path).load("vera")
    assert prototypes.frames == {"neutral": 181, "happy": 181, "fear": 181}
    assert prototypes.sticker_hue is not None and abs(prototypes.sticker_hue - 110) < 25


def test_a_calibration_range_straddling_two_expressions_is_refused_with_the_command_to_redo_it(video, tmp_path, capsys):
    proc = calibrate(video, tmp_path, "10-190", "300-500", "510-590", capsys)  # "happy" is half happy, half fear
    assert proc.returncode == 1, proc.stdout
    assert "refused: --happy 300-500" in proc.stdout and "straddles" in proc.stdout
    assert "Nothing was saved" in proc.stdout
    assert f"earl calibrate --user vera --from-video {video} --neutral 10-190 --happy A-B --fear 510-590" in proc.stdout
    assert not (tmp_path / "vera.json").exists()


def test_a_neutral_range_of_happy_frames_is_named_and_the_rerun_keeps_the_right_happy_range(video, tmp_path, capsys):
    """Steady happy frames given as --neutral: the pair is too close, and it is neutral's range that is wrong
    (the refusal used to name --happy and offer a rerun that replaced the correct happy range)."""
    proc = calibrate(video, tmp_path, "210-290", "300-390", "410-590", capsys)
    assert proc.returncode == 1, proc.stdout
    assert "refused: --neutral 210-290" in proc.stdout and "show a happy face, not neutral" in proc.stdout
    assert "refused: --happy" not in proc.stdout
    assert f"--from-video {video} --neutral A-B --happy 300-390 --fear 410-590" in proc.stdout
    assert not (tmp_path / "vera.json").exists()


def test_ranges_that_share_frames_are_refused_naming_both(video, tmp_path, capsys):
    proc = calibrate(video, tmp_path, "195-390", "210-390", "410-590", capsys)
    assert proc.returncode == 2
    assert "--neutral 195-390 and --happy 210-390 share frames 210-390" in proc.stderr, proc.stderr


def test_a_range_past_the_end_of_the_video_is_an_error(video, tmp_path, capsys):
    proc = calibrate(video, tmp_path, "10-190", "210-390", "410-700", capsys)
    assert proc.returncode == 2 and "only 600 frames" in proc.stderr


@pytest.mark.parametrize(
    "text, fps, expected",
    [
        ("120-180", 30, FrameRange(120, 180)),
        ("4-6s", 30, FrameRange(120, 180)),
        ("4s-6s", 25, FrameRange(100, 150)),
        ("0.5-1.25s", 30, FrameRange(15, 37)),
    ],
)
def test_ranges_are_frames_or_seconds(text, fps, expected):
    assert parse_range(text, fps) == expected


@pytest.mark.parametrize("text", ["12", "a-b", "5-3", "1.5-3"])
def test_bad_ranges_are_refused(text):
    with pytest.raises(VideoError):
        parse_range(text, 30)


def test_an_every_frame_file_source_loses_no_frame_behind_a_slow_consumer(video):
    source = VideoFileSource(str(video), loop=False, pace=None)
    tracker = StickerTracker()
    seen = []
    with LatestFrameGrabber(source) as grabber:
        sequence = 0
        while len(seen) < 150:
            got = grabber.next_frame(sequence, timeout=30.0)
            assert got is not None, grabber.problem
            sequence, frame = got
            tracker.track(frame.image)  # slower than decoding: a dropping grabber would skip frames here
            seen.append(frame.video_frame)
    assert seen == list(range(150)) and grabber.frames_dropped == 0


def test_a_file_source_paced_at_camera_fps_reports_the_file_position(video):
    source = make_source(
        build_config({"camera": {"source": "file", "file": str(video), "file_pace": "fps", "fps": 240.0}}).camera
    )
    source.open()
    try:
        frames = [source.read() for _ in range(3)]
    finally:
        source.close()
    assert [f.video_frame for f in frames] == [0, 1, 2] and frames[2].video_time == pytest.approx(2 / 30)
    assert not source.every_frame and source.pace == 240.0
