"""`earl up`: the whole rig on one workstation, with the same commands as the systemd units.

Starts the router, waits until it answers, then every other process of `rig.launch.PROCESSES` whose
module is in this checkout and imports (the others are reported and skipped), each with the user's
`--config` / `--set`. A process that dies is restarted with exponential backoff (1 s doubling to 30 s,
back to 1 s after a minute of good behaviour); one that exits with status 2 (bad configuration) is
reported and left stopped, as systemd does with `RestartPreventExitStatus=2`. The dashboard runs in the foreground on this terminal
unless `--headless`; quitting it, Ctrl-C or SIGTERM stops the rig: SIGTERM to every process (the router
last), SIGKILL to whatever is still there after `--stop-timeout` seconds. Each process's stdout and
stderr go to `<log dir>/<name>.log` (printed at start).

Background processes run in their own session (Ctrl-C reaches only `earl up`, which then stops them in
order) and are asked by the kernel to exit if `earl up` itself dies (PR_SET_PDEATHSIG), so no orphan is
left behind even after `kill -9` of `earl up`.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from rig.bus import Bus, BusError
from rig.config import ConfigError, RigConfig, add_config_arguments, load_config
from rig.launch import PROCESSES, ProcessSpec, importable, local_command

BACKOFF_FIRST_S = 1.0
BACKOFF_MAX_S = 30.0
STABLE_AFTER_S = 60.0  # a process that ran this long gets its backoff reset
CONFIG_ERROR_EXIT = 2  # every process exits 2 on a bad configuration: restarting it cannot help
PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass  # not Linux: Ctrl-C handling still stops everything


def say(text: str) -> None:
    print(f"earl up: {text}", file=sys.stderr, flush=True)


@dataclass
class Child:
    spec: ProcessSpec
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None
    started: float = 0.0
    backoff: float = BACKOFF_FIRST_S
    restart_at: float | None = None
    restarts: int = 0
    log_file: object = field(default=None, repr=False)


class Supervisor:
    """Starts, watches and stops the rig's processes."""

    def __init__(self, children: list[Child], cfg: RigConfig, *, stop_timeout: float = 10.0) -> None:
        self.children = children
        self.cfg = cfg
        self.stop_timeout = stop_timeout
        self.stopping = threading.Event()

    def spawn(self, child: Child) -> None:
        child.log_path.parent.mkdir(parents=True, exist_ok=True)
        if child.log_file is None:
            child.log_file = open(child.log_path, "ab", buffering=0)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        if child.spec.foreground:  # the dashboard owns this terminal
            child.proc = subprocess.Popen(child.argv, env=env)
        else:
            child.proc = subprocess.Popen(child.argv, stdin=subprocess.DEVNULL, stdout=child.log_file,
                                          stderr=subprocess.STDOUT, env=env, start_new_session=True,
                                          preexec_fn=_die_with_parent)
        child.started = time.monotonic()
        child.restart_at = None
        say(f"started {child.spec.name} (pid {child.proc.pid})")

    def wait_for_router(self, timeout: float = 15.0) -> None:
        deadline = time.monotonic() + timeout
        router = next((c for c in self.children if c.spec.name == "router"), None)
        last: Exception | None = None
        while time.monotonic() < deadline and not self.stopping.is_set():
            if router is not None and router.proc.poll() is not None:
                raise BusError(f"the router exited with code {router.proc.returncode}; see {router.log_path}")
            try:
                with Bus.connect(self.cfg, process="up", announce=False, log_to_bus=False):
                    return
            except BusError as e:
                last = e
                time.sleep(0.2)
        raise BusError(f"the router did not answer within {timeout:.0f} s: {last}")

    def start(self) -> None:
        for child in self.children:
            if child.spec.foreground or self.stopping.is_set():
                continue
            self.spawn(child)
            if child.spec.name == "router":
                self.wait_for_router()

    def poll(self) -> None:
        """Restart crashed background processes, with backoff."""
        now = time.monotonic()
        for child in self.children:
            if child.spec.foreground or child.proc is None or self.stopping.is_set():
                continue
            if child.proc.poll() is None:
                continue
            if child.proc.returncode == CONFIG_ERROR_EXIT:
                if child.restart_at is None:
                    say(f"{child.spec.name} refused its configuration (exit {CONFIG_ERROR_EXIT}); not restarting "
                        f"it, see {child.log_path}")
                    child.restart_at = float("inf")
                continue
            if child.restart_at is None:
                if now - child.started >= STABLE_AFTER_S:
                    child.backoff = BACKOFF_FIRST_S
                child.restart_at = now + child.backoff
                say(f"{child.spec.name} exited with code {child.proc.returncode}; restarting in "
                    f"{child.backoff:.0f} s (log: {child.log_path})")
                child.backoff = min(child.backoff * 2, BACKOFF_MAX_S)
            elif now >= child.restart_at:
                child.restarts += 1
                self.spawn(child)

    def stop(self) -> None:
        """SIGTERM everything (router last), SIGKILL what is left after the timeout."""
        self.stopping.set()
        running = [c for c in self.children if c.proc is not None and c.proc.poll() is None]
        groups = [[c for c in running if c.spec.name != "router"], [c for c in running if c.spec.name == "router"]]
        for group in groups:
            for child in reversed(group):
                try:
                    child.proc.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + self.stop_timeout
            for child in group:
                try:
                    child.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    say(f"{child.spec.name} did not stop within {self.stop_timeout:.0f} s; killing it")
                    child.proc.kill()
                    child.proc.wait()
        for child in self.children:
            if child.log_file is not None:
                child.log_file.close()
                child.log_file = None
        say("stopped")


def plan(cfg: RigConfig, args: argparse.Namespace) -> tuple[list[Child], list[str]]:
    """The children to run and notes on the processes left out."""
    config_args = (["--config", args.config] if args.config else []) + [a for s in args.set for a in ("--set", s)]
    wanted = [s for s in PROCESSES if not (args.headless and s.foreground)]
    if args.only:
        names = set(args.only.split(","))
        unknown = names - {s.name for s in PROCESSES}
        if unknown:
            raise ConfigError(f"--only: unknown process(es) {sorted(unknown)}; known: "
                              f"{', '.join(s.name for s in PROCESSES)}")
        wanted = [s for s in wanted if s.name in names or s.name == "router"]
    problems = importable(wanted)
    log_dir = Path(args.log_dir).expanduser()
    children, notes = [], []
    for spec in wanted:
        if problems.get(spec.name):
            notes.append(f"{spec.name} left out: {problems[spec.name]}")
            continue
        argv = local_command(spec, rig_id=cfg.rig.rig_id, config_args=config_args)
        children.append(Child(spec, argv, log_dir / f"{spec.name}.log"))
    return children, notes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="earl up", description="start the whole rig on this machine")
    add_config_arguments(parser)
    parser.add_argument("--headless", action="store_true", help="no dashboard (servers, scripts, tests)")
    parser.add_argument("--log-dir", default="logs", help="where each process's log file goes (default: logs)")
    parser.add_argument("--only", metavar="NAMES", help="comma-separated processes to run (the router always)")
    parser.add_argument("--stop-timeout", type=float, default=10.0,
                        help="seconds to wait after SIGTERM before SIGKILL (default 10)")
    args = parser.parse_args(argv)
    try:
        cfg = load_config(args.config, args.set)
        children, notes = plan(cfg, args)
    except ConfigError as e:
        print(f"earl up: {e}", file=sys.stderr)
        return 2
    for note in notes:
        say(note)
    supervisor = Supervisor(children, cfg, stop_timeout=args.stop_timeout)
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: supervisor.stopping.set())
    say(f"rig {cfg.rig.rig_id} on {cfg.rig.connect}; logs in {Path(args.log_dir).expanduser().resolve()}/"
        f"<process>.log; sessions in {Path(cfg.rig.session_dir).expanduser().resolve()}")
    foreground = next((c for c in children if c.spec.foreground), None)
    code = 0
    try:
        supervisor.start()
        if foreground is not None and not supervisor.stopping.is_set():
            supervisor.spawn(foreground)
        else:
            say("running; Ctrl-C stops the rig")
        while not supervisor.stopping.is_set():
            if foreground is not None and foreground.proc.poll() is not None:
                break  # the experimenter closed the dashboard
            supervisor.poll()
            supervisor.stopping.wait(0.2)
    except BusError as e:
        say(str(e))
        code = 1
    finally:
        supervisor.stop()
    return code


if __name__ == "__main__":
    sys.exit(main())
