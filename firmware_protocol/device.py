"""The head's firmware as a pure state machine: bytes and the time in, reply bytes out.

This is what the microcontroller runs (the C port follows it line by line) and what the emulator wraps
in a pseudo-terminal. Time is passed in, so tests drive it without sleeping. Every pose it applies is
appended to `applied`, which is how tests prove that no corrupted command ever moved the head.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_protocol.codec import (
    DELIMITER, MAX_DURATION_MS, PROTOCOL_MAJOR, PROTOCOL_MINOR, Ack, DecodeError, ErrorCode, FrameSplitter,
    GetStatus, Hello, HelloReply, Message, Nack, SetEyes, SetPose, SetWatchdog, Status, StatusFlag,
    decode, encode,
)
from firmware_protocol.joints import JOINTS, NEUTRAL_MILLI, NEUTRAL_RGB, within_limits

FIRMWARE_NAME = "earl-head-emu 1.0.0"
DEFAULT_WATCHDOG_MS = 1000
WATCHDOG_RANGE_MS = (100, 10_000)
WATCHDOG_RETURN_MS = 500  # how long the move back to neutral takes when the host goes quiet


@dataclass(frozen=True)
class AppliedPose:
    time: float
    seq: int | None  # None when the firmware itself moved the head (watchdog)
    positions: tuple[int, ...]
    duration_ms: int
    source: str  # "host" or "watchdog"


@dataclass(frozen=True)
class AppliedEyes:
    time: float
    seq: int | None
    rgb: tuple[int, int, int]
    source: str


class _Servo:
    """A joint moving linearly from `start` to `target`, no faster than its slew limit."""

    def __init__(self, position: int, max_speed: int):
        self.start = self.target = position
        self.t0 = 0.0
        self.speed = float(max_speed)
        self.max_speed = max_speed

    def position(self, now: float) -> int:
        distance = self.target - self.start
        travelled = self.speed * max(0.0, now - self.t0)
        if travelled >= abs(distance):
            return self.target
        return round(self.start + (travelled if distance > 0 else -travelled))

    def move(self, target: int, duration_s: float, now: float) -> None:
        self.start = self.position(now)
        self.target = target
        self.t0 = now
        distance = abs(target - self.start)
        wanted = distance / duration_s if duration_s > 0 else float("inf")
        self.speed = min(wanted, float(self.max_speed)) if distance else float(self.max_speed)


class HeadFirmware:
    def __init__(self, firmware: str = FIRMWARE_NAME, watchdog_ms: int = DEFAULT_WATCHDOG_MS, now: float = 0.0):
        self.firmware = firmware
        self.watchdog_ms = watchdog_ms
        self.boot_time = now
        self.servos = [_Servo(n, j.max_speed) for n, j in zip(NEUTRAL_MILLI, JOINTS)]
        self.rgb: tuple[int, int, int] = NEUTRAL_RGB
        self.ready = False
        self.watchdog_tripped = False
        self.last_rx = now
        self.last_seq = 0
        self._last_command: tuple[int, Message] | None = None  # (seq, message) for duplicate detection
        self._last_reply = b""
        self.rx_errors = 0
        self._flags_since_status = StatusFlag(0)
        self._splitter = FrameSplitter()
        self.applied: list[AppliedPose] = []
        self.eyes: list[AppliedEyes] = []

    # --- input --------------------------------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> bytes:
        """Feed bytes from the host; returns the bytes to send back (possibly empty)."""
        self.tick(now)
        out = bytearray()
        for packet in self._splitter.feed(data):
            out += self._handle_packet(packet, now)
        return bytes(out)

    def _handle_packet(self, packet: bytes, now: float) -> bytes:
        try:
            frame = decode(packet)
        except DecodeError as e:
            self.rx_errors = (self.rx_errors + 1) & 0xFFFF
            self._flags_since_status |= StatusFlag.RX_ERRORS
            return DELIMITER + encode(e.seq or 0, Nack(int(e.code)))
        self.last_rx = now  # only a valid frame feeds the watchdog
        if self._last_command == (frame.seq, frame.message) and not isinstance(frame.message, (Hello, GetStatus)):
            return self._last_reply  # a retry whose ACK was lost: answer again, do not apply twice
        reply = self._handle(frame.seq, frame.message, now)
        wire = DELIMITER + encode(frame.seq, reply)  # leading 0x00: see SPEC section 1
        self._last_command = (frame.seq, frame.message)
        self._last_reply = wire
        return wire

    def _handle(self, seq: int, message: Message, now: float) -> Message:
        if isinstance(message, Hello):
            if message.major != PROTOCOL_MAJOR:
                return Nack(ErrorCode.VERSION_MISMATCH)
            self.ready = True
            return HelloReply(PROTOCOL_MAJOR, PROTOCOL_MINOR, len(JOINTS), self.firmware)
        if not self.ready:
            return Nack(ErrorCode.NOT_READY)
        if isinstance(message, GetStatus):
            return self.status(now)
        if isinstance(message, SetPose):
            if message.duration_ms > MAX_DURATION_MS:
                return Nack(ErrorCode.BAD_VALUE)
            if not within_limits(message.positions):
                self._flags_since_status |= StatusFlag.LIMIT_REFUSED
                return Nack(ErrorCode.JOINT_LIMIT)
            self._move(message.positions, message.duration_ms, now)
            self.watchdog_tripped = False
            self.last_seq = seq
            self.applied.append(AppliedPose(now, seq, message.positions, message.duration_ms, "host"))
            return Ack()
        if isinstance(message, SetEyes):
            self.rgb = message.rgb
            self.last_seq = seq
            self.eyes.append(AppliedEyes(now, seq, message.rgb, "host"))
            return Ack()
        if isinstance(message, SetWatchdog):
            low, high = WATCHDOG_RANGE_MS
            if not low <= message.timeout_ms <= high:
                return Nack(ErrorCode.BAD_VALUE)
            self.watchdog_ms = message.timeout_ms
            return Ack()
        return Nack(ErrorCode.UNKNOWN_TYPE)  # a device message sent to the device

    # --- time ---------------------------------------------------------------------------------------

    def tick(self, now: float) -> None:
        """Run the watchdog: a host silent for `watchdog_ms` gets the head back to neutral."""
        if self.ready and not self.watchdog_tripped and (now - self.last_rx) * 1000 > self.watchdog_ms:
            self.watchdog_tripped = True
            self._move(NEUTRAL_MILLI, WATCHDOG_RETURN_MS, now)
            self.rgb = NEUTRAL_RGB
            self.applied.append(AppliedPose(now, None, NEUTRAL_MILLI, WATCHDOG_RETURN_MS, "watchdog"))
            self.eyes.append(AppliedEyes(now, None, NEUTRAL_RGB, "watchdog"))

    def _move(self, positions: tuple[int, ...], duration_ms: int, now: float) -> None:
        for servo, target in zip(self.servos, positions):
            servo.move(target, duration_ms / 1000, now)

    def positions(self, now: float) -> tuple[int, ...]:
        return tuple(s.position(now) for s in self.servos)

    def status(self, now: float) -> Status:
        current = self.positions(now)
        flags = self._flags_since_status | StatusFlag.READY * self.ready
        if any(p != s.target for p, s in zip(current, self.servos)):
            flags |= StatusFlag.MOVING
        if self.watchdog_tripped:
            flags |= StatusFlag.WATCHDOG
        self._flags_since_status = StatusFlag(0)
        uptime = int((now - self.boot_time) * 1000) & 0xFFFFFFFF
        return Status(current, self.rgb, int(flags), self.rx_errors, self.last_seq, uptime)
