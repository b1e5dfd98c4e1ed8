"""The capture thread: keeps only the newest frame, reopens a lost source with backoff.

Recognition asks for "the newest frame after the one I processed"; frames it was too slow for are
overwritten, never queued, so latency cannot build up behind a slow consumer. A source that must not
lose frames (`every_frame`, a video processed as fast as recognition goes) is instead held back until
its previous frame was taken. Problems (a camera that vanished, a file that ended) are logged and
reported through `on_problem`, and the thread keeps trying: the process never dies because a camera
went away.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from rig.recognition.sources import Frame, FrameSource, SourceEnded, SourceLost

log = logging.getLogger(__name__)


class LatestFrameGrabber:
    def __init__(
        self,
        source: FrameSource,
        *,
        retry_first_s: float = 0.25,
        retry_max_s: float = 10.0,
        on_problem: Callable[[str], None] | None = None,
    ) -> None:
        self.source = source
        self.retry_first_s, self.retry_max_s = retry_first_s, retry_max_s
        self.on_problem = on_problem or (lambda message: None)
        self.problem: str | None = None  # why no frames come now; None while they do
        self.ended = False
        self.frames_captured = 0
        self.frames_dropped = 0  # overwritten before anyone took them
        self._latest: Frame | None = None
        self._sequence = 0
        self._taken = 0
        self._condition = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"capture-{source.name}", daemon=True)

    def start(self) -> LatestFrameGrabber:
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        with self._condition:
            self._condition.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def __enter__(self) -> LatestFrameGrabber:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def next_frame(self, after: int, timeout: float) -> tuple[int, Frame] | None:
        """(sequence, frame) of the newest frame with sequence > `after`, or None after `timeout` seconds."""
        with self._condition:
            if not self._condition.wait_for(lambda: self._sequence > after or self._stop.is_set(), timeout):
                return None
            if self._sequence <= after or self._latest is None:
                return None
            self._taken = self._sequence
            self._condition.notify_all()  # an every-frame source waits for this
            return self._sequence, self._latest

    def _publish(self, frame: Frame) -> None:
        with self._condition:
            if getattr(self.source, "every_frame", False):
                self._condition.wait_for(lambda: self._taken >= self._sequence or self._stop.is_set())
                if self._stop.is_set():
                    return  # stopping: the frame is not lost to a slow consumer, nobody wants it
            if self._sequence > self._taken:
                self.frames_dropped += 1
            self._latest = frame
            self._sequence += 1
            self.frames_captured += 1
            self._condition.notify_all()

    def _report(self, message: str) -> None:
        self.problem = message
        try:
            self.on_problem(message)
        except Exception:  # a reporting bug must not stop capture
            log.exception("problem handler failed")

    def _run(self) -> None:
        delay = self.retry_first_s
        while not self._stop.is_set():
            try:
                self.source.open()
                while not self._stop.is_set():
                    frame = self.source.read()
                    if self.problem is not None:
                        log.warning("%s source is delivering frames again", self.source.name)
                        self.problem = None
                    delay = self.retry_first_s
                    self._publish(frame)
            except SourceEnded as e:
                self.ended = True
                log.warning("%s; no more frames (set camera.loop = true to replay it)", e)
                self._report(str(e))
                self._stop.wait()
            except SourceLost as e:
                log.warning("%s; retrying in %.1f s", e, delay)
                self._report(str(e))
                self._stop.wait(delay)
                delay = min(delay * 2, self.retry_max_s)
            except Exception as e:  # an unexpected OpenCV error: treat it like a lost source
                log.exception("capture from %s failed", self.source.name)
                self._report(f"capture failed: {e!r}")
                self._stop.wait(delay)
                delay = min(delay * 2, self.retry_max_s)
            finally:
                try:
                    self.source.close()
                except Exception:
                    log.exception("closing %s failed", self.source.name)
