"""The head's joints, their wire order and limits: shared by the host and the device (emulator).

Positions are normalised: -1 .. +1 spans each joint's safe mechanical range, 0 is the neutral pose.
On the wire a position is an int16 in thousandths (-1000 .. 1000). The limits below are the device's
own: it refuses (NACK `JOINT_LIMIT`) any pose outside them, and the host clamps before sending, so a
limit hit on the device means a host bug, not a normal event.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Joint:
    name: str
    low: int  # thousandths, inclusive
    high: int
    neutral: int
    max_speed: int  # thousandths per second: the servo's slew limit
    meaning: str  # what +1 means


JOINTS: tuple[Joint, ...] = (
    Joint("eyes", -1000, 1000, 0, 4000, "gaze up"),
    Joint("left_ear", -1000, 1000, 0, 3000, "outer edge of the left ear up"),
    Joint("right_ear", -1000, 1000, 0, 3000, "outer edge of the right ear up"),
    Joint("lips", -1000, 1000, 0, 3000, "mouth corners up (smile)"),
    Joint("left_eyelid", -1000, 1000, 0, 5000, "outer corner of the left eyelid up"),
    Joint("right_eyelid", -1000, 1000, 0, 5000, "outer corner of the right eyelid up"),
)
JOINT_NAMES: tuple[str, ...] = tuple(j.name for j in JOINTS)
NEUTRAL_MILLI: tuple[int, ...] = tuple(j.neutral for j in JOINTS)
NEUTRAL_RGB: tuple[int, int, int] = (40, 40, 40)  # dim white: powered, expressing nothing
SCALE = 1000


def clamp_milli(positions: tuple[int, ...] | list[int]) -> tuple[int, ...]:
    """Clamp wire positions into each joint's limits (the host side of limit enforcement)."""
    return tuple(min(max(int(p), j.low), j.high) for p, j in zip(positions, JOINTS, strict=True))


def within_limits(positions: tuple[int, ...]) -> bool:
    return len(positions) == len(JOINTS) and all(j.low <= p <= j.high for p, j in zip(positions, JOINTS))


def to_milli(pose: dict[str, float]) -> tuple[int, ...]:
    """Normalised joint dict -> clamped wire tuple; a missing joint takes its neutral position."""
    raw = [round(pose.get(j.name, j.neutral / SCALE) * SCALE) for j in JOINTS]
    return clamp_milli(raw)


def from_milli(positions: tuple[int, ...] | list[int]) -> dict[str, float]:
    return {j.name: p / SCALE for j, p in zip(JOINTS, positions, strict=True)}
