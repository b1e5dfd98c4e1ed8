"""The head's firmware on a pseudo-terminal, for a rig without the head and for tests.

`earl-head-emulator --rig-id rig0` opens a pty, prints its path, links `/tmp/earl-rig0-head` to it and
behaves like the microcontroller (HeadFirmware: slew rates, limits, watchdog). Fault injection drops,
corrupts or delays bytes in both directions, so tests see what a noisy cable does. SIGTERM/SIGINT stop
it and remove the link. `--impl c` serves the same pty from the C reference core instead
(`firmware_protocol/c`, built with make on first use); `CEmulator` is that one for tests.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import random
import select
import shutil
import signal
import subprocess
import sys
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from firmware_protocol.codec import ResetReason
from firmware_protocol.device import (
    DEFAULT_WATCHDOG_MS, FIRMWARE_NAME, WATCHDOG_RANGE_MS, AppliedEyes, AppliedPose, HeadFirmware,
)
from firmware_protocol.vectors.run import parse_event, parse_state
from rig import owner
from rig.owner import EXIT_ALREADY_RUNNING, AlreadyRunning
from rig.service import ServiceDefinition, parse, run_service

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


class Emulator:
    """A HeadFirmware behind a pty. `start()` returns the pty path; `stop()` closes it (the 'unplug')."""

    def __init__(self, link: Path | str | None = None, faults: Faults = Faults(),
                 watchdog_ms: int = DEFAULT_WATCHDOG_MS, firmware: str = FIRMWARE_NAME):
        self.link = Path(link) if link is not None else None
        self.faults = faults
        self.watchdog_ms = watchdog_ms
        self.firmware_name = firmware
        self.firmware = HeadFirmware(firmware, watchdog_ms, now_ms())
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

    def reset(self, reason: ResetReason = ResetReason.BROWN_OUT) -> None:
        """A reboot (brown-out by default): neutral, no handshake, boot count + 1; the port stays open."""
        with self.lock:
            old = self.firmware
            self.firmware = HeadFirmware(self.firmware_name, self.watchdog_ms, now_ms(), old.boot_count + 1, reason)
            self.firmware.applied, self.firmware.eyes = old.applied, old.eyes  # one log across the reboot

    def applied_poses(self) -> list[AppliedPose]:
        with self.lock:
            return list(self.firmware.applied)

    def applied_eyes(self) -> list[AppliedEyes]:
        with self.lock:
            return list(self.firmware.eyes)

    def positions(self) -> tuple[int, ...]:
        with self.lock:
            return self.firmware.positions(now_ms())

    def state(self) -> dict:
        with self.lock:
            return self.firmware.snapshot(now_ms())

    def faults_injected(self) -> int:
        return self.inbound.corrupted + self.outbound.corrupted + self.inbound.dropped + self.outbound.dropped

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
                    with self.lock:
                        reply = self.firmware.receive(self.inbound.apply(data), ms)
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


def build_c_emulator() -> Path:
    """Build `earl-head-c` (make, or gcc directly where make is missing); returns its path."""
    if shutil.which("make"):
        command = ["make", "-s", "-C", str(C_DIR), "build/earl-head-c"]
    else:
        compiler = shutil.which("cc") or shutil.which("gcc")
        if compiler is None:
            raise RuntimeError("the C emulator needs a C compiler (cc or gcc) and ideally make")
        C_BINARY.parent.mkdir(exist_ok=True)
        command = [compiler, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(C_BINARY),
                   *(str(C_DIR / name) for name in ("host_main.c", "proto.c", "head.c"))]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"building the C emulator failed: {' '.join(command)}\n{done.stderr}")
    return C_BINARY


def c_command(binary: Path, link: Path | None, faults: Faults, watchdog_ms: int) -> list[str]:
    command = [str(binary), "--watchdog-ms", str(watchdog_ms), "--corrupt", str(faults.corrupt),
               "--drop", str(faults.drop), "--seed", str(faults.seed or 0)]
    return command + (["--link", str(link)] if link is not None else ["--no-link"])


class CEmulator:
    """`earl-head-c` (the C reference core) behind a pty, with the same test-facing calls as `Emulator`.
    The process prints each applied pose and colour; stdin asks it for its state or to reboot."""

    def __init__(self, link: Path | str | None = None, faults: Faults = Faults(),
                 watchdog_ms: int = DEFAULT_WATCHDOG_MS, binary: Path | None = None, stderr=None):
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
        self._proc = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=self.stderr, text=True, bufsize=1)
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
                        self._poses.append(AppliedPose(int(words[1]), e["seq"], tuple(e["positions"]),
                                                       e["duration_ms"], e["source"]))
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

    def __enter__(self) -> "CEmulator":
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
    parser.add_argument("--impl", choices=("python", "c"), default="python",
                        help="which device core serves the pty: firmware_protocol/device.py or the C reference")


def link_of(args) -> Path | None:
    return None if args.no_link else Path(args.link) if args.link else default_link(args.rig_id)


def link_lock(args, cfg=None) -> Path | None:
    """One emulator per link: a second one would take the link over and delete it on exit."""
    link = link_of(args)
    return link.with_name(link.name + ".lock") if link is not None else None


class EmulatorRun:
    """The Python emulator as `rig.service.run_service` drives it."""

    def __init__(self, ctx) -> None:
        args = ctx.args
        self.emulator = Emulator(link_of(args), Faults(args.drop, args.corrupt, args.delay_ms, args.seed),
                                 args.watchdog_ms)
        try:
            path = self.emulator.start()
        except OSError as e:
            raise RuntimeError(f"cannot start the head emulator: {e}") from e
        print(path, flush=True)

    def run(self, stop: threading.Event) -> None:
        stop.wait()

    def close(self) -> None:
        self.emulator.stop()
        log.info("head emulator stopped (%d poses applied)", len(self.emulator.firmware.applied))


def check_args(args) -> str | None:
    try:
        Faults(args.drop, args.corrupt, args.delay_ms, args.seed)
    except ValueError as e:
        return str(e)
    low, high = WATCHDOG_RANGE_MS
    if not low <= args.watchdog_ms <= high:
        return f"--watchdog-ms must be in [{low}, {high}], got {args.watchdog_ms}"
    if args.impl == "c" and args.delay_ms:
        return "--delay-ms is not supported with --impl c"
    return None


SERVICE = ServiceDefinition(name="head-emulator", description=__doc__.splitlines()[0], build=EmulatorRun,
                            add_arguments=add_arguments, takes_config=False, on_bus=False, stop_bound_s=5.0,
                            lock=link_lock)


def main(argv: list[str] | None = None) -> int:
    args = parse(SERVICE, argv)
    problem = check_args(args)
    if problem is not None:
        print(f"earl-head-emulator: {problem}", file=sys.stderr)
        return 2
    if args.impl == "c":
        return _exec_c(args, link_of(args))
    return run_service(SERVICE, argv)


def _exec_c(args: argparse.Namespace, link: Path | None) -> int:
    """Replace this process by earl-head-c: same pty, link, signals and exit status; the link's owner
    lock (rig.owner) is inherited by it, so a second emulator is refused while it runs."""
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    lock_file = link_lock(args)
    if lock_file is not None:
        try:
            held = owner.acquire(lock_file, "head-emulator", None)
        except AlreadyRunning as e:
            log.error("%s", e)
            return EXIT_ALREADY_RUNNING
        os.set_inheritable(held.fd, True)
    try:
        binary = build_c_emulator()
    except RuntimeError as e:
        log.error("%s", e)
        return 1
    command = c_command(binary, link, Faults(args.drop, args.corrupt, 0.0, args.seed), args.watchdog_ms)
    sys.stdout.flush()
    os.execv(command[0], command)
    return 1  # not reached


if __name__ == "__main__":
    sys.exit(main())
