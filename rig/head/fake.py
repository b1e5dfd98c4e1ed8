"""`InMemoryHead`: a `Head` without a serial port, for tools and tests that need a head but no pty.

It is not a mock: every call is encoded with the real codec and handled by the real firmware state
machine (limits, slew, watchdog), only the bytes skip the serial line. Timing uses the monotonic clock.
"""

from __future__ import annotations

from firmware_protocol.codec import (
    MAX_DURATION_MS, FrameSplitter, GetStatus, Hello, HelloReply, Message, Nack, SetEyes, SetPose,
    SetWatchdog, Status, decode, encode,
)
from firmware_protocol.device import HeadFirmware
from firmware_protocol.emulator import now_ms
from firmware_protocol.joints import NEUTRAL_MILLI, NEUTRAL_RGB, to_milli
from rig.head.interface import FaultTracker, reading_of
from rig.head.link import HeadLinkError, HeadRefused


class InMemoryHead:
    port = "memory"

    def __init__(self, watchdog_s: float = 1.0, neutral_seconds: float = 0.5):
        self.firmware_state = HeadFirmware(now_ms=now_ms())
        self.watchdog_s = watchdog_s
        self.neutral_seconds = neutral_seconds
        self.firmware: str | None = None
        self._open = False
        self._seq = 0
        self._splitter = FrameSplitter()
        self._faults = FaultTracker()

    @property
    def connected(self) -> bool:
        return self._open

    def _request(self, message: Message) -> Message:
        if not self._open and not isinstance(message, Hello):
            raise HeadLinkError("in-memory head is closed")
        seq, self._seq = self._seq, (self._seq + 1) & 0xFF
        out = self.firmware_state.receive(encode(seq, message), now_ms())
        reply = decode(self._splitter.feed(out)[0])
        if isinstance(reply.message, Nack):
            raise HeadRefused(f"in-memory head refused {type(message).__name__}: code {reply.message.code}",
                              reply.message.code)
        return reply.message

    def connect(self) -> str:
        reply = self._request(Hello())
        assert isinstance(reply, HelloReply)
        self._open = True
        self._request(SetWatchdog(round(self.watchdog_s * 1000)))
        self.firmware = f"{reply.firmware} (protocol {reply.major}.{reply.minor})"
        return self.firmware

    def move(self, joints: dict[str, float], duration_s: float) -> None:
        self._request(SetPose(to_milli(joints), min(max(round(duration_s * 1000), 0), MAX_DURATION_MS)))

    def set_eyes(self, rgb: tuple[int, int, int]) -> None:
        self._request(SetEyes(tuple(min(max(int(c), 0), 255) for c in rgb)))

    def read(self) -> HeadReading:
        self.firmware_state.tick(now_ms())
        status = self._request(GetStatus())
        assert isinstance(status, Status)
        return reading_of(status, self._faults)

    def close(self, neutral: bool = True) -> None:
        if neutral and self._open:
            self._request(SetPose(NEUTRAL_MILLI, round(self.neutral_seconds * 1000)))
            self._request(SetEyes(NEUTRAL_RGB))
        self._open = False
