"""The head's firmware on a pseudo-terminal, for a rig without the head and for tests.

`Emulator` opens a pty, links it (e.g. `/tmp/earl-rig0-head`) and behaves like the microcontroller
(HeadFirmware: slew rates, limits, watchdog). Fault injection drops, corrupts or delays bytes in both
directions, so tests see what a noisy cable does. `CEmulator` serves the same pty from the C reference core
(`firmware_protocol/c`, built with make on first use). This package imports nothing of the rig, so a
firmware author can take it alone; the `earl-head-emulator` process around it is `processes/head_emulator.py`.
"""

from __future__ import annotations

import logging
import os
import queue
import random
import select
import shutil
import signal
import subprocess
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from firmware_protocol.codec import ResetReason
from firmware_protocol.device import (
    DEFAULT_WATCHDOG_MS,
    FIRMWARE_NAME,
    AppliedEyes,
    AppliedPose,
    HeadFirmware,
)
from firmware_protocol.vectors.run import parse_event, parse_state

log = logging.getLogger("earl.head.emulator")

TICK_SECONDS = 0.005  # how often the firmware loop runs when no byte arrives
C_DIR = Path(__file__).resolve().parent / "c"
C_BINARY = C_DIR / "build" / "earl-head-c"
C_FIRMWARE_NAME = "earl-head-c 2.0.0"  # what the C core's HelloReply says (host_main.c)


def now_ms() -> int:
    return int(time.monotonic() * 1000)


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


class EmulatedHead:
    """The firmware model with fault injection and the logs that tests read, behind no port yet:
    `Emulator` serves it on a pty, `earlhead://` (firmware_protocol/urlhandler) as a pyserial URL."""

    def __init__(
        self, faults: Faults = Faults(), watchdog_ms: int = DEFAULT_WATCHDOG_MS, firmware: str = FIRMWARE_NAME
    ):
        self.faults = faults
        self.watchdog_ms = watchdog_ms
        self.firmware_name = firmware
        self.firmware = HeadFirmware(firmware, watchdog_ms, now_ms())
        self.inbound = FaultInjector(faults)
        self.outbound = FaultInjector(
            Faults(faults.drop, faults.corrupt, faults.delay_ms, None if faults.seed is None else faults.seed + 1)
        )
        self.lock = threading.Lock()  # guards `firmware` between the port's thread and readers of its logs

    def receive(self, data: bytes, ms: int) -> bytes:
        """Bytes from the host (inbound faults applied here) -> the reply, before outbound faults."""
        with self.lock:
            return self.firmware.receive(self.inbound.apply(data), ms)

    def reset(self, reason: ResetReason = ResetReason.BROWN_OUT) -> None:
        """A reboot (brown-out by default): neutral, no handshake, boot count + 1; the port stays open."""
        with self.lock:
            old = self.firmware
            self.firmware = HeadFirmware(self.firmware_name, self.watchdog_ms, now_ms(), old.boot_count + 1, reason)
            self.firmware.applied, self.firmware.eyes = old.applied, old.eyes  # one log across the reboot

    def _now(self) -> int:
        """The time, with the watchdog run up to it (a port without a loop ticks only when bytes come)."""
        ms = now_ms()
        self.firmware.tick(ms)
        return ms

    def applied_poses(self) -> list[AppliedPose]:
        with self.lock:
            self._now()
            return list(self.firmware.applied)

    def applied_eyes(self) -> list[AppliedEyes]:
        with self.lock:
            self._now()
            return list(self.firmware.eyes)

    def positions(self) -> tuple[int, ...]:
        with self.lock:
            return self.firmware.positions(self._now())

    def state(self) -> dict:
        with self.lock:
            return self.firmware.snapshot(self._now())

    def faults_injected(self) -> int:
        return self.inbound.corrupted + self.outbound.corrupted + self.inbound.dropped + self.outbound.dropped


class Emulator(EmulatedHead):
    """An EmulatedHead behind a pty. `start()` returns the pty path; `stop()` closes it (the 'unplug')."""

    def __init__(
        self,
        link: Path | str | None = None,
        faults: Faults = Faults(),
        watchdog_ms: int = DEFAULT_WATCHDOG_MS,
        firmware: str = FIRMWARE_NAME,
    ):
        super().__init__(faults, watchdog_ms, firmware)
        self.link = Path(link) if link is not None else None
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

    def __enter__(self) -> Emulator:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _loop(self) -> None:
        assert self._master is not None
        pending: deque[tuple[float, bytes]] = deque()  # replies waiting for their injected delay
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = TICK_SECONDS if not pending else max(0.0, min(TICK_SECONDS, pending[0][0] - now))
            readable, _, _ = select.select([self._master], [], [], timeout)
            now = time.monotonic()
            ms = int(now * 1000)
            if readable:
                try:
                    data = os.read(self._master, 4096)
                except BlockingIOError:
                    data = b""
                except OSError:  # EIO: no process has the slave open right now; ours keeps it alive
                    data = b""
                if data:
                    reply = self.receive(data, ms)
                    if reply:
                        # a serial line never reorders: a reply leaves no earlier than the one before it
                        due = max(now + self.outbound.delay(), pending[-1][0] if pending else now)
                        pending.append((due, reply))
            with self.lock:
                self.firmware.tick(ms)
            while pending and pending[0][0] <= now:
                _, reply = pending.popleft()
                self._write(self.outbound.apply(reply))

    def _write(self, data: bytes) -> None:
        master = self._master
        assert master is not None  # written from the serving loop, which runs only while the pty is open
        view = memoryview(data)
        while view and not self._stop.is_set():
            try:
                written = os.write(master, view)
                view = view[written:]
            except BlockingIOError:
                select.select([], [master], [], TICK_SECONDS)
            except OSError as e:
                log.warning("head emulator: write failed (%s); reply dropped", e)
                return


def build_c_emulator() -> Path:
    """Build `earl-head-c` (make, or gcc directly where make is missing); returns its path."""
    if shutil.which("make"):
        command = ["make", "-s", "-C", str(C_DIR), "build/earl-head-c"]
    else:
        compiler = shutil.which("cc") or shutil.which("gcc")
        if compiler is None:
            raise RuntimeError("the C emulator needs a C compiler (cc or gcc) and ideally make")
        C_BINARY.parent.mkdir(exist_ok=True)
        command = [
            compiler,
            "-std=c99",
            "-O2",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-o",
            str(C_BINARY),
            *(str(C_DIR / name) for name in ("host_main.c", "proto.c", "head.c")),
        ]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"building the C emulator failed: {' '.join(command)}\n{done.stderr}")
    return C_BINARY


def c_command(binary: Path, link: Path | None, faults: Faults, watchdog_ms: int) -> list[str]:
    command = [
        str(binary),
        "--watchdog-ms",
        str(watchdog_ms),
        "--corrupt",
        str(faults.corrupt),
        "--drop",
        str(faults.drop),
        "--seed",
        str(faults.seed or 0),
    ]
    return command + (["--link", str(link)] if link is not None else ["--no-link"])


class CEmulator:
    """`earl-head-c` (the C reference core) behind a pty, with the same test-facing calls as `Emulator`.
    The process prints each applied pose and colour; stdin asks it for its state or to reboot."""

    def __init__(
        self,
        link: Path | str | None = None,
        faults: Faults = Faults(),
        watchdog_ms: int = DEFAULT_WATCHDOG_MS,
        binary: Path | None = None,
        stderr=None,
    ):
        if faults.delay_ms:
            raise ValueError("the C emulator injects drops and corruption, not delays")
        self.link = Path(link) if link is not None else None
        self.faults = faults
        self.watchdog_ms = watchdog_ms
        self.binary = binary or C_BINARY
        self.stderr = stderr  # where its log lines go (None: this process's stderr)
        self.firmware_name = C_FIRMWARE_NAME
        self.path: str | None = None
        self._proc: subprocess.Popen | None = None
        self._poses: list[AppliedPose] = []
        self._eyes: list[AppliedEyes] = []
        self._answers: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._reader: threading.Thread | None = None

    def start(self) -> str:
        command = c_command(self.binary, self.link, self.faults, self.watchdog_ms)
        self._proc = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.stderr, text=True, bufsize=1
        )
        assert self._proc.stdout is not None
        self.path = self._proc.stdout.readline().strip()
        if not self.path:
            raise OSError(f"earl-head-c did not start (status {self._proc.wait(timeout=5)})")
        self._reader = threading.Thread(target=self._read, name="c-emulator-reader", daemon=True)
        self._reader.start()
        return self.path

    def _read(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        for line in self._proc.stdout:
            words = line.split()
            if not words:
                continue
            if words[0] in ("pose", "eyes"):
                e = parse_event(words)
                with self._lock:
                    if e["kind"] == "pose":
                        self._poses.append(
                            AppliedPose(int(words[1]), e["seq"], tuple(e["positions"]), e["duration_ms"], e["source"])
                        )
                    else:
                        self._eyes.append(AppliedEyes(int(words[1]), e["seq"], tuple(e["rgb"]), e["source"]))
            else:
                self._answers.put(words)

    def _ask(self, command: str, answer: str) -> list[str]:
        assert self._proc is not None and self._proc.stdin is not None
        self._proc.stdin.write(command + "\n")
        self._proc.stdin.flush()
        while True:
            words = self._answers.get(timeout=10)
            if words[0] == answer:
                return words

    def stop(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.send_signal(signal.SIGTERM)
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        if self._reader is not None:
            self._reader.join(timeout=2)
        if self._proc is not None and self._proc.stdin is not None:
            self._proc.stdin.close()
        self._proc = None

    def __enter__(self) -> CEmulator:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def reset(self, reason: ResetReason = ResetReason.BROWN_OUT) -> None:
        self._ask(f"reset {int(reason)}", "reset")

    def _sync(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self.state()  # a round trip: every event printed before it has been read

    def applied_poses(self) -> list[AppliedPose]:
        self._sync()
        with self._lock:
            return list(self._poses)

    def applied_eyes(self) -> list[AppliedEyes]:
        self._sync()
        with self._lock:
            return list(self._eyes)

    def state(self) -> dict:
        return parse_state(self._ask("state", "state"))

    def positions(self) -> tuple[int, ...]:
        return tuple(self.state()["positions"])

    def faults_injected(self) -> int:
        return sum(int(w) for w in self._ask("faults", "faults")[1:])
