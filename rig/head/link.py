"""The host end of the head's serial link: pyserial's reader thread, stop-and-wait requests, typed errors.

A request is written, then its reply awaited for `reply_timeout` seconds; a lost or corrupted frame
(either way) is retried with the same sequence number, so the firmware can tell a retry from a new
command and never applies one twice. A device that rebooted (NOT_READY) gets a new handshake, its
watchdog period back, and the request again under a new seq. These are SPEC.md's host rules (section 8).
A port that vanishes (USB unplugged, emulator stopped) turns into `HeadLinkError`; the owner closes and
reopens the link when it wants to try again.

`port` is anything `serial.serial_for_url` opens: a device path, or `earlhead://NAME` for the firmware
model in this process (firmware_protocol/urlhandler/protocol_earlhead.py), which tests use instead of a pty.
"""

from __future__ import annotations

import logging
import queue
import threading
from dataclasses import dataclass

import serial
from serial.threaded import Packetizer, ReaderThread

from firmware_protocol.codec import (
    DELIMITER,
    PROTOCOL_MAJOR,
    Ack,
    DecodeError,
    ErrorCode,
    FrameSplitter,
    Hello,
    HelloReply,
    Message,
    Nack,
    Packet,
    SetWatchdog,
    decode,
    encode,
)

from rig.config import DEFAULTS

_HEAD = DEFAULTS.head  # the [head] section's defaults, defined once in rig/config.py

log = logging.getLogger("earl.head.link")

URL_HANDLERS = "firmware_protocol.urlhandler"  # earlhead://
if URL_HANDLERS not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append(URL_HANDLERS)

# NACKs that mean "the frame did not arrive intact": the sequence byte itself may be garbled, so any of
# them, whatever seq it carries, makes the outstanding request go out again at once.
RESEND_NOW = frozenset({ErrorCode.BAD_FRAME, ErrorCode.BAD_CRC})


class HeadLinkError(RuntimeError):
    """The head cannot be reached: port missing, vanished, or no valid reply after every retry."""


class HeadTimeout(HeadLinkError):
    """The port is there but no valid reply came after every try (noise, a busy or unpowered head)."""


class HeadRefused(HeadLinkError):
    """The firmware answered with a NACK that a retry will not fix (limits, bad value, version)."""

    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


@dataclass
class LinkStats:
    requests: int = 0
    retries: int = 0  # frames sent again after a timeout or a transmission NACK
    failed: int = 0  # requests that got no valid reply after every try
    refused: int = 0
    bad_frames: int = 0  # corrupted frames received from the device
    stale_replies: int = 0  # replies to an earlier try or request, dropped
    rehandshakes: int = 0  # NOT_READY answered with a new handshake (the device rebooted)


def _code_name(code: int) -> str:
    try:
        return ErrorCode(code).name
    except ValueError:  # a newer firmware's code
        return f"error code {code}"


_LOST = object()  # put on the reply queue when the reader thread ends (the port died, or close())


class ReplyPacketizer(Packetizer):
    """Device frames, decoded, onto the link's reply queue. Packetizer's own buffer would grow without
    bound on a stream with no delimiter; FrameSplitter cuts such a run at MAX_PACKET and resyncs."""

    transport: ReaderThread | None  # pyserial's, set by the reader thread (untyped there)

    def __init__(self, link: HeadLink, replies: queue.Queue):
        super().__init__()
        self._link = link
        self._replies = replies
        self._splitter = FrameSplitter()

    def data_received(self, data: bytes) -> None:
        for packet in self._splitter.feed(data):
            self.handle_packet(packet)

    def handle_packet(self, packet: bytes) -> None:
        try:
            self._replies.put(decode(packet))
        except DecodeError as e:
            self._replies.put(e)

    def connection_lost(self, exc: BaseException | None) -> None:
        # Not Protocol.connection_lost, which re-raises `exc` in the reader thread.
        port = self.transport.serial if self.transport is not None else None
        self.transport = None
        # a read failed on the link's current port: the device went away (a close of ours ends with None)
        if exc is not None and port is not None and self._link._serial is port:
            self._link._lost = exc
            log.warning("head on %s vanished: %s", self._link.port, exc)
        self._replies.put(_LOST)


class PortReader(ReaderThread):
    """pyserial's reader thread, ending through `connection_lost` on any read error.

    On a vanished pty or USB adapter the posix `in_waiting` raises OSError, not the SerialException that
    `ReaderThread.run` catches: the thread would die with a traceback and the link would learn of the
    loss only at the next request's timeout."""

    protocol: ReplyPacketizer | None  # pyserial's, set in run() (untyped there)

    def run(self) -> None:
        try:
            super().run()
        except OSError as e:
            self.alive = False
            if self.protocol is not None:
                self.protocol.connection_lost(e)
                self.protocol = None


class HeadLink:
    def __init__(
        self,
        port: str,
        baudrate: int = _HEAD.baudrate,
        reply_timeout: float = _HEAD.reply_timeout_seconds,
        tries: int = _HEAD.tries,
    ):
        self.port = port
        self.baudrate = baudrate
        self.reply_timeout = reply_timeout
        self.tries = tries
        self.stats = LinkStats()
        self.firmware: HelloReply | None = None
        self._serial: serial.SerialBase | None = None
        self._reader: PortReader | None = None
        self._replies: queue.Queue = queue.Queue()
        self._lost: BaseException | None = None
        self._request_lock = threading.Lock()
        self._seq = 0
        self._watchdog: SetWatchdog | None = None  # the session's period, restored after a device reboot

    @property
    def is_open(self) -> bool:
        return self._serial is not None and self._lost is None

    # --- lifecycle ----------------------------------------------------------------------------------

    def open(self) -> HelloReply:
        """Open the port, start the reader and do the version handshake."""
        self.close()
        try:
            # no read timeout: the reader thread blocks in read() until stop() cancels it
            self._serial = serial.serial_for_url(self.port, self.baudrate, timeout=None, write_timeout=1.0)
        except (serial.SerialException, OSError) as e:
            self._serial = None
            raise HeadLinkError(
                f"cannot open {self.port}: {e}; is the head plugged in (or the emulator running)?"
            ) from e
        self._lost = None
        self._watchdog = None
        self._replies = queue.Queue()
        try:
            self._serial.reset_input_buffer()  # replies left over from a previous host are not ours
        except (serial.SerialException, OSError) as e:
            self.close()
            raise HeadLinkError(f"cannot use {self.port}: {e}") from e
        replies = self._replies
        self._reader = PortReader(self._serial, lambda: ReplyPacketizer(self, replies))
        self._reader.name = f"head-reader {self.port}"
        self._reader.start()
        try:
            self.firmware = self.handshake()  # its leading 0x00 ends any half frame the device holds
        except HeadLinkError:
            self.close()
            raise
        return self.firmware

    def handshake(self) -> HelloReply:
        with self._request_lock:
            self._check_open()
            return self._handshake_locked()

    def _handshake_locked(self) -> HelloReply:
        reply = self._exchange(Hello())
        if isinstance(reply, Nack):
            self._refused(Hello(), reply)
        if not isinstance(reply, HelloReply):
            raise HeadLinkError(f"{self.port}: expected a hello reply, got {reply!r}")
        if reply.major != PROTOCOL_MAJOR:
            raise HeadRefused(
                f"{self.port}: firmware speaks protocol {reply.major}.{reply.minor}, "
                f"this host speaks {PROTOCOL_MAJOR}.x",
                ErrorCode.VERSION_MISMATCH,
            )
        self.firmware = reply
        if self._watchdog is not None:  # a Hello restores the boot period: give the device ours again
            restored = self._exchange(self._watchdog)
            if isinstance(restored, Nack):
                self._refused(self._watchdog, restored)
        return reply

    def close(self) -> None:
        port, self._serial = self._serial, None
        reader, self._reader = self._reader, None
        try:
            if reader is not None:
                reader.close()  # cancels its read, joins it, closes the port
            elif port is not None:
                port.close()
        except (serial.SerialException, OSError):
            pass

    def __enter__(self) -> HeadLink:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- requests -----------------------------------------------------------------------------------

    def request(self, message: Message) -> Message:
        """Send `message`, return the device's reply (never a Nack: those raise)."""
        if isinstance(message, Hello):
            return self.handshake()
        with self._request_lock:
            self._check_open()
            reply = self._exchange(message)
            if isinstance(reply, Nack) and reply.code == ErrorCode.NOT_READY:
                # The device rebooted under us (brown-out, reset): handshake, then the request again as
                # a new one (new seq, all its tries). Once: a device that refuses again is refused.
                log.warning("head on %s lost its handshake; redoing it", self.port)
                self.stats.rehandshakes += 1
                self._handshake_locked()
                reply = self._exchange(message)
            if isinstance(reply, Nack):
                self._refused(message, reply)
            if isinstance(message, SetWatchdog) and isinstance(reply, Ack):
                self._watchdog = message
            return reply

    def _refused(self, message: Message, reply: Nack) -> None:
        self.stats.refused += 1
        raise HeadRefused(f"head on {self.port} refused {type(message).__name__}: {_code_name(reply.code)}", reply.code)

    def _exchange(self, message: Message) -> Message:
        """One request, stop-and-wait: its reply (a Nack included), or HeadTimeout after every try.
        A timeout or a BAD_FRAME/BAD_CRC Nack uses one try; the retry repeats the seq and the bytes."""
        self.stats.requests += 1
        seq = self._seq
        self._seq = (self._seq + 1) & 0xFF
        # A leading delimiter too: if the previous frame's trailing 0x00 was corrupted, the device
        # would otherwise glue this frame onto that one and lose both (costing two tries, not one).
        frame = DELIMITER + encode(seq, message)
        for attempt in range(self.tries):
            if attempt:
                self.stats.retries += 1
            self._write(frame)
            reply = self._await_reply(seq)
            if reply is not None:
                return reply
        self.stats.failed += 1
        raise HeadTimeout(f"no reply on {self.port} after {self.tries} tries; is the head powered?")

    def _await_reply(self, seq: int) -> Message | None:
        """The reply to `seq`, or None when the try is over (timeout or transmission NACK)."""
        timeout = self.reply_timeout
        while True:
            try:
                item = self._replies.get(timeout=timeout)
            except queue.Empty:
                return None
            if item is _LOST:
                self._check_open()
                continue
            if isinstance(item, DecodeError):
                self.stats.bad_frames += 1
                continue  # wait on: the good copy may still come, else the timeout retries
            packet: Packet = item
            if isinstance(packet.message, Nack) and packet.message.code in RESEND_NOW:
                return None
            if packet.seq != seq:
                self.stats.stale_replies += 1
                continue
            return packet.message

    def _check_open(self) -> None:
        if self._serial is None:
            raise HeadLinkError(f"head link on {self.port} is closed")
        if self._lost is not None:
            raise HeadLinkError(f"lost the head on {self.port}: {self._lost}") from self._lost

    def _write(self, data: bytes) -> None:
        self._check_open()
        try:
            self._serial.write(data)
        except (serial.SerialException, OSError) as e:
            self._lost = e
            raise HeadLinkError(f"lost the head on {self.port}: write failed: {e}") from e
