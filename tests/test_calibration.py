"""Per-user calibration: files (versioned, refused when corrupt or foreign), the wizard, `earl calibrate`."""

import json
import os
import pty
import select
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from rig.messages import EXPRESSIONS
from rig.recognition.calibrate_cli import main as calibrate_main
from rig.recognition.calibration import CalibrationSession
from rig.recognition.face_geometry import blend_points, canonical_prototypes, normalise
from rig.recognition.prototypes import SCHEMA, CalibrationFileError, CalibrationStore, Prototypes
from rig.recognition.synthetic import FaceIdentity, FaceScene, render
from rig.recognition.tracking import StickerTracker, TrackerSettings


def some_prototypes(user="alice", shift=0.0) -> Prototypes:
    points = {e: p + shift for e, p in canonical_prototypes().items()}
    return Prototypes(points=points, user=user, frames={e: 10 for e in EXPRESSIONS})


def test_save_and_load_round_trip(tmp_path):
    store = CalibrationStore(tmp_path / "cal")
    path = store.save(some_prototypes(shift=0.01))
    assert path == tmp_path / "cal" / "alice.json"
    data = json.loads(path.read_text())
    assert data["schema"] == SCHEMA and data["user"] == "alice" and data["frames"]["fear"] == 10
    loaded = store.load("alice")
    for e in EXPRESSIONS:
        np.testing.assert_allclose(loaded.points[e], canonical_prototypes()[e] + 0.01, atol=1e-6)
    assert loaded.user == "alice" and loaded.source == str(path)
    assert store.load("bob") is None


@pytest.mark.parametrize(
    "content, problem",
    [
        ("{not json", "not readable JSON"),
        ('["a list"]', "does not hold a JSON object"),
        ('{"schema": "some.other/1", "user": "alice"}', "not an EARL calibration file"),
        ('{"schema": "earl.calibration/9", "user": "alice"}', "version"),
        ('{"schema": "earl.calibration/1", "user": "mallory"}', "belongs to user 'mallory'"),
    ],
)
def test_unusable_files_are_refused_with_the_reason(tmp_path, content, problem):
    (tmp_path / "alice.json").write_text(content)
    with pytest.raises(CalibrationFileError, match=problem) as info:
        CalibrationStore(tmp_path).load("alice")
    assert str(tmp_path / "alice.json") in str(info.value)


def test_malformed_prototypes_are_refused(tmp_path):
    store = CalibrationStore(tmp_path)
    path = store.save(some_prototypes())
    data = json.loads(path.read_text())
    data["prototypes"]["happy"] = data["prototypes"]["happy"][:5]
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationFileError, match="'happy' prototype of shape"):
        store.load("alice")
    data["prototypes"]["happy"] = [[float("nan"), 0.0]] * 9
    path.write_text(json.dumps(data))  # Python writes NaN, which JSON readers may accept
    with pytest.raises(CalibrationFileError, match="finite"):
        store.load("alice")


def test_saving_over_a_corrupt_file_moves_it_aside_and_logs(tmp_path, caplog):
    store = CalibrationStore(tmp_path)
    (tmp_path / "alice.json").write_text("garbage that someone cared about")
    with caplog.at_level("WARNING"):
        store.save(some_prototypes())
    aside = [p for p in tmp_path.iterdir() if p.name.startswith("alice.corrupt-")]
    assert len(aside) == 1 and aside[0].read_text() == "garbage that someone cared about"
    assert store.load("alice") is not None
    assert any("moved it aside" in r.getMessage() for r in caplog.records)


def test_recalibrating_replaces_a_valid_file_without_leftovers(tmp_path):
    store = CalibrationStore(tmp_path)
    store.save(some_prototypes(shift=0.0))
    store.save(some_prototypes(shift=0.02))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["alice.json"]
    assert store.load("alice").points["neutral"][1, 0] == pytest.approx(canonical_prototypes()["neutral"][1, 0] + 0.02)


@pytest.mark.parametrize("user", ["", "../etc/passwd", "a b", ".hidden", "x" * 65])
def test_unsafe_user_names_are_refused(tmp_path, user):
    with pytest.raises(ValueError, match="user name"):
        CalibrationStore(tmp_path).path_for(user)


def test_wizard_prompts_each_expression_averages_frames_and_saves(tmp_path):
    identity = FaceIdentity.random(5)
    store = CalibrationStore(tmp_path)
    session = CalibrationSession("carol", store, frames_per_expression=4, settle_seconds=0.0)
    tracker = StickerTracker()
    rng = np.random.default_rng(0)
    seen_prompts = []
    while session.active:
        expression = session.expression
        seen_prompts.append(session.status().prompt)
        assert session.status().expression == expression
        # frames before the key press do not count
        assert not session.feed(tracker.track(render({expression: 1.0}, FaceScene(identity=identity))[0]), time.time())
        session.capture()
        for _ in range(4):
            image, _ = render({expression: 1.0}, FaceScene(identity=identity, noise_sigma=3), rng)
            assert session.feed(tracker.track(image), time.time())
    assert session.saved == tmp_path / "carol.json"
    assert [p.split("(")[1].split(")")[0] for p in seen_prompts] == list(EXPRESSIONS)
    loaded = store.load("carol")
    for e in EXPRESSIONS:  # the prototype is this user's face, not the average one
        truth = normalise(blend_points({e: 1.0}, identity.base, identity.amplitude))
        assert np.abs(loaded.points[e] - truth).max() < 0.01
    assert session.status().stored == list(EXPRESSIONS) and not session.status().active


def test_wizard_ignores_incomplete_and_settling_frames_and_can_be_cancelled(tmp_path):
    session = CalibrationSession("dave", CalibrationStore(tmp_path), frames_per_expression=2, settle_seconds=0.5)
    tracker = StickerTracker()
    session.capture()
    image = render({"neutral": 1.0}, FaceScene())[0]
    assert not session.feed(tracker.track(image), time.time())  # still settling
    assert session.feed(tracker.track(image), time.time() + 1.0)
    assert session.status().progress == pytest.approx(0.5)
    assert not session.feed(StickerTracker().track(np.zeros((480, 640, 3), np.uint8)), time.time() + 1.0)
    session.cancel()
    assert not session.active and "cancelled" in session.status().prompt.lower()
    assert not (tmp_path / "dave.json").exists()


def capture_frames(session, tracker, identity, rng, expressions, blank_every=0):
    """Press capture, then feed one render per entry of `expressions` (a blank frame after every
    `blank_every` of them, when set)."""
    session.capture()
    for n, expression in enumerate(expressions):
        if blank_every and n % blank_every == 0:
            session.feed(tracker.track(np.zeros((480, 640, 3), np.uint8)), time.time())
        image, _ = render({expression: 1.0}, FaceScene(identity=identity, noise_sigma=3), rng)
        session.feed(tracker.track(image), time.time(), image)


def test_wizard_refuses_a_straddling_capture_and_prompts_it_again(tmp_path):
    identity, rng, tracker = FaceIdentity.random(6), np.random.default_rng(1), StickerTracker()
    session = CalibrationSession("ines", CalibrationStore(tmp_path), frames_per_expression=10, settle_seconds=0.0)
    capture_frames(session, tracker, identity, rng, ["neutral"] * 5 + ["happy"] * 5)
    status = session.status()
    assert status.expression == "neutral" and status.stored == [] and status.active
    assert "neutral capture refused" in status.error and "straddles" in status.error
    assert "capture it again" in status.prompt
    capture_frames(session, tracker, identity, rng, ["neutral"] * 10)
    assert session.status().stored == ["neutral"] and session.status().error is None
    capture_frames(session, tracker, identity, rng, ["neutral"] * 10)  # asked to smile, did not
    status = session.status()
    assert status.expression == "happy" and "not different enough" in status.error
    capture_frames(session, tracker, identity, rng, ["happy"] * 10)
    capture_frames(session, tracker, identity, rng, ["fear"] * 10)
    assert session.saved == tmp_path / "ines.json" and session.refusals == 2


def test_wizard_refuses_a_capture_where_the_face_was_mostly_lost(tmp_path):
    identity, rng, tracker = FaceIdentity.random(6), np.random.default_rng(2), StickerTracker()
    session = CalibrationSession("joel", CalibrationStore(tmp_path), frames_per_expression=4, settle_seconds=0.0)
    session.capture()
    for _ in range(3):  # 3 blank frames for every tracked one: 25 % tracked
        for _ in range(3):
            session.feed(tracker.track(np.zeros((480, 640, 3), np.uint8)), time.time())
        image, _ = render({"neutral": 1.0}, FaceScene(identity=identity), rng)
        session.feed(tracker.track(image), time.time())
    image, _ = render({"neutral": 1.0}, FaceScene(identity=identity), rng)
    session.feed(tracker.track(image), time.time())
    assert session.status().stored == [] and "every point tracked" in session.status().error
    assert not (tmp_path / "joel.json").exists()


def test_wizard_learns_the_sticker_colour_after_jpeg_compression(tmp_path):
    """Stickers rendered at hue 122 and JPEG-compressed: the saved calibration holds their measured hue."""
    identity, rng = FaceIdentity.random(2), np.random.default_rng(3)
    settings = TrackerSettings()
    session = CalibrationSession(
        "kim", CalibrationStore(tmp_path), frames_per_expression=5, settle_seconds=0.0, stickers=settings
    )
    tracker = StickerTracker(settings)
    for expression in EXPRESSIONS:
        session.capture()
        for _ in range(5):
            image, _ = render({expression: 1.0}, FaceScene(identity=identity, sticker_hue=122, noise_sigma=2), rng)
            image = cv2.imdecode(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 60])[1], cv2.IMREAD_COLOR)
            session.feed(tracker.track(image), time.time(), image)
    saved = CalibrationStore(tmp_path).load("kim")
    assert saved is not None and 116 <= saved.sticker_hue <= 132


def run_cli(args, **kwargs):
    return subprocess.run(
        [sys.executable, "-m", "rig.cli", "calibrate", *args], capture_output=True, text=True, timeout=90, **kwargs
    )


@pytest.mark.slow
def test_earl_calibrate_auto_with_the_synthetic_face(tmp_path):
    proc = run_cli(
        [
            "--user",
            "erin",
            "--auto",
            "--set",
            f"camera.calibration_dir='{tmp_path}'",
            "--set",
            "camera.synthetic_face=4",
            "--set",
            "camera.calibration_frames=5",
        ]
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "saved to" in proc.stdout
    loaded = CalibrationStore(tmp_path).load("erin")
    identity = FaceIdentity.random(4)
    for e in EXPRESSIONS:
        truth = normalise(blend_points({e: 1.0}, identity.base, identity.amplitude))
        assert np.abs(loaded.points[e] - truth).max() < 0.05, e  # head sway and noise stay small


@pytest.mark.slow
def test_earl_calibrate_reads_enter_presses_from_a_pipe_and_warns_about_a_corrupt_file(tmp_path):
    (tmp_path / "frank.json").write_text("{broken")
    proc = run_cli(
        ["--user", "frank", "--set", f"camera.calibration_dir='{tmp_path}'", "--set", "camera.calibration_frames=3"],
        input="\n\n\n",
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "not readable JSON" in proc.stderr and "moved aside" in proc.stderr
    assert CalibrationStore(tmp_path).load("frank") is not None
    assert len(list(tmp_path.glob("frank.corrupt-*.json"))) == 1


@pytest.mark.slow
def test_earl_calibrate_cancel_keeps_the_old_file(tmp_path):
    store = CalibrationStore(tmp_path)
    store.save(some_prototypes(user="gina", shift=0.03))
    before = (tmp_path / "gina.json").read_text()
    proc = run_cli(["--user", "gina", "--set", f"camera.calibration_dir='{tmp_path}'"], input="\nq\n")
    assert proc.returncode == 1 and "cancelled" in proc.stdout
    assert (tmp_path / "gina.json").read_text() == before


@pytest.mark.slow
def test_earl_calibrate_takes_space_on_a_real_terminal(tmp_path):
    """Through a pty, as a person at a terminal: one space per prompt."""
    pid, fd = pty.fork()
    if pid == 0:  # child: become `earl calibrate`
        os.execv(
            sys.executable,
            [
                sys.executable,
                "-m",
                "rig.cli",
                "calibrate",
                "--user",
                "hana",
                "--set",
                f"camera.calibration_dir='{tmp_path}'",
                "--set",
                "camera.calibration_frames=3",
            ],
        )
    output = b""
    deadline = time.monotonic() + 60
    spaces = 0
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([fd], [], [], 0.5)
            if ready:
                try:
                    chunk = os.read(fd, 4096)
                except OSError:
                    break
                if not chunk:
                    break
                output += chunk
            if output.count(b"press space") > spaces:
                spaces += 1
                os.write(fd, b" ")
        _, status = os.waitpid(pid, 0)
    finally:
        os.close(fd)
    assert os.waitstatus_to_exitcode(status) == 0, output.decode(errors="replace")
    assert spaces == 3 and CalibrationStore(tmp_path).load("hana") is not None


def test_earl_calibrate_auto_refuses_a_webcam(tmp_path, capsys):
    assert (
        calibrate_main(
            [
                "--user",
                "ivan",
                "--auto",
                "--set",
                "camera.source=webcam",
                "--set",
                f"camera.calibration_dir='{tmp_path}'",
            ]
        )
        == 2
    )
    assert "--auto needs" in capsys.readouterr().err


def test_earl_calibrate_refuses_a_bad_user_name(capsys):
    assert calibrate_main(["--user", "../x"]) == 2
    assert "user name" in capsys.readouterr().err


def test_earl_calibrate_names_the_camera_process_that_holds_the_webcam(tmp_path, capsys):
    webcam = tmp_path / "video0"  # a stand-in device file, held open by a process named like the rig's camera
    webcam.write_bytes(b"")
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import signal, sys; f = open(sys.argv[1]); print(flush=True); signal.pause()",
            str(webcam),
            "processes.camera",
        ],
        stdout=subprocess.PIPE,
    )
    try:
        holder.stdout.readline()  # the file is open
        assert (
            calibrate_main(
                [
                    "--user",
                    "ivan",
                    "--set",
                    "camera.source=webcam",
                    "--set",
                    f"camera.device='{webcam}'",
                    "--set",
                    f"camera.calibration_dir='{tmp_path}'",
                ]
            )
            == 2
        )
    finally:
        holder.kill()
        holder.wait()
    err = capsys.readouterr().err
    assert f"the rig's camera process holds {webcam} (pid {holder.pid}" in err
    assert "`c` in the dashboard" in err and "systemctl stop earl-camera" in err
