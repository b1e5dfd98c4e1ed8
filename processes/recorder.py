"""earl-recorder: every message on `earl/<rig_id>/**` into the current session's MCAP recording.

The session comes from `agent/status` (its cached copy too, so a recorder started mid-run finds the run
at once): the recording is `<rig.session_dir>/<session>/recording-NNN.mcap`, a new part each time the
recorder starts, and a new file when the agent begins another session. Messages that arrive while no
session is known (the agent idle before its first run) are held in memory, up to
`recorder.preroll_messages`, and written at the start of the next session's file. A replay on this rig
(`agent/status` with `replay=true`) is not recorded again.

Zenoh threads only stamp and queue each sample; one loop writes them, closes a chunk every
`recorder.chunk_seconds` (fsync'd, so a `kill -9` loses at most that much) and finishes the file on
SIGTERM/SIGINT. `camera/preview` is recorded at most `recorder.preview_hz` times a second. With
`recorder.foxglove = true` the same loop also feeds a Foxglove WebSocket bridge on loopback.
See docs/recording.md.
"""

from __future__ import annotations

import collections
import json
import logging
import queue
import sys
import threading
import time
from pathlib import Path

from rig.bus import Bus, BusError
from rig.config import RigConfig
from rig.service import Context, ServiceDefinition, run_service
from rig.recording.channels import is_image
from rig.recording.foxglove_bridge import FoxgloveBridge, FoxgloveError
from rig.recording.writer import RecordingWriter, next_part_path

log = logging.getLogger("earl.recorder")

STATUS_KEY = "agent/status"
BATCH = 2000  # samples written per wake-up at most, so chunk deadlines are checked under load too


class RecorderService:
    """Subscribes the whole rig, writes the current session's recording, feeds the optional bridge."""

    def __init__(self, cfg: RigConfig, bus: Bus, *, bridge: FoxgloveBridge | None = None) -> None:
        self.cfg = cfg
        self.bus = bus
        self.bridge = bridge
        self.session: str | None = None
        self.writer: RecordingWriter | None = None
        self.received = 0
        self.recorded = 0
        self._replaying = False
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._preroll: collections.deque = collections.deque(maxlen=max(cfg.recorder.preroll_messages, 1))
        self._preroll_dropped = 0
        self._last_preview_ns = 0
        bus.subscribe_raw("**", self._on_sample, stamped=True)
        # the agent's cached status says which session is on, before it next publishes one
        bus.subscribe_raw(STATUS_KEY, self._on_cached_status, history=True)

    # --- Zenoh threads: stamp and queue -------------------------------------------------------------

    def _on_sample(self, key: str, payload: bytes, publish_ns: int | None) -> None:
        self._queue.put((key, payload, publish_ns, time.time_ns()))

    def _on_cached_status(self, key: str, payload: bytes) -> None:
        self._queue.put((None, payload, None, 0))  # a hint only: the live copy is recorded via **

    # --- the writing loop ---------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Write until `stop` is set; close() then writes what is still queued and finishes the file."""
        while not stop.is_set():
            wait = self.writer.flush_due() if self.writer is not None else 0.5
            try:
                item = self._queue.get(timeout=min(wait, 0.5))
            except queue.Empty:
                continue
            self.handle(*item)
            for _ in range(BATCH):
                try:
                    self.handle(*self._queue.get_nowait())
                except queue.Empty:
                    break

    def handle(self, key: str | None, payload: bytes, publish_ns: int | None, log_ns: int) -> None:
        if key is None or key == STATUS_KEY:
            self._follow_status(payload)
            if key is None:
                return
        self.received += 1
        if self.bridge is not None:
            self.bridge.log(key, payload, log_ns)
        if self._replaying:
            return
        if is_image(key):
            if self.cfg.recorder.preview_hz <= 0 or log_ns - self._last_preview_ns < 1e9 / self.cfg.recorder.preview_hz:
                return
            self._last_preview_ns = log_ns
        if self.writer is None:
            if len(self._preroll) == self._preroll.maxlen:
                self._preroll_dropped += 1
            self._preroll.append((key, payload, publish_ns, log_ns))
            return
        self.writer.write(key, payload, log_time_ns=log_ns, publish_time_ns=publish_ns)
        self.recorded += 1

    def _follow_status(self, payload: bytes) -> None:
        try:
            status = json.loads(payload)
            session, replay = status.get("session"), bool(status.get("replay", False))
        except (ValueError, AttributeError):
            return  # recorded as it is; the bus's own subscribers log malformed payloads
        if replay != self._replaying:
            self._replaying = replay
            if replay:
                log.info("a replay is playing on rig %s: not recording it", self.bus.rig_id)
                self._close_file()
                self.session = None
        if replay or not isinstance(session, str) or not session or session == self.session:
            return
        self._open_file(session)

    def _open_file(self, session: str) -> None:
        self._close_file()
        directory = Path(self.cfg.rig.session_dir).expanduser() / session
        directory.mkdir(parents=True, exist_ok=True)
        number, path = next_part_path(directory)
        self.writer = RecordingWriter(
            path, chunk_seconds=self.cfg.recorder.chunk_seconds, compression=self.cfg.recorder.compression,
            metadata={"rig_id": self.bus.rig_id, "session": session, "part": str(number),
                      "started": f"{time.time():.6f}"})
        self.session = session
        log.info("recording session %s into %s", session, path)
        if self._preroll_dropped:
            log.warning("%d messages from before the session were dropped (recorder.preroll_messages = %d)",
                        self._preroll_dropped, self.cfg.recorder.preroll_messages)
        while self._preroll:
            key, payload, publish_ns, log_ns = self._preroll.popleft()
            self.writer.write(key, payload, log_time_ns=log_ns, publish_time_ns=publish_ns)
            self.recorded += 1
        self._preroll_dropped = 0

    def _close_file(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None

    def close(self) -> None:
        """Write what is queued, then finish the file (summary and footer)."""
        while True:
            try:
                self.handle(*self._queue.get_nowait())
            except queue.Empty:
                break
        self._close_file()
        if self.bridge is not None:
            self.bridge.close()
        log.info("stopped: %d messages received, %d recorded", self.received, self.recorded)


def build(ctx: Context) -> RecorderService:
    cfg = ctx.cfg
    bridge = None
    if cfg.recorder.foxglove:
        try:
            bridge = FoxgloveBridge(port=cfg.recorder.foxglove_port, pose_hz=cfg.recorder.foxglove_pose_hz)
        except FoxgloveError as e:
            raise BusError(str(e)) from e  # a busy port: logged, exit 1, restarted by the supervisor
    log.info("recording rig %s into %s", cfg.rig.rig_id, cfg.rig.session_dir)
    return RecorderService(cfg, ctx.bus, bridge=bridge)


SERVICE = ServiceDefinition(name="recorder", description=__doc__.split("\n\n")[0], build=build, stop_bound_s=10.0)


def main(argv: list[str] | None = None) -> int:
    return run_service(SERVICE, argv)


if __name__ == "__main__":
    sys.exit(main())
