"""`earlhead://NAME`: an `EmulatedHead` in this process as a pyserial port, like pyserial's `loop://`.

`serve(head)` names the head and returns its URL; `serial.serial_for_url(url)` (what `HeadLink` opens)
then talks to it byte for byte: a write runs the firmware model at once and queues its reply for `read`.
Drops and corruption are injected as on the pty emulator; delays are not (no thread holds replies back).
Only `rig.head.link` registers this package, so `head.port = "earlhead://..."` works wherever it is used.
"""

from __future__ import annotations

import itertools
import threading

from serial.serialutil import PortNotOpenError, SerialBase, SerialException, Timeout

from firmware_protocol.emulator import EmulatedHead, now_ms

SCHEME = "earlhead://"
_heads: dict[str, EmulatedHead] = {}  # served for the life of the process (a test's worth of heads)
_names = itertools.count(1)


def serve(head: EmulatedHead) -> str:
    """The URL at which `head` answers from now on."""
    if head.faults.delay_ms:
        raise ValueError("earlhead:// injects drops and corruption, not delays (the pty Emulator does)")
    name = f"head{next(_names)}"
    _heads[name] = head
    return SCHEME + name


class Serial(SerialBase):
    is_open: bool  # SerialBase's, set in its __init__ (untyped there)

    def open(self) -> None:
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        if self.is_open:
            raise SerialException("Port is already open.")
        head = _heads.get(self._port[len(SCHEME) :]) if self._port.startswith(SCHEME) else None
        if head is None:
            raise SerialException(f"no emulated head at {self._port!r} (protocol_earlhead.serve makes one)")
        self._head = head
        self._incoming = bytearray()
        self._readable = threading.Condition()
        self._cancelled = False
        self.is_open = True

    def close(self) -> None:
        if self.is_open:
            with self._readable:
                self.is_open = False
                self._readable.notify_all()

    def _reconfigure_port(self) -> None:
        """Baud rate and framing mean nothing in memory."""

    _update_rts_state = _update_dtr_state = _update_break_state = _reconfigure_port

    @property
    def in_waiting(self) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        return len(self._incoming)

    def read(self, size: int = 1) -> bytes:
        if not self.is_open:
            raise PortNotOpenError()
        timeout = Timeout(self._timeout)
        with self._readable:
            while not self._incoming and self.is_open and not self._cancelled and not timeout.expired():
                self._readable.wait(timeout.time_left())
            self._cancelled = False
            data = bytes(self._incoming[:size])
            del self._incoming[:size]
        return data

    def cancel_read(self) -> None:
        with self._readable:
            self._cancelled = True
            self._readable.notify_all()

    def cancel_write(self) -> None:
        """Writes never block."""

    def write(self, data: bytes) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        reply = self._head.outbound.apply(self._head.receive(bytes(data), now_ms()))
        with self._readable:
            self._incoming += reply
            self._readable.notify_all()
        return len(data)

    def reset_input_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
        with self._readable:
            self._incoming.clear()

    def reset_output_buffer(self) -> None:
        """Nothing waits to go out: a write is delivered when it returns."""
