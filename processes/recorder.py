"""earl-recorder: every message on `earl/<rig_id>/**` into the current session's MCAP recording.

The session comes from `agent/status` (its cached copy too, so a recorder started mid-run finds the run
at once): the recording is `<rig.session_dir>/<session>/recording-NNN.mcap`, a new part each time the
recorder starts, and a new file when the agent begins another session. Messages that arrive while no
session is known (the agent idle before its first run) are held in memory, up to
`recorder.preroll_messages`, and written at the start of the next session's file. A session is followed only
once its directory holds the agent's `session.json` (written before the agent announces it). A replay on this rig
(`agent/status` with `replay=true` while a process holds the replay token `alive/replay`) is not recorded
again; the flag from anyone else is ignored (and logged).

Nothing a message says is trusted: `agent/status` goes through the bus guard (`rig.messages.decode`), a
session name that is not a plain directory name (`rig.session.name_problem`) is ignored, a message over its
key's size cap (MAX_JSON_BYTES, MAX_IMAGE_BYTES) or beyond MAX_CHANNELS keys is dropped, counted and logged
(rate-limited, `rig.ratelimit`). A full disk (a failed write, or less than `rig.min_free_mb` free) holds the
recording, counting what it drops; once there is room it goes on in a new part whose metadata records the
gap (`gap_start`, `gap_end`, `gap_dropped`, `gap_reason`).

Nothing that reaches the recorder is lost unnoticed: one advanced subscriber on `**` (`Bus.receive_all`)
takes live samples and refills a gap from the publisher's cache when it sees one (kept keys, `agent/step`,
`emotion/state`); what a cache no longer holds is written into the file as a `recorder/gap` record. At
start the recorder also asks every cache for what it holds (`Bus.fetch_cached`, twice), so a restarted
recorder refills what it missed. Zenoh's threads only fill a FIFO
(no Python lock needed); a receiving thread stamps each sample and moves it into a queue of
`recorder.queue_messages`; what does not fit is counted and written as a `recorder/gap` (overflow). The
writing loop writes, closes a chunk every `recorder.chunk_seconds` (fsync'd, so a `kill -9` loses at most
that much) and on SIGTERM/SIGINT writes what is still arriving (until the bus is quiet) before it finishes
the file; `earl up` stops it after every process it records. Gap records also go out on the bus.
`camera/preview` is recorded at most `recorder.preview_hz` times a second, and never with
`rig.keep_face_video = false`. With
`recorder.foxglove = true` the same loop also feeds a Foxglove WebSocket bridge on loopback.
See docs/recording.md.
"""

from __future__ import annotations

import collections
import logging
import queue
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from rig import messages
from rig.bus import Bus, BusError
from rig.config import RigConfig
from rig.files import free_mb
from rig.messages import AgentStatus, MessageError, RecorderGap, now
from rig.ratelimit import RateLimitedLog, cut
from rig.recording.replay import PROCESS as REPLAY_PROCESS
from rig.session import name_problem
from rig.service import Context, ServiceDefinition, run_service
from rig.recording.channels import is_image
from rig.recording.writer import RecordingWriter, ends_complete, next_part_path, part_paths

if TYPE_CHECKING:
    from rig.recording.foxglove_bridge import FoxgloveBridge

log = logging.getLogger("earl.recorder")

STATUS_KEY = "agent/status"
GAP_KEY = "recorder/gap"
TRIAL_KEY = "agent/trial"
# Keys received but not recorded: our own gap records come back from the bus (they are written directly).
NOT_RECORDED = frozenset({GAP_KEY})
RECEIVE_FIFO = 100_000  # samples Zenoh's threads may hold for the receiving thread (a history refill at once)
REFILL_DELAY_S = 1.0  # the second cache fetch starts this long after the stream's subscription
REFILL_S = 5.0  # and the stream's own copies of what it fetched have reached the queue this long after it
FETCH_TIMEOUT_S = 30.0  # a cache fetch's replies (tens of thousands at once) come within this
STATUS_WAIT_S = 1.0  # at start, how long to wait for the agent's cached status before taking everything
DRAIN_QUIET_S = 0.3  # at stop: what arrives until the bus has been quiet this long is still written...
DRAIN_MAX_S = 3.0  # ...for at most this long
MAX_SOURCES = 1024  # publisher id -> key, to name the key of a gap
BATCH = 2000  # samples written per wake-up at most, so chunk deadlines are checked under load too
# Per-key size caps: the rig's JSON messages are refused by every subscriber above the bus's limit, so a
# bigger one is nobody's data; a preview JPEG is tens of kB. Anything larger is dropped, counted and logged.
MAX_JSON_BYTES = messages.MAX_PAYLOAD_BYTES
MAX_IMAGE_BYTES = 1024 * 1024
MAX_CHANNELS = 256  # distinct keys in one file: a flood of invented keys cannot grow it without bound
DISK_CHECK_SECONDS = 1.0
GAP_REASONS = {
    "missed": "a publisher's cache no longer held missed samples",
    "overflow": "the recorder's queue was full (recorder.queue_messages)",
    "disk-full": "the disk was full",
    "restart": "the session's previous part ends torn (a killed recorder); what no cache held is lost",
}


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
        self._queue: queue.Queue = queue.Queue(maxsize=cfg.recorder.queue_messages)
        self._preroll: collections.deque = collections.deque(maxlen=max(cfg.recorder.preroll_messages, 1))
        self._preroll_dropped = 0
        self._last_preview_ns = 0
        self.dropped: collections.Counter = collections.Counter()  # why -> messages not recorded
        self._notes = RateLimitedLog(log)
        self._replay_alive = False  # a process holds alive/replay: only then is a replay flag believed
        self._held: tuple[float, str] | None = None  # (since, why) while the disk is full
        self._held_dropped = 0
        self._last_disk_check = 0.0
        self.not_recorded: set[str] = set(NOT_RECORDED)  # keys received (bridge) but never written
        self.overflowed = 0  # samples the queue had no room for, in all
        self._overflow: list[float] = []  # [count, first, last] of the overflow not yet written as a gap
        self._misses: collections.deque = collections.deque()  # (source, count, when) from Zenoh's thread
        self._sources: dict[str, str] = {}  # publisher id -> its key, to say which key a gap is on
        self._lock = threading.Lock()
        self._opened_any = False
        self._trials_seen: set[int] = set()  # agent/trial payloads recorded (hashes)
        bus.watch_alive(self._on_alive)
        # the agent's cached status says which session is on: wait for it a moment, so that what the
        # caches refill below goes straight into that session's file
        self._status_seen = threading.Event()
        bus.subscribe_raw(STATUS_KEY, self._on_cached_status, history=True)
        self._status_seen.wait(STATUS_WAIT_S)
        self._subscribed = time.time()  # what was published before this came from caches (a refill)
        self._subscribed_ns = int(self._subscribed * 1e9)
        self._stream = bus.receive_all("**", capacity=RECEIVE_FIFO, on_miss=self._on_miss)
        self._receiver = threading.Thread(target=self._receive, name="recorder-receive", daemon=True)
        self._receiver.start()
        # What the caches hold is fetched directly (Bus.fetch_cached), not only through the stream's own
        # history: that came back without a busy agent's whole step cache. Two fetches: one now, one
        # REFILL_DELAY_S later for a sample published after the caches answered and before the publisher
        # knew of the new subscription (in neither otherwise). What was published before that cutoff is
        # written once, whichever way it came (_refilled), until the second fetch's replies are all handled
        # (the queue empty once `fetched` is set: they were all queued before it) and REFILL_S have passed
        # (the stream's live copies of the same samples, behind in Zenoh's FIFO under load, are in too).
        self._refilled: set[tuple[str, int]] = set()
        self._refill_origin: collections.Counter = collections.Counter()
        self._refill_done = False
        self.fetched = threading.Event()  # both cache fetches have answered
        self._fetched_at = 0.0
        self._refill_cutoff_ns = self._subscribed_ns + int(REFILL_DELAY_S * 1e9)
        threading.Thread(target=self._fetch_caches, name="recorder-fetch", daemon=True).start()

    # --- receiving: Zenoh's FIFO -> stamped -> the bounded queue (overflow counted) ---------------------

    def _receive(self) -> None:
        while (sample := self._stream.next()) is not None:
            key, payload, publish_ns, source = sample
            self._enqueue((key, payload, publish_ns, time.time_ns(), source))

    def _enqueue(self, item: tuple) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            now = time.time()
            with self._lock:
                self.overflowed += 1
                if self._overflow:
                    self._overflow[0] += 1
                    self._overflow[2] = now
                else:
                    self._overflow = [1, now, now]

    def _on_cached_status(self, key: str, payload: bytes) -> None:
        try:  # a hint only (the live copy is recorded via **): never worth blocking a Zenoh thread for
            self._queue.put_nowait((None, payload, None, 0, None))
        except queue.Full:
            pass
        self._status_seen.set()

    def _fetch_caches(self) -> None:
        """Fetch every cache on the rig now and REFILL_DELAY_S after subscribing."""
        fetched = []
        for at in (0.0, REFILL_DELAY_S):
            time.sleep(max(0.0, self._subscribed + at - time.time()))
            try:
                fetched.append(self.bus.fetch_cached("**", self._on_refill, timeout=FETCH_TIMEOUT_S))
            except Exception as e:  # closing, or the router went away: the stream goes on
                log.warning("fetching the publishers' caches failed: %s", e)
        log.info("the publishers' caches answered %s samples", " and ".join(map(str, fetched)) or "no")
        self._fetched_at = time.monotonic()
        self.fetched.set()

    def _on_refill(self, key: str, payload: bytes, publish_ns: int | None) -> None:
        if publish_ns is None or publish_ns >= self._refill_cutoff_ns:
            return  # live: the stream has it
        self._enqueue((key, payload, publish_ns, time.time_ns(), None))

    def _on_miss(self, source: str, count: int) -> None:
        self._misses.append((source, count, time.time()))

    def _on_alive(self, process: str, alive: bool) -> None:
        if process == REPLAY_PROCESS:
            self._replay_alive = alive

    # --- the writing loop ---------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Write until `stop` is set; close() then writes what is still queued and finishes the file."""
        while not stop.is_set():
            wait = self._flush_due()
            try:
                item = self._queue.get(timeout=min(wait, 0.5))
            except queue.Empty:
                self.write_gaps()
                self._tend_refill()
                continue
            self.handle(*item)
            self.check_disk()
            for _ in range(BATCH):
                try:
                    self.handle(*self._queue.get_nowait())
                except queue.Empty:
                    break
            self.write_gaps()
            self._tend_refill()

    def _tend_refill(self) -> None:
        """Once both cache fetches have answered, REFILL_S have passed and the queue has been empty (every
        reply handled): one source again, nothing comes twice (and a skewed remote clock cannot grow the set)."""
        if (
            self._refill_done
            or not self.fetched.is_set()
            or time.monotonic() - self._fetched_at < REFILL_S
            or not self._queue.empty()
        ):
            return
        self._refill_done = True
        self._refilled.clear()
        log.info(
            "refilled %d messages published before this recorder subscribed (first brought by: %s)",
            sum(self._refill_origin.values()),
            ", ".join(f"{where} {n}" for where, n in self._refill_origin.items()) or "-",
        )

    def _flush_due(self) -> float:
        if self.writer is None:
            self.check_disk()  # a held recorder looks for room even when nothing arrives
            return 0.5
        try:
            return self.writer.flush_due()
        except OSError as e:
            self._hold(f"flushing {self.writer.path} failed: {e}")
            return 0.5

    def handle(
        self, key: str | None, payload: bytes, publish_ns: int | None, log_ns: int, source: str | None = None
    ) -> None:
        if key is None or key == STATUS_KEY:
            self._follow_status(payload)
            if key is None:
                return
        self.received += 1
        if source is not None and (source in self._sources or len(self._sources) < MAX_SOURCES):
            self._sources[source] = key
        if is_image(key) and not self.cfg.rig.keep_face_video:
            return  # no consent to keep face video: neither recorded nor bridged (docs/study.md)
        if self._too_big(key, payload):
            return
        if self.bridge is not None:
            self.bridge.log(key, payload, log_ns)
        if self._replaying or key in self.not_recorded:
            return
        if publish_ns is not None and publish_ns < self._refill_cutoff_ns and not self._refill_done:  # maybe twice
            if (key, publish_ns) in self._refilled:
                return
            self._refilled.add((key, publish_ns))
            if publish_ns < self._subscribed_ns:
                self._refill_origin["the stream" if source is not None else "a cache fetch"] += 1
        if key == TRIAL_KEY:  # a restarted agent's history cache sends the run's trials again: once is enough
            digest = hash(payload)
            if digest in self._trials_seen:
                return
            self._trials_seen.add(digest)
        if is_image(key):
            if self.cfg.recorder.preview_hz <= 0 or log_ns - self._last_preview_ns < 1e9 / self.cfg.recorder.preview_hz:
                return
            self._last_preview_ns = log_ns
        if self.writer is not None and not self.writer.has_channel(key) and self.writer.channel_count >= MAX_CHANNELS:
            self._drop(
                "channels", "a key beyond the first %d of this file (%s) is not recorded", MAX_CHANNELS, cut(key)
            )
            return
        self._write(key, payload, publish_ns, log_ns)

    def _too_big(self, key: str, payload: bytes) -> bool:
        cap = MAX_IMAGE_BYTES if is_image(key) else MAX_JSON_BYTES
        if len(payload) <= cap:
            return False
        self._drop("size", "a %d-byte message on %s is over the %d-byte cap: not recorded", len(payload), cut(key), cap)
        return True

    def _drop(self, why: str, fmt: str, *args: object) -> None:
        self.dropped[why] += 1
        self._notes.warning(why, fmt + " (%d dropped so far)", *args, sum(self.dropped.values()))

    def _follow_status(self, payload: bytes) -> None:
        try:  # the bus guard (size, depth, schema) before anything of it is believed
            status = messages.decode(payload, AgentStatus)
        except MessageError:
            return  # recorded as it is (if under the cap); the bus's own subscribers log malformed payloads
        session, replay = status.session, bool(status.replay)
        if replay and not self._replay_alive:
            self._notes.warning(
                "replay-flag",
                "an agent/status with replay=true from a process without the "
                "replay token (alive/%s) is ignored: recording goes on",
                REPLAY_PROCESS,
            )
            replay = False
        if session and name_problem(session) is not None:
            self._notes.warning(
                "session-name",
                "agent/status names session %s: %s; not a directory name, ignored",
                cut(session),
                name_problem(session),
            )
            return
        root = Path(self.cfg.rig.session_dir).expanduser()
        if session and not replay and session != self.session and not (root / session / "session.json").is_file():
            # the agent writes session.json before it announces a session: anything else is made up
            self._notes.warning(
                "session-unknown",
                "agent/status names session %s, which has no session.json "
                "under %s: not a session of this rig's agent; ignored",
                cut(session),
                root,
            )
            return
        if replay != self._replaying:
            self._replaying = replay
            if replay:
                log.info("a replay is playing on rig %s: not recording it", self.bus.rig_id)
                self._close_file()
                self.session = None
        if replay or not isinstance(session, str) or not session or session == self.session:
            return
        self._open_file(session)

    def _open_file(self, session: str, gap: dict[str, str] | None = None) -> None:
        self._close_file()
        self.session = session
        if self._held is not None:
            return  # opened when the disk has room again
        directory = Path(self.cfg.rig.session_dir).expanduser() / session
        try:
            directory.mkdir(parents=True, exist_ok=True)
            number, path = next_part_path(directory)
            self.writer = RecordingWriter(
                path,
                chunk_seconds=self.cfg.recorder.chunk_seconds,
                compression=self.cfg.recorder.compression,
                metadata={
                    "rig_id": self.bus.rig_id,
                    "session": session,
                    "part": str(number),
                    "started": f"{time.time():.6f}",
                    "subscribed": f"{self._subscribed:.6f}",
                    **(gap or {}),
                },
            )
        except OSError as e:
            self._hold(f"opening a recording in {directory} failed: {e}")
            return
        log.info("recording session %s into %s", session, path)
        if not self._opened_any:  # a torn part before it is this recorder's predecessor's
            self._mark_restart(directory, path)
        self._opened_any = True
        if self._preroll_dropped:
            log.warning(
                "%d messages from before the session were dropped (recorder.preroll_messages = %d)",
                self._preroll_dropped,
                self.cfg.recorder.preroll_messages,
            )
        while self._preroll and self.writer is not None:
            key, payload, publish_ns, log_ns = self._preroll.popleft()
            try:
                self.writer.write(key, payload, log_time_ns=log_ns, publish_time_ns=publish_ns)
            except OSError as e:
                self._hold(f"writing {path} failed: {e}")
                break
            self.recorded += 1
        self._preroll_dropped = 0

    def _mark_restart(self, directory: Path, path: Path) -> None:
        """A part after a torn one (no MCAP footer: its recorder was killed) starts with a restart gap from
        that part's last write (its mtime: chunks are fsync'd as written) to when this recorder subscribed."""
        parts = [p for p in part_paths(directory) if p != path]
        if not parts or ends_complete(parts[-1]):
            return
        try:
            since = parts[-1].stat().st_mtime
        except OSError:
            return
        self._gap(RecorderGap(reason="restart", count=0, start=since, end=self._subscribed, time=now()))

    def _close_file(self) -> None:
        writer, self.writer = self.writer, None
        if writer is not None:
            try:
                writer.close()
            except OSError as e:  # a full disk: what was flushed before stays readable (chunks are fsync'd)
                log.error("cannot finish %s: %s; its flushed chunks stay readable", writer.path, e)

    # --- a full disk: hold, drop (counted), resume in a new part that records the gap ------------------

    def _hold(self, why: str) -> None:
        if self._held is None:
            log.error(
                "disk full: %s; recording is held (what is on disk stays readable) and goes on in a new "
                "part once space is freed",
                why,
            )
            self._held = (time.time(), why)
            self._held_dropped = 0
        self._close_file()

    def check_disk(self) -> None:
        """At most every DISK_CHECK_SECONDS: hold below rig.min_free_mb; resume once there is room (a floor of
        0 holds only on a failed write and tries again here)."""
        tick = time.monotonic()
        if tick - self._last_disk_check < DISK_CHECK_SECONDS:
            return
        self._last_disk_check = tick
        floor = self.cfg.rig.min_free_mb
        try:
            free = free_mb(self.cfg.rig.session_dir)
        except OSError:
            return
        if self._held is None:
            if free < floor and self.writer is not None:
                self._hold(f"{free:.0f} MB free under {self.cfg.rig.session_dir}, below rig.min_free_mb = {floor}")
            return
        if free < max(floor, 1):
            return
        since, why = self._held
        dropped, self._held = self._held_dropped, None
        gap = {
            "gap_start": f"{since:.6f}",
            "gap_end": f"{time.time():.6f}",
            "gap_dropped": str(dropped),
            "gap_reason": why[:200],
        }
        log.warning(
            "disk space is back (%.0f MB free): recording goes on; %d messages were not recorded", free, dropped
        )
        if self.session is not None:
            self._open_file(self.session, gap)
            self._gap(RecorderGap(reason="disk-full", count=dropped, start=since, end=time.time(), time=now()))

    # --- gaps: what a cache could not refill, what the queue had no room for ---------------------------

    def write_gaps(self) -> None:
        """Write (and announce) a `recorder/gap` for each miss Zenoh reported and for a finished overflow."""
        while self._misses:
            source, count, when = self._misses.popleft()
            self._gap(
                RecorderGap(
                    reason="missed",
                    count=count,
                    key=self._sources.get(source, ""),
                    source=source,
                    start=when,
                    end=when,
                    time=now(),
                )
            )
        with self._lock:
            if not self._overflow or self._queue.full():
                return
            (count, first, last), self._overflow = self._overflow, []
        self._gap(RecorderGap(reason="overflow", count=int(count), start=first, end=last, time=now()))

    def _gap(self, gap: RecorderGap) -> None:
        payload = messages.encode(gap)
        where = f" on {gap.key}" if gap.key else ""
        self._notes.warning(
            f"gap-{gap.reason}",
            "%s: %d messages%s not recorded (%s); a %s record marks it in the file",
            GAP_REASONS[gap.reason],
            gap.count,
            where,
            gap.source or "this recorder",
            GAP_KEY,
        )
        self._write(GAP_KEY, payload, None, time.time_ns())
        try:
            self.bus.publish(GAP_KEY, gap)
        except BusError:
            pass  # closing: the file has it

    def _write(self, key: str, payload: bytes, publish_ns: int | None, log_ns: int) -> None:
        """Into the file (or the pre-session buffer); a failed write holds the recording (full disk)."""
        if self._held is not None:
            self._held_dropped += 1
            return
        if self.writer is None:
            if len(self._preroll) == self._preroll.maxlen:
                self._preroll_dropped += 1
            self._preroll.append((key, payload, publish_ns, log_ns))
            return
        try:
            self.writer.write(key, payload, log_time_ns=log_ns, publish_time_ns=publish_ns)
        except OSError as e:
            self._hold(f"writing {self.writer.path} failed: {e}")
            return
        self.recorded += 1

    def close(self) -> None:
        """Write what is queued and what still arrives until the bus is quiet (the last messages of the
        processes stopped before us), then finish the file (summary and footer)."""
        deadline = time.monotonic() + DRAIN_MAX_S
        quiet_since = time.monotonic()
        while time.monotonic() < deadline:
            try:
                item = self._queue.get(timeout=0.05)
            except queue.Empty:
                if time.monotonic() - quiet_since >= DRAIN_QUIET_S:
                    break
                continue
            self.handle(*item)
            quiet_since = time.monotonic()
        self.write_gaps()
        self._close_file()
        if self.bridge is not None:
            self.bridge.close()
        log.info("stopped: %d messages received, %d recorded", self.received, self.recorded)


def build(ctx: Context) -> RecorderService:
    cfg = ctx.cfg
    bridge = None
    if cfg.recorder.foxglove:
        # imported only when asked for: foxglove-sdk and the maze take a while, and a restarted recorder
        # must be back on the bus at once
        from rig.recording.foxglove_bridge import FoxgloveBridge, FoxgloveError

        try:
            bridge = FoxgloveBridge(port=cfg.recorder.foxglove_port, pose_hz=cfg.recorder.foxglove_pose_hz)
        except FoxgloveError as e:
            raise BusError(str(e)) from e  # a busy port: logged, exit 1, restarted by the supervisor
    log.info("recording rig %s into %s", cfg.rig.rig_id, cfg.rig.session_dir)
    return RecorderService(cfg, ctx.bus, bridge=bridge)


SERVICE = ServiceDefinition(
    name="recorder", description=__doc__.split("\n\n")[0], build=build, stop_bound_s=10.0, owns_session_dir=True
)


def main(argv: list[str] | None = None) -> int:
    return run_service(SERVICE, argv)


if __name__ == "__main__":
    sys.exit(main())
