"""Build the recognition parts from the `[camera]` config section (one place for the process, the CLI and
the benchmarks)."""

from __future__ import annotations

import logging

from rig.config import CameraSection
from rig.recognition.prototypes import CalibrationFileError, CalibrationStore, Prototypes
from rig.recognition.recognizer import Recognizer
from rig.recognition.sources import (ExpressionScript, FrameSource, SyntheticFaceSource, VideoFileSource,
                                     WebcamSource, parse_script)
from rig.recognition.synthetic import FaceIdentity
from rig.recognition.tracking import StickerTracker, TrackerSettings

log = logging.getLogger(__name__)


def tracker_settings(camera: CameraSection) -> TrackerSettings:
    return TrackerSettings(sticker_hue=camera.sticker_hue, hue_tolerance=camera.hue_tolerance,
                           min_saturation=camera.min_saturation, min_value=camera.min_value,
                           min_blob_area=camera.min_blob_area, max_blob_area=camera.max_blob_area)


def make_tracker(camera: CameraSection) -> StickerTracker:
    return StickerTracker(tracker_settings(camera))


def make_recognizer(camera: CameraSection, prototypes: Prototypes) -> Recognizer:
    return Recognizer(prototypes, camera.point_weights, camera.temperature)


def make_source(camera: CameraSection, seed: int = 0) -> FrameSource:
    if camera.source == "webcam":
        return WebcamSource(camera.device, camera.width, camera.height, camera.fps)
    if camera.source == "file":
        return VideoFileSource(camera.file, loop=camera.loop)
    script = ExpressionScript(parse_script(camera.synthetic_script))
    return SyntheticFaceSource(camera.width, camera.height, camera.fps, sticker_hue=camera.synthetic_hue,
                               noise=camera.synthetic_noise, motion=camera.synthetic_motion,
                               script=script if camera.synthetic_driver == "script" else None, seed=seed,
                               identity=FaceIdentity.random(camera.synthetic_face) if camera.synthetic_face else None)


def load_prototypes(camera: CameraSection, user: str) -> tuple[Prototypes, str | None]:
    """The user's calibrated prototypes, or the built-in ones with the reason (None when simply uncalibrated)."""
    store = CalibrationStore(camera.calibration_dir)
    try:
        prototypes = store.load(user)
    except (CalibrationFileError, ValueError) as e:
        log.error("%s; using the built-in prototypes", e)
        return Prototypes.built_in(), str(e)
    if prototypes is None:
        log.info("no calibration for user %r in %s; using the built-in prototypes (an average face)",
                 user, store.directory)
        return Prototypes.built_in(), None
    log.info("using %s's calibration from %s", user, prototypes.source)
    return prototypes, None
