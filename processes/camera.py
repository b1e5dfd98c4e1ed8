"""earl-camera: capture, sticker tracking, expression recognition and calibration.

A capture thread keeps only the newest frame of the source (`camera.source`: synthetic, webcam or file);
the main loop tracks the 9 stickers on it, recognises the expression against the user's prototypes and
publishes `face/expression` for every processed frame, plus a downscaled `camera/preview` JPEG a few
times a second. A lost camera or an ended file is published as `face_found = false` and retried with
backoff. `cmd/calibrate` (start / capture / cancel) runs the calibration wizard, answered on
`face/calibration`. With the synthetic source in observer mode the face follows `agent/step` through the
scripted observer (end-to-end mode, the default of `earl up`). With `agent.pacing = "frame_per_move"` (the
synthetic observer face only) there is no capture thread: the camera renders, recognises and publishes one
frame for each paced move as soon as the move arrives, tagged with the move (`FaceExpression.move`), and
an untagged idle frame every IDLE_FRAME_S otherwise (preview, presence; at camera.fps while calibrating).
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from rig.bus import Bus
from rig.config import ConfigError, RigConfig
from rig.service import Context, ServiceDefinition, run_service
from rig.messages import AgentStep, CalibrateCommand, FaceCalibration, FaceExpression
from rig.ratelimit import RateLimitedLog, shorten
from rig.recognition.face_geometry import POINT_NAMES
from rig.recognition.from_config import (
    check_tracker,
    load_prototypes,
    make_calibration,
    make_recognizer,
    make_source,
    make_tracker,
)
from rig.recognition.grabber import LatestFrameGrabber
from rig.recognition.prototypes import CalibrationStore, check_user
from rig.recognition.recognizer import NO_FACE, Reading
from rig.recognition.sources import Frame, FrameSource, HeadFilmSource, SyntheticFaceSource, parse_script
from rig.recognition.tracking import Constellation
from rig.world.maze import MazeError, load_maze

if TYPE_CHECKING:
    from rig.recognition.observer_face import ObserverFace

log = logging.getLogger("earl.camera")
notes = RateLimitedLog(log)  # lines a cmd/calibrate can cause

EXPRESSION_KEY = "face/expression"
CALIBRATION_KEY = "face/calibration"
PREVIEW_KEY = "camera/preview"
NO_FRAME_REPORT_S = 0.25  # while the source is lost, publish "no face" this often
PREVIEW_WIDTH = 320
FAILURE_LOG_INTERVAL_S = 5.0
IDLE_FRAME_S = 0.5  # frame per move: an idle frame this often between moves
HEAD_SETTLE_GRACE_S = 1.0  # frame per move, camera.source = "head": wait this much past head.move_seconds


class CameraService:
    def __init__(self, config: RigConfig, bus: Bus, source: FrameSource | None = None) -> None:
        self.config = config
        self.camera = config.camera
        self.bus = bus
        # intervals and this process's own stamps; a frame's capture_time is its source's (the machine's
        # clock for a webcam, a file or the synthetic face; a test's source may stamp with this clock)
        self.clock = bus.clock
        self.source = source or make_source(self.camera)
        self.store = CalibrationStore(self.camera.calibration_dir)
        prototypes, self.prototype_error = load_prototypes(self.camera, self.camera.user)
        self.tracker = make_tracker(self.camera, prototypes)
        self.recognizer = make_recognizer(self.camera, prototypes)
        self.calibration = None  # a CalibrationSession while the wizard runs
        self.observer_face: ObserverFace | None = None
        if isinstance(self.source, SyntheticFaceSource) and self.camera.synthetic_driver == "observer":
            # imported here: a webcam never needs the observer (its geodesic field takes a second to build)
            from rig.recognition.observer_face import ObserverFace

            self.observer_face = ObserverFace(self.source, load_maze(config.agent.maze), participants(config))
        self.head_feed = None  # camera.source = "head": the child filming its parent's head (docs/teaching.md)
        if isinstance(self.source, HeadFilmSource):
            from rig.teach.head_feed import HeadFeed

            self.head_feed = HeadFeed(self.source, config.emotion.params)
        self.frame_per_move = config.agent.pacing == "frame_per_move"
        if self.frame_per_move and self.observer_face is None and self.head_feed is None:
            raise ConfigError(FRAME_PER_MOVE_NEEDS)
        self._moves: queue.Queue[AgentStep] = queue.Queue()
        self.grabber = LatestFrameGrabber(self.source, retry_max_s=self.camera.retry_max_seconds)
        self.frames_processed = 0
        self._lock = threading.Lock()  # guards recognizer and calibration, swapped from bus threads
        self._last_preview = 0.0

    # --- bus side -----------------------------------------------------------------------------------

    def start(self) -> None:
        # frame per move: the agent waits for each move's reading, so it waits for a full send queue
        # rather than being dropped
        self.bus.publisher(EXPRESSION_KEY, block=self.frame_per_move)
        self.bus.publisher(CALIBRATION_KEY, history=1)
        self.bus.subscribe("cmd/calibrate", self.on_calibrate)
        if self.observer_face is not None or (self.head_feed is not None and self.frame_per_move):
            self.bus.subscribe("agent/step", self.on_step, batched=True)  # every step of an unpaced agent
        if self.head_feed is not None:
            self.head_feed.start(self.bus)
        self.publish_calibration()
        if not self.frame_per_move:
            self.grabber.start()

    def stop(self) -> None:
        self.grabber.stop()

    def on_step(self, step: AgentStep) -> None:
        if not self.frame_per_move:
            self.observer_face.on_step(step)
        elif step.provisional and step.paced and step.in_social_cell:
            self._moves.put(step)  # rendered by the frame loop, in order

    def on_calibrate(self, command: CalibrateCommand) -> None:
        with self._lock:
            if command.action == "start":
                try:
                    user = check_user(command.user or self.camera.user)
                except ValueError as e:
                    notes.warning("calibration refused", "calibration refused: %s", shorten(str(e)))
                    self.bus.publish(CALIBRATION_KEY, FaceCalibration(user=command.user, file=None, error=str(e)))
                    self.bus.acknowledge("cmd/calibrate", command.action, refused=str(e))
                    return
                self.calibration = make_calibration(self.camera, user, self.store)
                log.info("calibration started for %s", user)
                detail = f"calibrating {user}"
            elif self.calibration is None:
                notes.warning(
                    "calibrate", "cmd/calibrate %s without a calibration in progress; send start first", command.action
                )
                self.bus.acknowledge(
                    "cmd/calibrate", command.action, refused="no calibration in progress; send start first"
                )
                return
            elif command.action == "capture":
                self.calibration.capture()
                detail = f"capturing for {self.calibration.user}"
            else:
                self.calibration.cancel()
                detail = f"calibration of {self.calibration.user} cancelled"
            self._follow_prompt()
        self.bus.acknowledge("cmd/calibrate", command.action, detail=detail)
        self.publish_calibration()

    def _follow_prompt(self) -> None:
        """A synthetic user does what the calibration prompt says (and goes back to its driver after); the
        robot head is held in the prompted expression's pose through cmd/head."""
        if self.head_feed is not None:
            session = self.calibration
            prompting = session is not None and session.active and session.expression is not None
            from rig.emotion.tdrl import calibration_pads

            self.head_feed.prompt(
                self.bus, calibration_pads(self.config.emotion.params)[session.expression] if prompting else None
            )
            return
        if not isinstance(self.source, SyntheticFaceSource):
            return
        session = self.calibration
        prompting = session is not None and session.active and session.expression is not None
        if self.observer_face is not None:
            self.observer_face.paused = prompting
        if prompting:
            self.source.set_expression({session.expression: 1.0})
        elif self.observer_face is not None and not self.frame_per_move:
            self.source.set_expression(self.observer_face.blend)
        else:
            self.source.set_expression(None)

    def publish_calibration(self) -> None:
        with self._lock:
            if self.calibration is not None:
                status = self.calibration.status()
            else:
                prototypes = self.recognizer.prototypes
                stored = list(prototypes.points) if prototypes.user is not None else []
                status = FaceCalibration(
                    user=self.camera.user,
                    file=str(self.store.path_for(self.camera.user)),
                    stored=stored,
                    error=self.prototype_error,
                    prompt=None if stored else "using the built-in prototypes",
                )
        self.bus.publish(CALIBRATION_KEY, status)

    # --- frame side ---------------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        if self.frame_per_move:
            self.run_frame_per_move(stop)
            return
        sequence, last_report, last_failure = 0, 0.0, -FAILURE_LOG_INTERVAL_S
        while not stop.is_set():
            got = self.grabber.next_frame(sequence, timeout=NO_FRAME_REPORT_S)
            if got is None:
                if self.grabber.problem is not None and self.clock.monotonic() - last_report >= NO_FRAME_REPORT_S:
                    last_report = self.clock.monotonic()
                    self.publish_no_frame()
                continue
            sequence, frame = got
            try:
                self.process(frame)
            except Exception as e:  # an odd frame (depth, format) must not stop the camera
                if self.clock.monotonic() - last_failure >= FAILURE_LOG_INTERVAL_S:
                    last_failure = self.clock.monotonic()
                    log.exception("frame %d could not be processed (%r); reported as no face", frame.index, e)
                self.publish_no_frame()

    def run_frame_per_move(self, stop: threading.Event) -> None:
        """One frame for each paced move, as soon as it arrives; an idle frame between moves."""
        while not stop.is_set():
            idle_s = 1.0 / self.camera.fps if self.calibration is not None else IDLE_FRAME_S
            try:
                step = self._moves.get(timeout=idle_s)
            except queue.Empty:
                frame = self.source.render_now()  # what the face shows between moves (or a calibration prompt)
            else:
                if self.head_feed is not None:  # the parent's head: film it once it shows its reaction
                    self.head_feed.wait_for(step, self.config.head.move_seconds + HEAD_SETTLE_GRACE_S, stop)
                    blend = None
                else:
                    blend = self.observer_face.reaction_to(step)
                frame = self.source.render_now(blend, move=(step.session, step.trial, step.step))
            try:
                self.process(frame)
            except Exception as e:  # an odd frame must not stop the camera; the agent's wait times out
                log.exception("frame %d could not be processed (%r)", frame.index, e)
                self.publish_no_frame(move=frame.move)

    def process(self, frame: Frame) -> FaceExpression:
        constellation = self.tracker.track(frame.image)
        with self._lock:
            reading = self.recognizer.recognise(constellation)
            session = self.calibration
            calibration_changed = session is not None and session.feed(constellation, frame.capture_time, frame.image)
            if calibration_changed and session.result is not None:
                self.recognizer = make_recognizer(self.camera, session.result)
                self.prototype_error = None
                if session.result.sticker_hue is not None:  # look for this user's sticker colour from now on
                    self.tracker = make_tracker(self.camera, session.result)
        message = self.expression_message(frame, constellation, reading)
        self.bus.publish(EXPRESSION_KEY, message)
        self.frames_processed += 1
        if calibration_changed:
            with self._lock:
                self._follow_prompt()
            self.publish_calibration()
        if self.clock.monotonic() - self._last_preview >= 1.0 / self.camera.preview_hz:
            self._last_preview = self.clock.monotonic()
            self.bus.publish_image(PREVIEW_KEY, preview_jpeg(frame.image, constellation, reading))
        return message

    def expression_message(self, frame: Frame, constellation: Constellation, reading: Reading) -> FaceExpression:
        present = constellation.present if constellation.found else np.zeros(len(POINT_NAMES), bool)
        return FaceExpression(
            frame=frame.index,
            capture_time=frame.capture_time,
            latency_ms=(self.clock.time() - frame.capture_time) * 1000,
            face_found=reading.found,
            intensities=reading.intensities,
            dominant=reading.dominant,
            confidence=reading.confidence,
            points=[(round(float(x), 4), round(float(y), 4)) for x, y in constellation.points[present]],
            point_names=[name for name, p in zip(POINT_NAMES, present) if p],
            missing=constellation.missing,
            user=self.recognizer.prototypes.user,
            source=self.source.name,
            move=frame.move,
        )

    def publish_no_frame(self, move: tuple[str, int, int] | None = None) -> None:
        t = self.clock.time()
        self.bus.publish(
            EXPRESSION_KEY,
            FaceExpression(
                frame=-1,
                capture_time=t,
                latency_ms=0.0,
                face_found=False,
                intensities=dict(NO_FACE),
                dominant="neutral",
                confidence=0.0,
                user=self.recognizer.prototypes.user,
                source=self.source.name,
                move=move,
            ),
        )


def participants(cfg: RigConfig):
    """The virtual participants the observer face shows (camera.participant_population), or None."""
    if not cfg.camera.participant_population:
        return None
    from rig.participants import load_population
    from rig.recognition.observer_face import Participants

    return Participants(load_population(cfg.camera.participant_population), cfg.agent.seed, cfg.agent.pace_seconds)


def check_participants(cfg: RigConfig) -> None:
    """PopulationError (a ConfigError) when the population cannot be loaded or cannot react at the pace."""
    pool = participants(cfg)
    if pool is not None:
        pool.population.participant(0, cfg.agent.seed).row(cfg.agent.pace_seconds)


def preview_jpeg(image: np.ndarray, constellation: Constellation, reading: Reading) -> bytes:
    """A small annotated JPEG for the dashboard: tracked stickers and the dominant expression."""
    height, width = image.shape[:2]
    factor = PREVIEW_WIDTH / width
    small = cv2.resize(image, (PREVIEW_WIDTH, max(1, round(height * factor))), interpolation=cv2.INTER_AREA)
    if constellation.found:
        for x, y in constellation.image_points[constellation.present]:
            cv2.circle(small, (round(x * factor), round(y * factor)), 5, (0, 255, 255), 1, cv2.LINE_AA)
    text = f"{reading.dominant} {reading.intensities[reading.dominant]:.2f}" if reading.found else "no face"
    cv2.putText(small, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 255, 0), 1, cv2.LINE_AA)
    ok, jpeg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 70])
    return jpeg.tobytes() if ok else b""


def check(cfg: RigConfig) -> list[str]:
    """Every problem of the camera's configuration (the checks that need the recognition package)."""
    problems = []
    checks = [
        ("camera.tracker", lambda: check_tracker(cfg.camera)),
        ("camera.synthetic_script", lambda: parse_script(cfg.camera.synthetic_script)),
        ("camera.user", lambda: check_user(cfg.camera.user)),
        ("camera.participant_population", lambda: check_participants(cfg)),
    ]
    if cfg.camera.source == "file":
        checks.append(("camera.file", lambda: _must_exist(cfg.camera.file)))
    if cfg.camera.source == "synthetic" and cfg.camera.synthetic_look == "photo":
        checks.append(("camera.synthetic_look", lambda: _photo_face_runs(cfg)))
    if (
        cfg.agent.pacing == "frame_per_move"
        and cfg.camera.source != "head"
        and (cfg.camera.source, cfg.camera.synthetic_driver) != ("synthetic", "observer")
    ):
        problems.append(FRAME_PER_MOVE_NEEDS)
    for key, run in checks:
        try:
            run()
        except (ValueError, OSError) as e:
            text = str(e)
            problems.append(text if text.startswith("config key") else f"config key {key}: {text}")
    # An unreadable calibration file is not a problem here: the camera reports it on face/calibration and
    # uses the built-in prototypes (docs/recognition.md), so the rig still runs.
    return problems


FRAME_PER_MOVE_NEEDS = (
    "config key agent.pacing: 'frame_per_move' renders a simulated participant's face for each "
    "move; it needs camera.source = 'synthetic' and camera.synthetic_driver = 'observer'"
)


def _photo_face_runs(cfg: RigConfig) -> None:
    if cfg.camera.tracker != "landmarks":
        raise ValueError("'photo' has no stickers: it needs camera.tracker = 'landmarks'")
    try:
        import skimage  # noqa: F401  (the photograph ships in scikit-image)
    except ImportError as e:
        raise ValueError("'photo' needs scikit-image (pip install -e '.[test]')") from e


def _must_exist(path: str) -> None:
    if not Path(path).expanduser().is_file():
        raise ValueError(f"{path} does not exist")


class CameraRun:
    """The camera service as `run_service` drives it."""

    def __init__(self, ctx: Context) -> None:
        cv2.setNumThreads(1)  # one core for recognition; the agent and the router need the others
        try:
            self.service = CameraService(ctx.cfg, ctx.bus)
        except MazeError as e:
            raise ConfigError(f"config key agent.maze: {e}") from e
        self.service.start()
        log.info(
            "camera running: source %s, user %s, on %s",
            self.service.source.name,
            ctx.cfg.camera.user,
            ctx.cfg.rig.connect,
        )

    def run(self, stop: threading.Event) -> None:
        self.service.run(stop)

    def close(self) -> None:
        self.service.stop()
        log.info(
            "stopping after %d frames (%d dropped as stale)",
            self.service.frames_processed,
            self.service.grabber.frames_dropped,
        )


SERVICE = ServiceDefinition(
    name="camera", description=__doc__.split("\n\n")[0], build=CameraRun, check=check, stop_bound_s=10.0
)


def main(argv: list[str] | None = None) -> int:
    return run_service(SERVICE, argv)


if __name__ == "__main__":
    sys.exit(main())
