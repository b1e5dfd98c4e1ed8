"""The head's wire protocol, pure: messages <-> bytes, no I/O, no clocks. See SPEC.md.

Frame = COBS( type:u8 | seq:u8 | payload | crc16:u16be ) + 0x00. The CRC (CRC-16/CCITT-FALSE) covers
type, seq and payload. COBS leaves no zero inside a frame, so a receiver that lost sync (garbage, a
dropped byte) is back in step at the next 0x00. Every way a packet can be wrong raises `DecodeError`
carrying the NACK code the device answers with; nothing else escapes `decode`.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from typing import ClassVar

from cobs import cobs

from firmware_protocol.crc import crc16_ccitt_false
from firmware_protocol.joints import JOINTS

PROTOCOL_MAJOR = 2  # 2.0: Status layout changed (counters, boot count, reset reason); see SPEC.md
PROTOCOL_MINOR = 0
DELIMITER = b"\x00"
MAX_FRAME = 64  # decoded bytes, CRC included; a longer packet is refused
MAX_PACKET = MAX_FRAME + MAX_FRAME // 254 + 1  # COBS overhead; delimiters not counted
MAX_DURATION_MS = 10_000
MAX_FIRMWARE_NAME = 32
N_JOINTS = len(JOINTS)


class ErrorCode(enum.IntEnum):
    """Why a frame was refused; sent back in NACK and carried by DecodeError."""

    BAD_FRAME = 1  # COBS invalid, too short or too long
    BAD_CRC = 2
    UNKNOWN_TYPE = 3
    BAD_LENGTH = 4  # payload length wrong for its type
    BAD_VALUE = 5  # a field out of its allowed range (duration, watchdog timeout, text)
    JOINT_LIMIT = 6  # a pose outside the device's joint limits
    NOT_READY = 7  # a command before the version handshake
    VERSION_MISMATCH = 8


class DecodeError(ValueError):
    """A packet that is not a valid frame. `seq` is the (unverified) sequence byte when one was read."""

    def __init__(self, code: ErrorCode, detail: str, seq: int | None = None):
        super().__init__(f"{code.name}: {detail}")
        self.code = code
        self.seq = seq


class EncodeError(ValueError):
    """A message whose fields do not fit the wire format."""


# --- messages ---------------------------------------------------------------------------------------
# Fields are wire integers (thousandths, milliseconds) so that decode(encode(m)) == m exactly.


@dataclass(frozen=True)
class Hello:
    TYPE: ClassVar[int] = 0x01
    major: int = PROTOCOL_MAJOR
    minor: int = PROTOCOL_MINOR


@dataclass(frozen=True)
class SetPose:
    TYPE: ClassVar[int] = 0x02
    positions: tuple[int, ...]  # thousandths, JOINTS order
    duration_ms: int


@dataclass(frozen=True)
class SetEyes:
    TYPE: ClassVar[int] = 0x03
    rgb: tuple[int, int, int]


@dataclass(frozen=True)
class GetStatus:
    TYPE: ClassVar[int] = 0x04


@dataclass(frozen=True)
class SetWatchdog:
    TYPE: ClassVar[int] = 0x05
    timeout_ms: int


@dataclass(frozen=True)
class Ack:
    TYPE: ClassVar[int] = 0x80


@dataclass(frozen=True)
class Nack:
    TYPE: ClassVar[int] = 0x81
    code: int  # an ErrorCode value; kept an int so that unknown future codes still decode


@dataclass(frozen=True)
class HelloReply:
    TYPE: ClassVar[int] = 0x82
    major: int
    minor: int
    joints: int
    firmware: str  # printable ASCII, at most 32 characters


class StatusFlag(enum.IntFlag):
    MOVING = 0x01
    WATCHDOG = 0x02  # the watchdog fired; neutral until the next applied pose
    READY = 0x04  # handshake done
    APPLIED = 0x08  # a SetPose or SetEyes was applied since boot, so `last_seq` means something


class ResetReason(enum.IntEnum):
    """Why the device last booted, as its reset-cause register says."""

    UNKNOWN = 0
    POWER_ON = 1
    BROWN_OUT = 2
    HARDWARE_WATCHDOG = 3  # the microcontroller's own watchdog, not the protocol's
    SOFTWARE = 4
    RESET_PIN = 5


@dataclass(frozen=True)
class Status:
    TYPE: ClassVar[int] = 0x83
    positions: tuple[int, ...]  # measured, thousandths
    rgb: tuple[int, int, int]
    flags: int  # StatusFlag bits
    rx_errors: int  # bad frames since boot, u16 wrapping: the host diffs, so a lost Status loses nothing
    limit_refused: int  # SetPose refused with JOINT_LIMIT since boot, u16 wrapping
    last_seq: int  # seq of the last SetPose or SetEyes applied (meaningful once APPLIED is set)
    boot_count: int  # u16, kept across resets by the device (a change means it rebooted)
    reset_reason: int  # a ResetReason value; kept an int so that unknown future reasons decode
    uptime_ms: int  # u32 wrapping


Message = Hello | SetPose | SetEyes | GetStatus | SetWatchdog | Ack | Nack | HelloReply | Status
HOST_MESSAGES = (Hello, SetPose, SetEyes, GetStatus, SetWatchdog)
DEVICE_MESSAGES = (Ack, Nack, HelloReply, Status)

_POSE = struct.Struct(f">{N_JOINTS}hH")
_STATUS = struct.Struct(f">{N_JOINTS}h3BBHHBHBI")
_U8x2 = struct.Struct(">BB")
_U8x3 = struct.Struct(">3B")
_U16 = struct.Struct(">H")
_U8 = struct.Struct(">B")


def _pack_payload(message: Message) -> bytes:
    try:
        return _pack_fields(message)
    except EncodeError:
        raise
    except (struct.error, ValueError, TypeError) as e:  # out-of-range ints, non-ASCII text
        raise EncodeError(f"{type(message).__name__}: {e}") from e


def _pack_fields(message: Message) -> bytes:
    match message:
        case Hello(major=major, minor=minor):
            return _U8x2.pack(major, minor)
        case SetPose(positions=positions, duration_ms=duration):
            if len(positions) != N_JOINTS:
                raise EncodeError(f"SetPose needs {N_JOINTS} positions, got {len(positions)}")
            return _POSE.pack(*positions, duration)
        case SetEyes(rgb=rgb):
            return _U8x3.pack(*rgb)
        case GetStatus() | Ack():
            return b""
        case SetWatchdog(timeout_ms=timeout):
            return _U16.pack(timeout)
        case Nack(code=code):
            return _U8.pack(code)
        case HelloReply(major=major, minor=minor, joints=joints, firmware=firmware):
            text = firmware.encode("ascii")
            if len(text) > MAX_FIRMWARE_NAME or not firmware.isprintable():
                raise EncodeError(f"firmware name must be printable ASCII, <= {MAX_FIRMWARE_NAME}")
            return bytes((major, minor, joints)) + text
        case Status():
            if len(message.positions) != N_JOINTS:
                raise EncodeError(f"Status needs {N_JOINTS} positions, got {len(message.positions)}")
            return _STATUS.pack(
                *message.positions,
                *message.rgb,
                message.flags,
                message.rx_errors,
                message.limit_refused,
                message.last_seq,
                message.boot_count,
                message.reset_reason,
                message.uptime_ms,
            )
    raise EncodeError(f"not a protocol message: {message!r}")


def encode(seq: int, message: Message) -> bytes:
    """One frame: COBS(body) and its trailing delimiter. Senders also put a DELIMITER before it
    (SPEC.md section 1); that leading byte is theirs to add, not part of the frame."""
    if not 0 <= seq <= 255:
        raise EncodeError(f"seq must be 0..255, got {seq}")
    body = bytes((message.TYPE, seq)) + _pack_payload(message)
    body += crc16_ccitt_false(body).to_bytes(2, "big")
    return cobs.encode(body) + DELIMITER


@dataclass(frozen=True)
class Packet:
    seq: int
    message: Message


def _unpack_payload(kind: int, payload: bytes, seq: int, accept: frozenset[int]) -> Message:
    if kind not in accept:  # before the length check: a device message sent to the device is unknown there
        raise DecodeError(ErrorCode.UNKNOWN_TYPE, f"message type 0x{kind:02x} not accepted here", seq)

    def need(size: int) -> None:
        if len(payload) != size:
            raise DecodeError(
                ErrorCode.BAD_LENGTH, f"type 0x{kind:02x} needs {size} payload bytes, got {len(payload)}", seq
            )

    if kind == Hello.TYPE:
        need(2)
        return Hello(*_U8x2.unpack(payload))
    if kind == SetPose.TYPE:
        need(_POSE.size)
        *positions, duration = _POSE.unpack(payload)
        return SetPose(tuple(positions), duration)
    if kind == SetEyes.TYPE:
        need(3)
        return SetEyes(_U8x3.unpack(payload))
    if kind == GetStatus.TYPE:
        need(0)
        return GetStatus()
    if kind == SetWatchdog.TYPE:
        need(2)
        return SetWatchdog(_U16.unpack(payload)[0])
    if kind == Ack.TYPE:
        need(0)
        return Ack()
    if kind == Nack.TYPE:
        need(1)
        return Nack(payload[0])
    if kind == HelloReply.TYPE:
        if not 3 <= len(payload) <= 3 + MAX_FIRMWARE_NAME:
            raise DecodeError(ErrorCode.BAD_LENGTH, f"HelloReply payload of {len(payload)} bytes", seq)
        text = payload[3:]
        if not all(0x20 <= b < 0x7F for b in text):
            raise DecodeError(ErrorCode.BAD_VALUE, "firmware name is not printable ASCII", seq)
        return HelloReply(payload[0], payload[1], payload[2], text.decode("ascii"))
    if kind == Status.TYPE:
        need(_STATUS.size)
        fields = _STATUS.unpack(payload)
        return Status(tuple(fields[:N_JOINTS]), tuple(fields[N_JOINTS : N_JOINTS + 3]), *fields[N_JOINTS + 3 :])
    raise DecodeError(ErrorCode.UNKNOWN_TYPE, f"unknown message type 0x{kind:02x}", seq)


ALL_TYPES = frozenset(m.TYPE for m in HOST_MESSAGES + DEVICE_MESSAGES)
HOST_TYPES = frozenset(m.TYPE for m in HOST_MESSAGES)  # what a device accepts


def decode(packet: bytes, accept: frozenset[int] = ALL_TYPES) -> Packet:
    """Decode one packet (the bytes between two delimiters, delimiter excluded). Checks run in the
    order of SPEC.md's precedence table: framing, CRC, type (`accept`), length, field values."""
    if not packet:
        raise DecodeError(ErrorCode.BAD_FRAME, "empty packet")
    if len(packet) > MAX_PACKET:
        raise DecodeError(ErrorCode.BAD_FRAME, f"packet of {len(packet)} bytes, at most {MAX_PACKET}")
    try:
        body = cobs.decode(packet)
    except cobs.DecodeError as e:
        raise DecodeError(ErrorCode.BAD_FRAME, f"bad COBS: {e}") from e
    if len(body) < 4:
        raise DecodeError(ErrorCode.BAD_FRAME, f"frame of {len(body)} bytes, at least 4")
    if len(body) > MAX_FRAME:
        raise DecodeError(ErrorCode.BAD_FRAME, f"frame of {len(body)} bytes, at most {MAX_FRAME}")
    seq = body[1]
    expected = crc16_ccitt_false(body[:-2])
    received = int.from_bytes(body[-2:], "big")
    if expected != received:
        raise DecodeError(ErrorCode.BAD_CRC, f"crc 0x{received:04x}, computed 0x{expected:04x}", seq)
    return Packet(seq, _unpack_payload(body[0], body[2:-2], seq, accept))


class FrameSplitter:
    """Splits a byte stream on the delimiter. Memory is bounded: a run of more than MAX_PACKET bytes
    without a delimiter is cut short, so that `decode` refuses it and the stream resynchronises."""

    def __init__(self) -> None:
        self._buffer = bytearray()
        self._overflowed = False

    def feed(self, data: bytes) -> list[bytes]:
        packets: list[bytes] = []
        for chunk_index, chunk in enumerate(data.split(DELIMITER)):
            if chunk_index > 0:  # a delimiter came before this chunk: the buffered packet is complete
                if self._buffer:
                    packets.append(bytes(self._buffer))
                self._buffer.clear()
                self._overflowed = False
            if self._overflowed:
                continue
            self._buffer += chunk
            if len(self._buffer) > MAX_PACKET:
                del self._buffer[MAX_PACKET + 1 :]  # keep one byte too many: decode refuses it
                self._overflowed = True
        return packets

    def reset(self) -> None:
        self._buffer.clear()
        self._overflowed = False
