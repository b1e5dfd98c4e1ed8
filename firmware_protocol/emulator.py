"""The head's firmware on a pseudo-terminal, for a rig without the head and for tests.

`earl-head-emulator --rig-id rig0` opens a pty, prints its path, links `/tmp/earl-rig0-head` to it and
behaves like the microcontroller (HeadFirmware: slew rates, limits, watchdog). Fault injection drops,
corrupts or delays bytes in both directions, so tests see what a noisy cable does. SIGTERM/SIGINT stop
it and remove the link.
"""

from __future__ import annotations

import argparse
import logging
import os
import random
import select
import signal
import sys
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from firmware_protocol.device import (
    DEFAULT_WATCHDOG_MS, FIRMWARE_NAME, WATCHDOG_RANGE_MS, AppliedEyes, AppliedPose, HeadFirmware,
)

log = logging.getLogger("earl.head.emulator")

TICK_SECONDS = 0.005  # how often the firmware loop runs when no byte arrives


def default_link(rig_id: str) -> Path:
    return Path(f"/tmp/earl-{rig_id}-head")


@dataclass(frozen=True)
class Faults:
    """Per-byte fault rates, applied to both directions; `delay_ms` is the most a reply is held back."""

    drop: float = 0.0
    corrupt: float = 0.0
    delay_ms: float = 0.0
    seed: int | None = None

    def __post_init__(self) -> None:
        for name in ("drop", "corrupt"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"fault rate {name} must be in [0, 1], got {value}")
        if self.delay_ms < 0:
            raise ValueError(f"delay_ms must be >= 0, got {self.delay_ms}")


class FaultInjector:
    def __init__(self, faults: Faults):
        self.faults = faults
        self.rng = random.Random(faults.seed)
        self.dropped = 0
        self.corrupted = 0

    def apply(self, data: bytes) -> bytes:
        if not (self.faults.drop or self.faults.corrupt):
            return data
        out = bytearray()
        for byte in data:
            if self.rng.random() < self.faults.drop:
                self.dropped += 1
                continue
            if self.rng.random() < self.faults.corrupt:
                self.corrupted += 1
                byte ^= self.rng.randrange(1, 256)
            out.append(byte)
        return bytes(out)

    def delay(self) -> float:
        return self.rng.uniform(0, self.faults.delay_ms / 1000) if self.faults.delay_ms else 0.0


class Emulator:
    """A HeadFirmware behind a pty. `start()` returns the pty path; `stop()` closes it (the 'unplug')."""

    def __init__(self, link: Path | str | None = None, faults: Faults = Faults(),
                 watchdog_ms: int = DEFAULT_WATCHDOG_MS, firmware: str = FIRMWARE_NAME):
        self.link = Path(link) if link is not None else None
        self.faults = faults
        self.watchdog_ms = watchdog_ms
        self.firmware_name = firmware
        self.firmware = HeadFirmware(firmware, watchdog_ms, now=time.monotonic())
        self.inbound = FaultInjector(faults)
        self.outbound = FaultInjector(Faults(faults.drop, faults.corrupt, faults.delay_ms,
                                             None if faults.seed is None else faults.seed + 1))
        self.lock = threading.Lock()  # guards `firmware` between the loop and readers of its logs
        self.path: str | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> str:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline: the bytes are binary frames
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        # The emulator keeps the slave open too, so that the host closing the port does not hang up the
        # master; the host reopening later sees the same device, like a real USB CDC port.
        if self.link is not None:
            temp = self.link.with_name(self.link.name + f".{os.getpid()}.tmp")
            temp.unlink(missing_ok=True)
            temp.symlink_to(self.path)
            os.replace(temp, self.link)  # atomic: a host never sees the link missing while we replace it
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="head-emulator", daemon=True)
        self._thread.start()
        log.info("head emulator on %s%s", self.path, f" (link {self.link})" if self.link else "")
        return self.path

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
            self._thread = None
        if self.link is not None and self.link.is_symlink() and os.readlink(self.link) == self.path:
            self.link.unlink(missing_ok=True)
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None

    def __enter__(self) -> "Emulator":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def reset(self) -> None:
        """A brown-out: the firmware reboots (neutral, no handshake) while the port stays open."""
        with self.lock:
            applied, eyes = self.firmware.applied, self.firmware.eyes
            self.firmware = HeadFirmware(self.firmware_name, self.watchdog_ms, now=time.monotonic())
            self.firmware.applied, self.firmware.eyes = applied, eyes  # one log across the reboot

    def applied_poses(self) -> list[AppliedPose]:
        with self.lock:
            return list(self.firmware.applied)

    def applied_eyes(self) -> list[AppliedEyes]:
        with self.lock:
            return list(self.firmware.eyes)

    def positions(self) -> tuple[int, ...]:
        with self.lock:
            return self.firmware.positions(time.monotonic())

    def _loop(self) -> None:
        assert self._master is not None
        pending: deque[tuple[float, bytes]] = deque()  # replies waiting for their injected delay
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = TICK_SECONDS if not pending else max(0.0, min(TICK_SECONDS, pending[0][0] - now))
            readable, _, _ = select.select([self._master], [], [], timeout)
            now = time.monotonic()
            if readable:
                try:
                    data = os.read(self._master, 4096)
                except BlockingIOError:
                    data = b""
                except OSError:  # EIO: no process has the slave open right now; ours keeps it alive
                    data = b""
                if data:
                    with self.lock:
                        reply = self.firmware.receive(self.inbound.apply(data), now)
                    if reply:
                        # a serial line never reorders: a reply leaves no earlier than the one before it
                        due = max(now + self.outbound.delay(), pending[-1][0] if pending else now)
                        pending.append((due, reply))
            with self.lock:
                self.firmware.tick(now)
            while pending and pending[0][0] <= now:
                _, reply = pending.popleft()
                self._write(self.outbound.apply(reply))

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view and not self._stop.is_set():
            try:
                written = os.write(self._master, view)
                view = view[written:]
            except BlockingIOError:
                select.select([], [self._master], [], TICK_SECONDS)
            except OSError as e:
                log.warning("head emulator: write failed (%s); reply dropped", e)
                return


def add_arguments(parser) -> None:
    parser.add_argument("--rig-id", default="rig0", help="names the default link /tmp/earl-<rig_id>-head")
    parser.add_argument("--link", help="symlink to create instead of /tmp/earl-<rig_id>-head")
    parser.add_argument("--no-link", action="store_true", help="create no symlink; only print the pty path")
    parser.add_argument("--drop", type=float, default=0.0, help="probability of dropping each byte")
    parser.add_argument("--corrupt", type=float, default=0.0, help="probability of corrupting each byte")
    parser.add_argument("--delay-ms", type=float, default=0.0, help="replies are delayed by up to this much")
    parser.add_argument("--seed", type=int, default=None, help="seed for the fault injection")
    parser.add_argument("--watchdog-ms", type=int, default=DEFAULT_WATCHDOG_MS,
                        help="neutral after this much host silence (the host may change it)")


def link_of(args) -> Path | None:
    return None if args.no_link else Path(args.link) if args.link else default_link(args.rig_id)


def link_lock(args, cfg) -> Path | None:
    """One emulator per link: a second one would take the link over and delete it on exit."""
    link = link_of(args)
    return link.with_name(link.name + ".lock") if link is not None else None


class EmulatorRun:
    def __init__(self, ctx) -> None:
        args = ctx.args
        faults = Faults(args.drop, args.corrupt, args.delay_ms, args.seed)  # ValueError: checked in check_args
        self.emulator = Emulator(link_of(args), faults, args.watchdog_ms)
        try:
            path = self.emulator.start()
        except OSError as e:
            raise RuntimeError(f"cannot start the head emulator: {e}") from e
        self.started = True
        print(path, flush=True)

    def run(self, stop: threading.Event) -> None:
        stop.wait()

    def close(self) -> None:
        self.emulator.stop()
        log.info("head emulator stopped (%d poses applied)", len(self.emulator.firmware.applied))


def check_args(argv: list[str] | None) -> str | None:
    from rig.service import parse
    args = parse(SERVICE, argv)
    try:
        Faults(args.drop, args.corrupt, args.delay_ms, args.seed)
    except ValueError as e:
        return str(e)
    low, high = WATCHDOG_RANGE_MS
    if not low <= args.watchdog_ms <= high:
        return f"--watchdog-ms must be in [{low}, {high}], got {args.watchdog_ms}"
    return None


def _service():
    from rig.service import ServiceDefinition
    return ServiceDefinition(name="head-emulator", description=__doc__.splitlines()[0], build=EmulatorRun,
                             add_arguments=add_arguments, takes_config=False, on_bus=False, stop_bound_s=5.0,
                             lock=link_lock)


SERVICE = _service()


def main(argv: list[str] | None = None) -> int:
    from rig.service import run_service
    problem = check_args(argv)
    if problem is not None:
        print(f"earl-head-emulator: {problem}", file=sys.stderr)
        return 2
    return run_service(SERVICE, argv)


if __name__ == "__main__":
    sys.exit(main())
