"""`earl stop`: stop this rig cleanly, whoever started it.

An `earl up` of this rig (its lock under the session directory, `rig.owner`) gets SIGTERM and stops the
rig in its order; processes started by hand get SIGTERM in the same order (head, the others, the head
emulator, the router last); a systemd rig is stopped with `systemctl stop earl-rig.target`. It waits
until each has let go of its lock (each process bounds its own stop, rig.service) and says what it did.
Exit 0 when nothing of this rig runs any more, 1 otherwise.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

from rig import owner
from rig.config import ConfigError, add_config_arguments, load_config
from rig.launch import PROCESSES
from rig.up import STOP_FIRST, STOP_LAST, STOP_LATE, emulator_lock

WAIT_S = 40.0  # `earl up` waits up to its --stop-timeout for each of four groups


def holders(cfg) -> dict[str, dict]:
    names = [owner.UP_NAME, *(s.name for s in PROCESSES if not s.foreground)]
    return owner.running(cfg, names, extra=emulator_lock(cfg) if cfg.head.port == "emulator" else None)


def signal_and_wait(cfg, names: list[str], timeout: float) -> list[str]:
    """SIGTERM the holders of `names`; the names still held after `timeout`."""
    held = holders(cfg)
    for name in names:
        pid = held.get(name, {}).get("pid")
        if isinstance(pid, int):
            try:
                os.kill(pid, signal.SIGTERM)
                print(f"earl stop: SIGTERM to {name} (pid {pid})")
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + timeout
    while True:
        left = [n for n in names if n in holders(cfg)]
        if not left or time.monotonic() >= deadline:
            return left
        time.sleep(0.1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="earl stop", description=__doc__.split("\n")[0])
    add_config_arguments(parser)
    parser.add_argument("--timeout", type=float, default=WAIT_S, help=f"seconds to wait (default {WAIT_S:.0f})")
    args = parser.parse_args(argv)
    try:
        cfg = load_config(args.config, args.set)
    except ConfigError as e:
        for problem in e.problems:
            print(f"earl stop: {problem}", file=sys.stderr)
        return 2
    held = holders(cfg)
    if not held:
        print(f"earl stop: nothing of rig {cfg.rig.rig_id} runs here (no lock held under {owner.owners_dir(cfg)})")
        return 0
    if owner.UP_NAME in held:
        left = signal_and_wait(cfg, [owner.UP_NAME], args.timeout)
    elif any(info.get("started_by") == "systemd" for info in held.values()):
        print("earl stop: systemctl stop earl-rig.target")
        done = subprocess.run(["systemctl", "stop", "earl-rig.target"])
        if done.returncode != 0:
            print("earl stop: systemctl failed; run `sudo systemctl stop earl-rig.target`", file=sys.stderr)
    else:
        names = list(held)
        order = [
            [n for n in names if n in STOP_FIRST],
            [n for n in names if n not in STOP_FIRST + STOP_LATE + STOP_LAST],
            [n for n in names if n in STOP_LATE],
            [n for n in names if n in STOP_LAST],
        ]
        for group in order:
            if group:
                signal_and_wait(cfg, group, args.timeout / 2)
    left = holders(cfg)
    if left:
        print(f"earl stop: still running: {', '.join(left)}", file=sys.stderr)
        return 1
    print(f"earl stop: rig {cfg.rig.rig_id} stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
