"""The head's firmware as a pure state machine: bytes and the time (integer ms) in, reply bytes out.

This is SPEC.md sections 3-7 as code: the C reference (`firmware_protocol/c/head.c`) implements the
same rules and both pass `firmware_protocol/vectors/device.json`. Time is passed in, so tests drive it
without sleeping. Every pose it applies is appended to `applied`, which is how tests prove that no
corrupted command ever moved the head.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_protocol.codec import (
    DELIMITER,
    HOST_TYPES,
    MAX_DURATION_MS,
    PROTOCOL_MAJOR,
    PROTOCOL_MINOR,
    Ack,
    DecodeError,
    ErrorCode,
    FrameSplitter,
    GetStatus,
    Hello,
    HelloReply,
    Message,
    Nack,
    ResetReason,
    SetEyes,
    SetPose,
    SetWatchdog,
    Status,
    StatusFlag,
    decode,
    encode,
)
from firmware_protocol.joints import JOINTS, NEUTRAL_MILLI, NEUTRAL_RGB, within_limits

FIRMWARE_NAME = "earl-head-emu 2.0.0"
DEFAULT_WATCHDOG_MS = 1000
WATCHDOG_RANGE_MS = (100, 10_000)
WATCHDOG_RETURN_MS = 500  # how long the move back to neutral takes when the host goes quiet
NACK_BURST = 4  # bad-frame Nacks the device may send back to back ...
NACK_REFILL_MS = 10  # ... and one more per this many ms after that (SPEC.md section 4)


@dataclass(frozen=True)
class AppliedPose:
    time_ms: int
    seq: int | None  # None when the firmware itself moved the head (watchdog)
    positions: tuple[int, ...]
    duration_ms: int
    source: str  # "host" or "watchdog"


@dataclass(frozen=True)
class AppliedEyes:
    time_ms: int
    seq: int | None
    rgb: tuple[int, int, int]
    source: str


def _div_toward_zero(a: int, b: int) -> int:
    """C's integer division, so that Python and C positions agree to the unit."""
    q = abs(a) // abs(b)
    return q if (a >= 0) == (b > 0) else -q


class Motion:
    """All joints move linearly from `start` to `target` and arrive together after `move_ms`, which is
    the requested duration or longer where a joint's speed limit needs more (SPEC.md section 2)."""

    def __init__(self) -> None:
        self.start = self.target = NEUTRAL_MILLI
        self.t0_ms = 0
        self.move_ms = 0

    def positions(self, now_ms: int) -> tuple[int, ...]:
        elapsed = now_ms - self.t0_ms
        if elapsed >= self.move_ms:
            return self.target
        return tuple(s + _div_toward_zero((t - s) * elapsed, self.move_ms) for s, t in zip(self.start, self.target))

    def move(self, target: tuple[int, ...], duration_ms: int, now_ms: int) -> None:
        start = self.positions(now_ms)
        slowest = max(-(-abs(t - s) * 1000 // j.max_speed) for s, t, j in zip(start, target, JOINTS))
        self.start, self.target, self.t0_ms, self.move_ms = start, tuple(target), now_ms, max(duration_ms, slowest)

    def moving(self, now_ms: int) -> bool:
        return self.positions(now_ms) != self.target


class HeadFirmware:
    def __init__(
        self,
        firmware: str = FIRMWARE_NAME,
        watchdog_ms: int = DEFAULT_WATCHDOG_MS,
        now_ms: int = 0,
        boot_count: int = 1,
        reset_reason: int = ResetReason.POWER_ON,
    ):
        self.firmware = firmware
        self.boot_watchdog_ms = watchdog_ms  # an accepted Hello restores it
        self.watchdog_ms = watchdog_ms
        self.boot_ms = now_ms
        self.boot_count = boot_count & 0xFFFF
        self.reset_reason = reset_reason
        self.motion = Motion()
        self.rgb: tuple[int, int, int] = NEUTRAL_RGB
        self.ready = False
        self.watchdog_tripped = False
        self.watchdog_armed = False  # armed by every fed frame, disarmed when it fires
        self.last_feed_ms = now_ms
        self.last_seq = 0
        self.applied_any = False
        self.rx_errors = 0
        self.limit_refused = 0
        self._remembered: tuple[int, Message, Message] | None = None  # (seq, command, reply) for duplicates
        self._nack_tokens = NACK_BURST
        self._nack_refill_ms = now_ms
        self._splitter = FrameSplitter()
        self.applied: list[AppliedPose] = []
        self.eyes: list[AppliedEyes] = []

    # --- input --------------------------------------------------------------------------------------

    def receive(self, data: bytes, now_ms: int) -> bytes:
        """Feed bytes that arrived at `now_ms`; returns the bytes to send back (possibly empty)."""
        self.tick(now_ms)
        out = bytearray()
        for packet in self._splitter.feed(data):
            reply = self._handle_packet(packet, now_ms)
            if reply is not None:
                out += DELIMITER + encode(*reply)  # leading 0x00: see SPEC section 1
        return bytes(out)

    def _handle_packet(self, packet: bytes, now_ms: int) -> tuple[int, Message] | None:
        try:
            frame = decode(packet, accept=HOST_TYPES)
        except DecodeError as e:  # a bad frame: counted, never fed to the watchdog, Nacked if the budget allows
            self.rx_errors = (self.rx_errors + 1) & 0xFFFF
            if not self._take_nack_token(now_ms):
                return None
            return (0 if e.seq is None else e.seq), Nack(int(e.code))  # BAD_FRAME has no seq: 0
        reply = self._handle(frame.seq, frame.message, now_ms)
        if not isinstance(reply, Nack):  # only a frame the device accepted feeds the watchdog
            self.last_feed_ms = now_ms
            self.watchdog_armed = True
        return frame.seq, reply

    def _take_nack_token(self, now_ms: int) -> bool:
        refills = (now_ms - self._nack_refill_ms) // NACK_REFILL_MS
        if refills > 0:
            self._nack_tokens = min(NACK_BURST, self._nack_tokens + refills)
            self._nack_refill_ms += refills * NACK_REFILL_MS
        if self._nack_tokens == 0:
            return False
        self._nack_tokens -= 1
        return True

    def _handle(self, seq: int, message: Message, now_ms: int) -> Message:
        if isinstance(message, Hello):
            self._remembered = None  # a new session: a restarted host's seq 0 is never taken for a retry
            if message.major != PROTOCOL_MAJOR:
                self.ready = False
                return Nack(ErrorCode.VERSION_MISMATCH)
            self.ready = True
            self.watchdog_ms = self.boot_watchdog_ms
            return HelloReply(PROTOCOL_MAJOR, PROTOCOL_MINOR, len(JOINTS), self.firmware)
        if not self.ready:
            return Nack(ErrorCode.NOT_READY)
        if isinstance(message, GetStatus):
            return self.status(now_ms)
        if self._remembered is not None and self._remembered[:2] == (seq, message):
            return self._remembered[2]  # a retry whose reply was lost: answer again, do not apply twice
        reply = self._command(seq, message, now_ms)
        self._remembered = (seq, message, reply)
        return reply

    def _command(self, seq: int, message: Message, now_ms: int) -> Message:
        if isinstance(message, SetPose):
            if message.duration_ms > MAX_DURATION_MS:
                return Nack(ErrorCode.BAD_VALUE)
            if not within_limits(message.positions):
                self.limit_refused = (self.limit_refused + 1) & 0xFFFF
                return Nack(ErrorCode.JOINT_LIMIT)
            self.motion.move(message.positions, message.duration_ms, now_ms)
            self.watchdog_tripped = False
            self._applied(seq)
            self.applied.append(AppliedPose(now_ms, seq, message.positions, message.duration_ms, "host"))
            return Ack()
        if isinstance(message, SetEyes):
            self.rgb = message.rgb
            self._applied(seq)
            self.eyes.append(AppliedEyes(now_ms, seq, message.rgb, "host"))
            return Ack()
        assert isinstance(message, SetWatchdog)  # decode(accept=HOST_TYPES) let nothing else through
        low, high = WATCHDOG_RANGE_MS
        if not low <= message.timeout_ms <= high:
            return Nack(ErrorCode.BAD_VALUE)
        self.watchdog_ms = message.timeout_ms
        return Ack()

    def _applied(self, seq: int) -> None:
        self.last_seq = seq
        self.applied_any = True

    # --- time ---------------------------------------------------------------------------------------

    def tick(self, now_ms: int) -> None:
        """Run the watchdog: a host silent for more than `watchdog_ms` gets the head back to neutral."""
        if self.watchdog_armed and now_ms - self.last_feed_ms > self.watchdog_ms:
            self.watchdog_armed = False  # once per silence
            self.watchdog_tripped = True
            self._remembered = None  # a resent pose after this must move the head again
            self.motion.move(NEUTRAL_MILLI, WATCHDOG_RETURN_MS, now_ms)
            self.rgb = NEUTRAL_RGB
            self.applied.append(AppliedPose(now_ms, None, NEUTRAL_MILLI, WATCHDOG_RETURN_MS, "watchdog"))
            self.eyes.append(AppliedEyes(now_ms, None, NEUTRAL_RGB, "watchdog"))

    def positions(self, now_ms: int) -> tuple[int, ...]:
        return self.motion.positions(now_ms)

    def snapshot(self, now_ms: int) -> dict:
        """The state the vectors check (the C core prints the same fields)."""
        return {
            "ready": self.ready,
            "watchdog_tripped": self.watchdog_tripped,
            "watchdog_armed": self.watchdog_armed,
            "watchdog_ms": self.watchdog_ms,
            "rx_errors": self.rx_errors,
            "limit_refused": self.limit_refused,
            "last_seq": self.last_seq,
            "applied_any": self.applied_any,
            "rgb": list(self.rgb),
            "positions": list(self.positions(now_ms)),
        }

    def status(self, now_ms: int) -> Status:
        flags = (
            StatusFlag.MOVING * self.motion.moving(now_ms)
            | StatusFlag.WATCHDOG * self.watchdog_tripped
            | StatusFlag.READY * self.ready
            | StatusFlag.APPLIED * self.applied_any
        )
        uptime = (now_ms - self.boot_ms) & 0xFFFFFFFF
        return Status(
            self.positions(now_ms),
            self.rgb,
            int(flags),
            self.rx_errors,
            self.limit_refused,
            self.last_seq,
            self.boot_count,
            int(self.reset_reason),
            uptime,
        )
