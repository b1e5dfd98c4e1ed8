"""One way to run a rig process: `run_service(definition, argv)` is every process's `main()`.

It does, in this order and the same way for every process:

1. arguments (`--config`, `--set` and the process's own), the config, and every check of
   `definition.check` (the same checks `earl check` runs): a problem is exit 2 with one line per problem;
2. logging to stderr;
3. stop signals: SIGTERM/SIGINT handlers only set a flag (the wake-up byte goes through a pipe to a
   thread that sets the stop event), so any number of signals, at any moment, is harmless;
4. one owner: the process's lock file under the session directory (`rig.owner`); a live holder is exit 3;
5. the bus: connect with retry while the router starts (one loop, `connect_with_retry`), then, before
   announcing `alive/<name>`, ask whether another process of the same name is alive: exit 3;
6. `definition.build(...)` makes the `Service`, `sd_notify("READY=1")` tells systemd (`Type=notify`), and
   `service.run(stop)` runs until the stop event; `service.close()` always runs after;
7. a stop bound: once a stop is asked for, the process exits within `definition.stop_bound_s` seconds,
   cleanly or (logged) by `os._exit(1)`;
8. the parent: under `earl up` (`EARL_PARENT_FD`), the end of the pipe from `earl up` means it died
   (even by `kill -9`): the process stops as on SIGTERM.

Exit codes: 0 stopped cleanly, 1 a failure worth restarting, 2 a bad configuration, 3 this rig already has
this process (`earl up` and systemd, `RestartPreventExitStatus=2 3`, restart neither).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from rig import owner
from rig.bus import Bus, BusError
from rig.config import ConfigError, RigConfig, add_config_arguments, load_config
from rig.owner import EXIT_ALREADY_RUNNING, AlreadyRunning
from rig.logs import setup_logging

log = logging.getLogger("earl.service")

EXIT_OK, EXIT_FAILED, EXIT_CONFIG = 0, 1, 2  # and EXIT_ALREADY_RUNNING = 3 (rig.owner)
CONNECT_SECONDS = 30.0  # how long a process waits for the router before giving up (exit 1, restarted)
PARENT_FD_ENV = "EARL_PARENT_FD"  # set by `earl up`: read end of a pipe that closes when it dies


class Service(Protocol):
    def run(self, stop: threading.Event) -> None:
        """Serve until `stop` is set, then return."""

    def close(self) -> None:
        """Release what the service holds (called once, also after a failure in run)."""


@dataclass
class Context:
    """What `build` gets: the parsed arguments, the config (None without one) and the bus (None off it)."""

    args: argparse.Namespace
    cfg: RigConfig | None
    bus: Bus | None
    stop: threading.Event


@dataclass(frozen=True)
class ServiceDefinition:
    name: str  # the process name: alive/<name>, earl-<name>, logs/<name>.log
    description: str
    build: Callable[[Context], Service]
    check: Callable[[RigConfig], list[str]] = lambda cfg: []  # problems, one line each (earl check)
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None
    takes_config: bool = True
    on_bus: bool = True  # connect as a client and announce alive/<name>
    stop_bound_s: float = 10.0  # exits at most this long after a stop is asked for
    lock: Callable[[argparse.Namespace, RigConfig | None], Any] | None = None  # the owner lock path; None: default
    owns_session_dir: bool = False  # also lock rig.session_dir whatever the rig id (rig.owner.directory_lock_path)


# --- signals ---------------------------------------------------------------------------------------


class StopSignals:
    """SIGTERM/SIGINT wake a thread through a pipe; that thread calls `on_stop`.

    Setting a threading.Event inside a signal handler can deadlock (the handler runs between two
    bytecodes of the main thread, which may hold the event's lock); a handler that does nothing cannot.
    `signal.set_wakeup_fd` writes the signal number into the pipe from C.
    """

    def __init__(self, on_stop: Callable[[], None]) -> None:
        self._on_stop = on_stop
        read_fd, write_fd = os.pipe()
        os.set_blocking(write_fd, False)
        self._read_fd = read_fd
        signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
        for signum in (signal.SIGTERM, signal.SIGINT):
            signal.signal(signum, self._handler)
        threading.Thread(target=self._watch, name="stop-signals", daemon=True).start()

    def _handler(self, signum, frame) -> None:  # nothing: safe whatever the main thread was doing; the
        pass  # wakeup fd has the signal already

    def _watch(self) -> None:
        while True:
            try:
                data = os.read(self._read_fd, 64)
            except InterruptedError:
                continue
            if not data:
                return
            if any(b in (signal.SIGTERM, signal.SIGINT) for b in data):
                self._on_stop()


def watch_parent(on_parent_gone: Callable[[], None]) -> None:
    """Under `earl up`: call `on_parent_gone()` when the pipe from `earl up` reaches end of file."""
    fd = os.environ.pop(PARENT_FD_ENV, None)
    if fd is None:
        return
    try:
        fd_number = int(fd)
        os.fstat(fd_number)
    except (ValueError, OSError):
        return

    def wait() -> None:
        while True:
            try:
                if not os.read(fd_number, 64):
                    break
            except InterruptedError:
                continue
            except OSError:
                break
        on_parent_gone()

    threading.Thread(target=wait, name="parent-watch", daemon=True).start()


class StopBound:
    """Once armed, ends the process after `seconds` if it has not exited by itself."""

    def __init__(self, name: str, seconds: float) -> None:
        self.name, self.seconds = name, seconds
        self._armed = threading.Lock()

    def arm(self, why: str) -> None:
        if not self._armed.acquire(blocking=False):
            return  # a second signal: the clock is already running
        log.info("stopping (%s); at most %.0f s", why, self.seconds)

        def expire() -> None:
            time.sleep(self.seconds)
            log.error("%s did not stop within %.0f s; exiting without cleaning up", self.name, self.seconds)
            logging.shutdown()
            os._exit(EXIT_FAILED)

        threading.Thread(target=expire, name="stop-bound", daemon=True).start()


# --- systemd readiness -----------------------------------------------------------------------------


def sd_notify(state: str) -> bool:
    """Send `state` ("READY=1", "STOPPING=1") to systemd when it runs us as Type=notify; else do nothing."""
    address = os.environ.get("NOTIFY_SOCKET")
    if not address:
        return False
    if address.startswith("@"):
        address = "\0" + address[1:]  # abstract socket namespace
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
            sock.sendto(state.encode(), address)
        return True
    except OSError as e:
        log.warning("sd_notify %s failed: %s", state, e)
        return False


# --- the bus ---------------------------------------------------------------------------------------


def connect_with_retry(
    cfg: RigConfig,
    process: str,
    stop: threading.Event | None = None,
    *,
    seconds: float = CONNECT_SECONDS,
    announce: bool = True,
    log_to_bus: bool = True,
) -> Bus:
    """Connect to the router, retrying while it starts (systemd ordering, `earl up`); the last error is
    raised after `seconds`, or at once when `stop` is set."""
    deadline = time.monotonic() + seconds
    delay = 0.1
    while True:
        try:
            return Bus.connect(cfg, process=process, announce=announce, log_to_bus=log_to_bus)
        except BusError as e:
            if time.monotonic() + delay >= deadline or (stop is not None and stop.is_set()):
                raise
            log.info("router not reachable yet (%s); retrying in %.1f s", e, delay)
            if stop is not None:
                stop.wait(delay)
            else:
                time.sleep(delay)
            delay = min(delay * 2, 2.0)


def same_name_alive(bus: Bus, name: str, timeout: float = 1.0) -> bool:
    """Whether a liveliness token alive/<name> of this rig is present (asked before declaring ours)."""
    for reply in bus.session.liveliness().get(bus.key(f"alive/{name}"), timeout=timeout):
        if reply.ok is not None:
            return True
    return False


# --- run_service -----------------------------------------------------------------------------------


def parse(definition: ServiceDefinition, argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog=f"earl-{definition.name}", description=definition.description)
    if definition.takes_config:
        add_config_arguments(parser)
    if definition.add_arguments is not None:
        definition.add_arguments(parser)
    return parser.parse_args(argv)


def load_checked(definition: ServiceDefinition, args: argparse.Namespace) -> tuple[RigConfig | None, list[str]]:
    """The config and every problem `definition.check` finds in it (empty: good to go)."""
    if not definition.takes_config:
        return None, []
    try:
        cfg = load_config(args.config, args.set)
    except ConfigError as e:
        return None, [str(e)]
    return cfg, definition.check(cfg)


def run_service(definition: ServiceDefinition, argv: list[str] | None = None) -> int:
    prog = f"earl-{definition.name}"
    args = parse(definition, argv)
    cfg, problems = load_checked(definition, args)
    if problems:
        for problem in problems:
            print(f"{prog}: {problem}", file=sys.stderr)
        return EXIT_CONFIG
    setup_logging(cfg.rig.log_level if cfg is not None else "INFO")
    stop = threading.Event()
    bound = StopBound(prog, definition.stop_bound_s)

    def request_stop(why: str) -> None:
        bound.arm(why)
        stop.set()

    StopSignals(lambda: request_stop("signal"))
    watch_parent(lambda: request_stop("earl up is gone"))
    locks = []
    bus = None
    service = None
    try:
        lock_path = definition.lock(args, cfg) if definition.lock else owner.lock_path(cfg, definition.name)
        if lock_path is not None:
            locks.append(owner.acquire(lock_path, definition.name, cfg))
        if definition.owns_session_dir and cfg is not None:
            locks.append(owner.acquire_directory(cfg, definition.name))
        if definition.on_bus and cfg is not None:
            bus = connect_with_retry(cfg, definition.name, stop, announce=False)
            if same_name_alive(bus, definition.name):
                raise AlreadyRunning(owner.describe_running(cfg, definition.name, "on the bus"))
            bus.announce()
        if stop.is_set():
            return EXIT_OK
        service = definition.build(Context(args, cfg, bus, stop))
        sd_notify("READY=1")
        service.run(stop)
        return EXIT_OK
    except AlreadyRunning as e:
        log.error("%s", e)
        return EXIT_ALREADY_RUNNING
    except ConfigError as e:  # a check that needs the running process (a device, the bus)
        log.error("%s", e)
        return EXIT_CONFIG
    except BusError as e:
        log.error("%s", e)
        return EXIT_FAILED
    except Exception:  # a bug or a device failure: logged with its traceback, restarted by the supervisor
        log.exception("%s failed", prog)
        return EXIT_FAILED
    finally:
        sd_notify("STOPPING=1")
        request_stop("exiting")
        try:
            if service is not None:
                service.close()
        finally:
            if bus is not None:
                bus.close()
            for lock in locks:
                lock.release()
