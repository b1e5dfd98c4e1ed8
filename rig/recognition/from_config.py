"""Build the recognition parts from the `[camera]` config section (one place for the process, the CLI and
the benchmarks)."""

from __future__ import annotations

import logging

from rig.config import CameraSection, ConfigError, RigConfig, load_config
from rig.recognition.calibration import CalibrationSession
from rig.recognition.capture_quality import CaptureLimits
from rig.recognition.prototypes import CalibrationFileError, CalibrationStore, Prototypes, check_user
from rig.recognition.recognizer import Recognizer
from rig.recognition.sources import (
    ExpressionScript,
    FrameSource,
    HeadFilmSource,
    SyntheticFaceSource,
    VideoFileSource,
    WebcamSource,
    parse_script,
)
from rig.recognition.synthetic import FaceIdentity
from rig.recognition.tracking import StickerTracker, TrackerSettings

log = logging.getLogger(__name__)


def tracker_settings(camera: CameraSection, prototypes: Prototypes | None = None) -> TrackerSettings:
    """The sticker tracker's settings; a calibrated user's measured sticker hue replaces camera.sticker_hue."""
    hue = camera.sticker_hue
    if prototypes is not None and prototypes.sticker_hue is not None:
        hue = int(round(prototypes.sticker_hue)) % 180
    return TrackerSettings(
        sticker_hue=hue,
        hue_tolerance=camera.hue_tolerance,
        min_saturation=camera.min_saturation,
        min_value=camera.min_value,
        min_blob_area=camera.min_blob_area,
        max_blob_area=camera.max_blob_area,
    )


def make_tracker(camera: CameraSection, prototypes: Prototypes | None = None):
    """A StickerTracker or a LandmarkTracker (`camera.tracker`), both `track(image) -> Constellation`."""
    if camera.tracker == "landmarks":
        # Imported here, not at the top: dlib is loaded only by a camera that uses landmarks.
        from rig.recognition.landmarks import LandmarkTracker

        return LandmarkTracker(camera.landmark_detect_every)
    return StickerTracker(tracker_settings(camera, prototypes))


def check_tracker(camera: CameraSection) -> None:
    """ConfigError naming camera.tracker when the landmarks tracker cannot run here (no model, no dlib)."""
    if camera.tracker != "landmarks":
        return
    try:
        from rig.recognition.landmarks import predictor_path

        predictor_path()
    except (ImportError, RuntimeError) as e:
        raise ConfigError(f"config key camera.tracker: 'landmarks' cannot run here: {e}") from e


def config_for_user(args) -> tuple[RigConfig, str]:
    """A recognition CLI's config (--config, --set) and user (--user, else camera.user), checked;
    ConfigError or ValueError naming the problem."""
    cfg = load_config(args.config, args.set)
    user = check_user(args.user or cfg.camera.user)
    check_tracker(cfg.camera)
    return cfg, user


def capture_limits(camera: CameraSection) -> CaptureLimits:
    return CaptureLimits(
        max_spread=camera.calibration_max_spread,
        max_drift=camera.calibration_max_drift,
        min_separation=camera.calibration_min_separation,
        min_tracked=camera.calibration_min_tracked,
    )


def make_calibration(camera: CameraSection, user: str, store: CalibrationStore) -> CalibrationSession:
    """A calibration wizard with the configured checks (and colour learning with the sticker tracker)."""
    return CalibrationSession(
        user,
        store,
        camera.calibration_frames,
        limits=capture_limits(camera),
        weights=camera.point_weights,
        stickers=tracker_settings(camera) if camera.tracker == "stickers" else None,
    )


def make_recognizer(camera: CameraSection, prototypes: Prototypes) -> Recognizer:
    return Recognizer(prototypes, camera.point_weights, camera.temperature)


def make_source(camera: CameraSection, seed: int = 0) -> FrameSource:
    if camera.source == "webcam":
        return WebcamSource(camera.device, camera.width, camera.height, camera.fps)
    if camera.source == "file":
        pace = {"file": "file", "fps": camera.fps, "every_frame": None}[camera.file_pace]
        return VideoFileSource(camera.file, loop=camera.loop, pace=pace)
    if camera.source == "head":
        return HeadFilmSource(
            camera.width,
            camera.height,
            camera.fps,
            sticker_hue=camera.synthetic_hue,
            noise=camera.synthetic_noise,
            motion=camera.synthetic_motion,
            seed=seed,
        )
    script = ExpressionScript(parse_script(camera.synthetic_script))
    return SyntheticFaceSource(
        camera.width,
        camera.height,
        camera.fps,
        sticker_hue=camera.synthetic_hue,
        noise=camera.synthetic_noise,
        motion=camera.synthetic_motion,
        script=script if camera.synthetic_driver == "script" else None,
        seed=seed,
        identity=FaceIdentity.random(camera.synthetic_face) if camera.synthetic_face else None,
        look=camera.synthetic_look,
    )


def load_prototypes(camera: CameraSection, user: str) -> tuple[Prototypes, str | None]:
    """The user's calibrated prototypes, or the built-in ones with the reason (None when simply uncalibrated)."""
    store = CalibrationStore(camera.calibration_dir)
    try:
        prototypes = store.load(user)
    except (CalibrationFileError, ValueError) as e:
        log.error("%s; using the built-in prototypes", e)
        return Prototypes.built_in(), str(e)
    if prototypes is None:
        log.info(
            "no calibration for user %r in %s; using the built-in prototypes (an average face)", user, store.directory
        )
        return Prototypes.built_in(), None
    log.info("using %s's calibration from %s", user, prototypes.source)
    return prototypes, None
