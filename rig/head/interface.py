"""The head behind a small interface: `Head` (what the head process needs) and `SerialHead`, the real
implementation over the firmware protocol (a physical head on /dev/ttyACM0, or the emulator's pty).

Positions cross this interface normalised ([-1, 1] per joint, JOINT_NAMES); the wire's thousandths,
sequence numbers and retries stay inside `HeadLink`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from firmware_protocol.codec import MAX_DURATION_MS, GetStatus, SetEyes, SetPose, SetWatchdog, Status, StatusFlag
from firmware_protocol.joints import NEUTRAL_MILLI, NEUTRAL_RGB, from_milli, to_milli
from rig.config import DEFAULTS
from rig.head.link import HeadLink, HeadLinkError

log = logging.getLogger("earl.head")


@dataclass(frozen=True)
class HeadReading:
    """What the head reports about itself."""

    joints: dict[str, float]  # measured, normalised
    rgb: tuple[int, int, int]
    moving: bool
    faults: list[str] = field(default_factory=list)  # e.g. "watchdog_neutral", "rx_errors"
    rx_errors: int = 0


@runtime_checkable
class Head(Protocol):
    firmware: str | None

    @property
    def connected(self) -> bool: ...

    def connect(self) -> str:
        """Open and handshake; returns the firmware version. Raises HeadLinkError."""

    def move(self, joints: dict[str, float], duration_s: float) -> None:
        """Move every joint (missing ones to neutral) over `duration_s`; values are clamped to limits."""

    def set_eyes(self, rgb: tuple[int, int, int]) -> None: ...

    def read(self) -> HeadReading: ...

    def close(self, neutral: bool = True) -> None:
        """Send the head to neutral (best effort) and release the port."""


class FaultTracker:
    """Status carries counters since boot (SPEC.md section 2), so a lost Status loses nothing: a counter
    that grew since the last Status seen (or since boot, for a boot's first Status) is a fault."""

    def __init__(self) -> None:
        self._seen: tuple[int, int, int] | None = None  # boot_count, rx_errors, limit_refused

    def faults(self, status: Status) -> list[str]:
        faults = []
        if status.flags & StatusFlag.WATCHDOG:
            faults.append("watchdog_neutral")
        if self._seen is not None and self._seen[0] != status.boot_count:
            faults.append("rebooted")
        same_boot = self._seen is not None and self._seen[0] == status.boot_count
        rx_before, limits_before = self._seen[1:] if same_boot else (0, 0)
        if (status.limit_refused - limits_before) & 0xFFFF:
            faults.append("limit_refused")
        if (status.rx_errors - rx_before) & 0xFFFF:
            faults.append("rx_errors")
        self._seen = (status.boot_count, status.rx_errors, status.limit_refused)
        return faults


def reading_of(status: Status, tracker: FaultTracker) -> HeadReading:
    return HeadReading(
        from_milli(status.positions),
        status.rgb,
        bool(status.flags & StatusFlag.MOVING),
        tracker.faults(status),
        status.rx_errors,
    )


class SerialHead:
    """`Head` over a serial port speaking the firmware protocol."""

    def __init__(
        self,
        port: str,
        baudrate: int = DEFAULTS.head.baudrate,
        *,
        reply_timeout: float = DEFAULTS.head.reply_timeout_seconds,
        tries: int = DEFAULTS.head.tries,
        watchdog_s: float = DEFAULTS.head.watchdog_seconds,
        neutral_seconds: float = 0.5,
    ):
        self.link = HeadLink(port, baudrate, reply_timeout=reply_timeout, tries=tries)
        self.watchdog_s = watchdog_s
        self.neutral_seconds = neutral_seconds
        self.firmware: str | None = None
        self._faults = FaultTracker()

    @property
    def port(self) -> str:
        return self.link.port

    @property
    def connected(self) -> bool:
        return self.link.is_open

    def connect(self) -> str:
        reply = self.link.open()
        try:
            self.link.request(SetWatchdog(round(self.watchdog_s * 1000)))
        except HeadLinkError:
            self.link.close()
            raise
        self.firmware = f"{reply.firmware} (protocol {reply.major}.{reply.minor})"
        return self.firmware

    def move(self, joints: dict[str, float], duration_s: float) -> None:
        duration_ms = min(max(round(duration_s * 1000), 0), MAX_DURATION_MS)
        self.link.request(SetPose(to_milli(joints), duration_ms))

    def set_eyes(self, rgb: tuple[int, int, int]) -> None:
        self.link.request(SetEyes(tuple(min(max(int(c), 0), 255) for c in rgb)))

    def read(self) -> HeadReading:
        status = self.link.request(GetStatus())
        if not isinstance(status, Status):
            raise HeadLinkError(f"{self.port}: expected a status reply, got {status!r}")
        return reading_of(status, self._faults)

    def close(self, neutral: bool = True) -> None:
        if neutral and self.link.is_open:
            try:
                self.link.request(SetPose(NEUTRAL_MILLI, round(self.neutral_seconds * 1000)))
                self.link.request(SetEyes(NEUTRAL_RGB))
            except HeadLinkError as e:  # the watchdog will bring it to neutral anyway
                log.warning("could not send the head to neutral on close: %s", e)
        self.link.close()

    def __enter__(self) -> SerialHead:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
