"""The camera process for real: a subprocess on a loopback router, talking over the bus; the camera service's
own logic (sources that vanish or end, odd frames, observer mode) in this process on the loopback bus."""

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from rig.messages import AgentStep, CalibrateCommand, FaceCalibration, FaceExpression
from processes.camera import CameraService
from processes.camera import main as camera_main
from rig.bus import Bus
from rig.config import build_config
from rig.world.scripted_observer import ScriptedObserver
from rig.recognition.grabber import LatestFrameGrabber
from rig.recognition.prototypes import CalibrationStore
from rig.recognition.sources import Frame, FrameSource, SyntheticFaceSource
from rig.recognition.synthetic import FaceScene, render
from rig.world.maze import CELL_SIZE, load_maze
from tests.conftest import free_port, open_test_router, wait_for


class Inbox:
    """Messages from one key, with waiting on a condition (never on a fixed sleep)."""

    def __init__(self, bus, key, image=False):
        self.items: list = []
        self._cond = threading.Condition()
        (bus.subscribe_image if image else bus.subscribe)(key, self._add)

    def _add(self, item):
        with self._cond:
            self.items.append(item)
            self._cond.notify_all()

    def wait(self, predicate, timeout=30.0, what="a matching message"):
        """The first message received so far (or within `timeout`) that satisfies `predicate`."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for item in self.items:
                    if predicate(item):
                        return item
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(
                        f"no {what} within {timeout} s; got {len(self.items)} messages, last: {self.items[-1:]!r}"
                    )
                self._cond.wait(left)

    def clear(self):
        with self._cond:
            self.items.clear()


@pytest.fixture
def camera(router, tmp_path):
    """start(*overrides) runs `python -m processes.camera` against the test router; stopped at teardown."""
    procs = []

    def start(*overrides):
        log = open(tmp_path / f"camera{len(procs)}.log", "w+")
        args = [
            sys.executable,
            "-m",
            "processes.camera",
            "--set",
            f"rig.connect='{router}'",
            "--set",
            f"rig.session_dir='{tmp_path / 'sessions'}'",  # its lock file too: not the checkout's
            "--set",
            f"camera.calibration_dir='{tmp_path / 'calibration'}'",
        ]
        for item in overrides:
            args += ["--set", item]
        proc = subprocess.Popen(args, stderr=log, stdout=log)
        proc.log_path = Path(log.name)
        procs.append((proc, log))
        return proc

    yield start
    for proc, log in procs:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
        log.close()


@pytest.mark.slow
def test_publishes_expressions_previews_and_presence_and_stops_on_sigterm(camera, bus_factory):
    bus = bus_factory("test")
    expressions = Inbox(bus, "face/expression")
    previews = Inbox(bus, "camera/preview", image=True)
    proc = camera("camera.synthetic_driver=script", "camera.synthetic_script='neutral:0.6,happy:0.6,fear:0.6'")

    def up() -> bool:  # a start under load takes far longer than the 30 s each expression below gets
        assert proc.poll() is None, proc.log_path.read_text()
        return "camera" in bus.alive()

    wait_for(up, 120, lambda: f"the camera on the bus:\n{proc.log_path.read_text()}", interval=0.2)
    for shown in ("happy", "fear", "neutral"):
        expressions.wait(lambda m: m.face_found and m.dominant == shown and m.intensities[shown] > 0.6, what=shown)
    last: FaceExpression = expressions.items[-1]
    assert last.source == "synthetic" and last.user is None and last.confidence == 1.0
    assert len(last.points) == 9 and last.point_names[0] == "nose" and last.points[0] == (0.0, 0.0)
    assert abs(sum(last.intensities.values()) - 1) < 1e-9
    assert 0 < last.latency_ms < 1000 and abs(last.capture_time - time.time()) < 5
    frames = [m.frame for m in expressions.items]
    assert frames == sorted(frames) and len(set(frames)) == len(frames)
    jpeg = previews.wait(lambda b: len(b) > 100)
    preview = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert preview.shape == (240, 320, 3)
    wait_for(lambda: "camera" in bus.alive(), 30, "the camera's token")
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(15) == 0
    assert "stopping after" in proc.log_path.read_text()


@pytest.mark.slow
def test_calibration_over_the_bus(camera, bus_factory, tmp_path):
    bus = bus_factory("dashboard")
    calibration = Inbox(bus, "face/calibration")
    expressions = Inbox(bus, "face/expression")
    (tmp_path / "calibration").mkdir()
    (tmp_path / "calibration" / "default.json").write_text("{half a file")
    proc = camera(
        "camera.synthetic_driver=script",
        "camera.synthetic_script='neutral:5'",
        "camera.synthetic_face=9",
        "camera.calibration_frames=5",
    )
    first = calibration.wait(lambda m: True)  # cached for late joiners: the state at start-up
    assert first.user == "default" and first.stored == [] and not first.active
    assert "not readable JSON" in first.error  # refused, and the built-in prototypes are used
    expressions.wait(lambda m: m.face_found)
    # Commands out of order, unsafe names and malformed payloads are refused; the process carries on.
    bus.publish("cmd/calibrate", CalibrateCommand(action="capture"))
    bus.publish("cmd/calibrate", CalibrateCommand(action="start", user="../../etc"))
    calibration.wait(lambda m: m.error is not None and "user name" in m.error)
    bus.put_raw("cmd/calibrate", b'{"schema": "cmd.calibrate/1", "action": "explode"}')
    bus.publish("cmd/calibrate", CalibrateCommand(action="start", user="yan"))
    calibration.wait(lambda m: m.active and m.user == "yan")
    bus.publish("cmd/calibrate", CalibrateCommand(action="cancel"))
    cancelled = calibration.wait(lambda m: m.user == "yan" and not m.active)
    assert "cancelled" in cancelled.error and not (tmp_path / "calibration" / "yan.json").exists()
    assert proc.poll() is None
    bus.publish("cmd/calibrate", CalibrateCommand(action="start", user="zoe"))
    for expression in ("neutral", "happy", "fear"):
        calibration.wait(
            lambda m: m.user == "zoe" and m.active and m.expression == expression and m.progress == 0, what=expression
        )
        bus.publish("cmd/calibrate", CalibrateCommand(action="capture"))
        calibration.wait(
            lambda m: m.user == "zoe" and m.expression == expression and m.progress > 0, what=f"{expression} progress"
        )
    done: FaceCalibration = calibration.wait(lambda m: not m.active and m.user == "zoe")
    assert done.stored == ["neutral", "happy", "fear"] and done.error is None
    assert Path(done.file) == tmp_path / "calibration" / "zoe.json"
    assert CalibrationStore(tmp_path / "calibration").load("zoe") is not None
    assert (tmp_path / "calibration" / "default.json").read_text() == "{half a file"  # not touched
    expressions.clear()
    expressions.wait(lambda m: m.user == "zoe" and m.dominant == "neutral", what="a reading with zoe's prototypes")


def write_video(path: Path, frames: int = 15) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (640, 480))
    for k in range(frames):
        writer.write(render({"happy": 1.0}, FaceScene(center=(320 + k, 250)))[0])
    writer.release()


@pytest.fixture
def service(loop_factory, tmp_path):
    """start(**camera_values) runs a CameraService in this process on its own bus, in a thread."""
    running = []

    def start(**camera_values):
        cfg = build_config({"camera": {"calibration_dir": str(tmp_path / "calibration"), **camera_values}})
        svc = CameraService(cfg, loop_factory("camera", log_to_bus=True))  # its warnings on log/camera
        stop = threading.Event()
        svc.start()
        svc.thread = threading.Thread(target=svc.run, args=(stop,), daemon=True)
        svc.thread.start()
        running.append((svc, stop))
        return svc

    yield start
    for svc, stop in running:
        stop.set()
        svc.thread.join(10)
        svc.stop()


def test_a_video_file_that_vanishes_is_reported_and_picked_up_again(service, loop_factory, tmp_path):
    video = tmp_path / "face.avi"
    write_video(video)
    bus = loop_factory("test", log_to_bus=False)
    expressions = Inbox(bus, "face/expression")
    logs = Inbox(bus, "log/camera")
    svc = service(source="file", file=str(video), retry_max_seconds=0.5)
    expressions.wait(lambda m: m.face_found and m.dominant == "happy" and m.source == "file")
    video.unlink()
    expressions.clear()
    lost = expressions.wait(lambda m: not m.face_found, what="a no-face report")
    assert lost.intensities == {"neutral": 1.0, "happy": 0.0, "fear": 0.0} and lost.dominant == "neutral"
    logs.wait(lambda r: "does not exist" in r.message and r.level == "WARNING")
    write_video(video)
    expressions.clear()
    expressions.wait(lambda m: m.face_found and m.dominant == "happy", what="frames again")
    assert svc.thread.is_alive()


def test_a_file_that_ends_without_loop_reports_no_face(service, loop_factory, tmp_path):
    video = tmp_path / "short.avi"
    write_video(video, frames=5)
    bus = loop_factory("test", log_to_bus=False)
    expressions = Inbox(bus, "face/expression")
    logs = Inbox(bus, "log/camera")
    svc = service(source="file", file=str(video), loop=False)
    logs.wait(lambda r: "ended" in r.message)
    expressions.clear()
    expressions.wait(lambda m: not m.face_found)
    assert svc.thread.is_alive() and svc.grabber.ended


def test_a_webcam_that_is_not_there_is_retried_without_dying(service, loop_factory, tmp_path):
    bus = loop_factory("test", log_to_bus=False)
    expressions = Inbox(bus, "face/expression")
    logs = Inbox(bus, "log/camera")
    svc = service(source="webcam", device=str(tmp_path / "video9"), retry_max_seconds=0.5)
    logs.wait(lambda r: "cannot open webcam" in r.message)
    expressions.wait(lambda m: not m.face_found and m.source == "webcam")
    logs.clear()
    logs.wait(lambda r: "cannot open webcam" in r.message, what="a retry")
    assert svc.thread.is_alive()


def test_a_webcam_camera_starts_without_torch(camera, bus_factory, tmp_path):
    # torch is the scripted observer's (seconds of start and hundreds of MiB); only the synthetic face that
    # follows it may load it. Its shared library mapped into the process is the proof that it was imported.
    bus = bus_factory("test", log_to_bus=False)
    expressions = Inbox(bus, "face/expression")
    proc = camera("camera.source='webcam'", f"camera.device='{tmp_path / 'video9'}'")
    expressions.wait(lambda m: not m.face_found and m.source == "webcam", timeout=60, what="the vanished webcam")
    assert proc.poll() is None, proc.log_path.read_text()
    maps = Path(f"/proc/{proc.pid}/maps").read_text()
    assert "libtorch" not in maps and "/torch/" not in maps


def test_observer_mode_face_follows_agent_steps(service, loop_factory):
    bus = loop_factory("agent", log_to_bus=False)
    expressions = Inbox(bus, "face/expression")
    service()  # the defaults: synthetic source, observer driver, reference maze
    expressions.wait(lambda m: m.face_found and m.dominant == "neutral")
    maze = load_maze("reference")
    observer = ScriptedObserver(maze)
    ((i, j),) = maze.social
    x, y = (i + 0.5) * CELL_SIZE, (j + 0.5) * CELL_SIZE
    by_expression = {observer.expression(x, y, h): h for h in range(16)}
    assert set(by_expression) == {"happy", "fear", "neutral"}

    numbers = iter(range(1, 100))  # each message its own move, as the agent sends them

    def step(heading, paced=True, in_cell=True):
        return AgentStep(
            session="t",
            setting="b",
            run=0,
            trial=21,
            step=next(numbers),
            x=x,
            y=y,
            heading=heading,
            cell=(i, j),
            action=0,
            env_reward=0.0,
            social_reward=0.0,
            value=0.0,
            next_value=0.0,
            td_error=0.0,
            preferences=[0.0] * 5,
            in_social_cell=in_cell,
            paced=paced,
        )

    for expression in ("happy", "fear", "neutral", "happy"):
        bus.publish("agent/step", step(by_expression[expression]))
        expressions.clear()
        expressions.wait(lambda m: m.dominant == expression and m.intensities[expression] > 0.6, what=expression)
    bus.publish("agent/step", step(by_expression["fear"], paced=False))  # the agent does not wait: neutral
    expressions.clear()
    expressions.wait(lambda m: m.dominant == "neutral")
    bus.publish("agent/step", step(by_expression["fear"], in_cell=False))
    expressions.clear()
    expressions.wait(lambda m: m.dominant == "neutral")


@pytest.mark.parametrize(
    "override, key",
    [
        ("camera.point_weights=[1, 2]", "camera.point_weights"),
        ("camera.synthetic_script='angry:1'", "camera.synthetic_script"),
        ("camera.sticker_hue=200", "camera.sticker_hue"),
        ("camera.user='a/b'", "camera.user"),
    ],
)
def test_bad_config_fails_at_start_naming_the_key(override, key, capsys):
    assert camera_main(["--set", override]) == 2  # before any bus or camera is opened
    assert key in capsys.readouterr().err


def test_grabber_keeps_only_the_newest_frame():
    source = SyntheticFaceSource(fps=200, noise=0, motion=0)
    with LatestFrameGrabber(source) as grabber:
        sequence = 0
        for _ in range(4):
            # A consumer slower than the camera: three more frames come in before it asks again.
            wait_for(lambda: grabber.frames_captured >= sequence + 3, 30, "three more frames", interval=0.005)
            newest = grabber.frames_captured
            got = grabber.next_frame(sequence, timeout=5)
            assert got is not None
            assert got[0] >= newest >= sequence + 3  # the newest frame, not the next one in a queue
            assert got[1].index == got[0]
            sequence = got[0]
    assert grabber.frames_dropped >= 4 * 2


class OddFrames:
    """A frame source (the FrameSource interface) delivering, in turn, frames a broken driver might (wrong
    depth, wrong channel count, grey) and a good one."""

    name = "webcam"
    every_frame = False

    def __init__(self):
        good = render({"fear": 1.0}, FaceScene())[0]
        self.images = [good.astype(np.uint16) * 256, np.dstack([good, good[:, :, :1]]), good[:, :, 0], good]
        self.count = 0

    def open(self):
        pass

    def read(self):
        image = self.images[self.count % len(self.images)]
        self.count += 1
        time.sleep(0.02)  # a 50 fps camera
        return Frame(image, time.time(), self.count)

    def close(self):
        pass


def test_odd_frames_are_reported_as_no_face_and_the_loop_carries_on(loop_factory, tmp_path):
    cfg = build_config({"camera": {"calibration_dir": str(tmp_path), "source": "webcam"}})
    watcher = loop_factory("test")
    expressions = Inbox(watcher, "face/expression")
    service = CameraService(cfg, loop_factory("camera", log_to_bus=False), source=OddFrames())
    assert isinstance(service.source, FrameSource)
    stop = threading.Event()
    service.start()
    loop = threading.Thread(target=service.run, args=(stop,))
    loop.start()
    try:
        expressions.wait(lambda m: not m.face_found, what="an odd frame reported as no face")
        expressions.wait(lambda m: m.face_found and m.dominant == "fear", what="a good frame after odd ones")
    finally:
        stop.set()
        loop.join(10)
        service.stop()
    assert not loop.is_alive()


@pytest.mark.slow
def test_camera_waits_for_a_router_that_starts_later(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log_path = tmp_path / "camera.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "processes.camera",
                "--set",
                f"rig.connect='{endpoint}'",
                "--set",
                f"rig.session_dir='{tmp_path / 'sessions'}'",
                "--set",
                "camera.synthetic_driver=script",
                "--set",
                f"camera.calibration_dir='{tmp_path}'",
            ],
            stdout=log,
            stderr=log,
        )
    try:

        def waiting() -> bool:
            assert proc.poll() is None, log_path.read_text()
            return "router not reachable yet" in log_path.read_text()

        wait_for(waiting, 60, lambda: f"the camera to wait for the router:\n{log_path.read_text()}")
        router = open_test_router(endpoint)
        try:
            with Bus.connect(endpoint, process="test", log_to_bus=False) as bus:
                expressions = Inbox(bus, "face/expression")
                expressions.wait(lambda m: m.face_found, timeout=60, what="frames once the router is up")
        finally:
            router.close()
    finally:
        proc.terminate()
        proc.wait(10)
