"""`earl-head-emulator`: the head's firmware on a pseudo-terminal, as a rig process (docs/head.md).

`earl-head-emulator --rig-id rig0` opens a pty, prints its path, links `/tmp/earl-rig0-head` to it and
behaves like the microcontroller (`firmware_protocol.emulator.Emulator`). `--drop`, `--corrupt` and
`--delay-ms` inject faults in both directions. SIGTERM/SIGINT stop it and remove the link. `--impl c`
replaces this process by the C reference core on the same pty.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
from pathlib import Path

from firmware_protocol.device import DEFAULT_WATCHDOG_MS, WATCHDOG_RANGE_MS
from firmware_protocol.emulator import Emulator, Faults, build_c_emulator, c_command, default_link
from rig import owner
from rig.logs import setup_logging
from rig.owner import EXIT_ALREADY_RUNNING, AlreadyRunning
from rig.service import ServiceDefinition, parse, run_service

log = logging.getLogger("earl.head.emulator")


def add_arguments(parser) -> None:
    parser.add_argument("--rig-id", default="rig0", help="names the default link /tmp/earl-<rig_id>-head")
    parser.add_argument("--link", help="symlink to create instead of /tmp/earl-<rig_id>-head")
    parser.add_argument("--no-link", action="store_true", help="create no symlink; only print the pty path")
    parser.add_argument("--drop", type=float, default=0.0, help="probability of dropping each byte")
    parser.add_argument("--corrupt", type=float, default=0.0, help="probability of corrupting each byte")
    parser.add_argument("--delay-ms", type=float, default=0.0, help="replies are delayed by up to this much")
    parser.add_argument("--seed", type=int, default=None, help="seed for the fault injection")
    parser.add_argument(
        "--watchdog-ms",
        type=int,
        default=DEFAULT_WATCHDOG_MS,
        help="neutral after this much host silence (the host may change it)",
    )
    parser.add_argument(
        "--impl",
        choices=("python", "c"),
        default="python",
        help="which device core serves the pty: firmware_protocol/device.py or the C reference",
    )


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
        self.emulator = Emulator(
            link_of(args), Faults(args.drop, args.corrupt, args.delay_ms, args.seed), args.watchdog_ms
        )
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


SERVICE = ServiceDefinition(
    name="head-emulator",
    description=__doc__.splitlines()[0],
    build=EmulatorRun,
    add_arguments=add_arguments,
    takes_config=False,
    on_bus=False,
    stop_bound_s=5.0,
    lock=link_lock,
)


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
    setup_logging()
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
