"""`earl up`: the whole rig on one workstation, with the same commands as the systemd units.

First it makes sure this rig is not already up (`rig.owner`: the processes' lock files under the session
directory, and whether a router already answers on `rig.connect`), refusing with exit 3 and what runs
and how to stop it; then it runs `earl check` (`rig.check`) in a child process and starts nothing if the
configuration has a problem (exit 2). Then it starts the router, waits until it answers, then every
other process of `rig.launch.PROCESSES` whose module is in this checkout and imports (the others are
reported and skipped), each with the user's `--config` / `--set`. A process that dies is restarted with exponential backoff (1 s doubling to 30 s,
back to 1 s after a minute of good behaviour; the recorder's first restart is at once); one that exits with status 2 (bad configuration) is
reported and left stopped, as systemd does with `RestartPreventExitStatus=2 3`, and so is one that exits
3 (already running) or that failed (exit >= 1) `GIVE_UP_AFTER` times within `GIVE_UP_WINDOW_S`. These messages also go
to the dashboard's warnings (`log/up`). The dashboard runs in the foreground on this terminal
unless `--headless`; quitting it, Ctrl-C, SIGTERM or `earl stop` stops the rig in order: the head first
(it brings the head to neutral through the emulator), then the agent, camera, emotion and dashboard, then
the recorder (after every process it records, so their last messages are in the file) and the head
emulator, the router last; SIGKILL to whatever is still there after `--stop-timeout` seconds. Each process's stdout and
stderr go to `<log dir>/<name>.log` (printed at start).

Background processes run in their own session (Ctrl-C reaches only `earl up`, which then stops them in
order). Each inherits the read end of a pipe whose write end only `earl up` holds (`EARL_PARENT_FD`):
when `earl up` dies, even by `kill -9`, the kernel closes it and every child stops as on SIGTERM, within
its stop bound (rig.service), so no orphan is left behind.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from firmware_protocol.emulator import default_link
from rig import owner
from rig.bus import Bus, BusError
from rig.config import ConfigError, RigConfig, add_config_arguments, load_config
from rig.launch import PROCESSES, ProcessSpec, local_command
from rig.messages import LogRecord
from rig.owner import EXIT_ALREADY_RUNNING, AlreadyRunning
from rig.service import EXIT_CONFIG, PARENT_FD_ENV

BACKOFF_FIRST_S = 1.0
BACKOFF_MAX_S = 30.0
STABLE_AFTER_S = 60.0  # a process that ran this long gets its backoff reset
UP_LOG_HISTORY = 50  # earl up's own warnings kept on log/up for a dashboard that starts later
NO_RESTART = {EXIT_CONFIG: "refused its configuration", EXIT_ALREADY_RUNNING: "found itself already running"}
# Failures (exit status >= 1: the process itself gave up) within GIVE_UP_WINDOW_S after which it is left
# stopped. Deaths by a signal from outside (kill -9, an OOM kill) and clean exits are always restarted.
GIVE_UP_AFTER = 8
GIVE_UP_WINDOW_S = 300.0
# Stop order: the head first (to neutral, through the emulator), then the others, the recorder after every
# process it records (so their last messages are in the file), the emulator, the router last.
STOP_FIRST, STOP_LATE, STOP_LAST = ("head",), ("recorder", "head-emulator"), ("router",)
# Restarted at once when it dies (not after BACKOFF_FIRST_S): what it misses meanwhile must come back from
# the publishers' caches. A repeated failure backs off as any other.
RESTART_AT_ONCE = ("recorder",)


class UpLog:
    """Where `say` goes besides stderr once the router answers: log/up, cached for the dashboard."""

    bus: Bus | None = None

    @classmethod
    def publish(cls, text: str) -> None:
        if cls.bus is None:
            return
        try:
            cls.bus.publish(
                "log/up", LogRecord(process="up", level="WARNING", message=text, logger="earl.up", time=time.time())
            )
        except Exception:  # the dashboard's copy is a convenience; stderr has the line
            pass


STARTED = re.compile(r"^earl up: started (\S+) \(pid (\d+)\)$", re.MULTILINE)  # the line start() says


def started_pids(output: str) -> dict[str, list[int]]:
    """From `earl up`'s output: the pids it started each process with, in order (restarts after the first)."""
    found: dict[str, list[int]] = collections.defaultdict(list)
    for match in STARTED.finditer(output):
        found[match[1]].append(int(match[2]))
    return dict(found)


def say(text: str, warning: bool = False) -> None:
    """A line on stderr; a warning (refused, restarted, gave up) also goes to the dashboard's warnings."""
    print(f"earl up: {text}", file=sys.stderr, flush=True)
    if warning:
        UpLog.publish(text)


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
    crashes: collections.deque = field(default_factory=collections.deque, repr=False)
    log_file: object = field(default=None, repr=False)


class Supervisor:
    """Starts, watches and stops the rig's processes."""

    def __init__(self, children: list[Child], cfg: RigConfig, *, stop_timeout: float = 10.0) -> None:
        self.children = children
        self.cfg = cfg
        self.stop_timeout = stop_timeout
        self.stopping = threading.Event()
        self.left_stopped: list[str] = []  # processes refused or given up on
        self.signalled = False  # SIGINT/SIGTERM (the handler only sets this flag)
        # children hold the read end; when this process dies the kernel closes the write end (EOF)
        self._parent_read, self._parent_write = os.pipe()

    def spawn(self, child: Child) -> None:
        child.log_path.parent.mkdir(parents=True, exist_ok=True)
        if child.log_file is None:
            child.log_file = open(child.log_path, "ab", buffering=0)
        env = dict(
            os.environ,
            PYTHONUNBUFFERED="1",
            **{PARENT_FD_ENV: str(self._parent_read), owner.UP_PID_ENV: str(os.getpid())},
        )
        env.pop("NOTIFY_SOCKET", None)  # readiness is ours to tell systemd, not each child's
        if child.spec.foreground:  # the dashboard owns this terminal
            child.proc = subprocess.Popen(child.argv, env=env, pass_fds=(self._parent_read,))
        else:
            child.proc = subprocess.Popen(
                child.argv,
                stdin=subprocess.DEVNULL,
                stdout=child.log_file,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
                pass_fds=(self._parent_read,),
            )
        child.started = time.monotonic()
        child.restart_at = None
        say(f"started {child.spec.name} (pid {child.proc.pid})")

    def wait_for_router(self, timeout: float = 15.0) -> None:
        deadline = time.monotonic() + timeout
        router = next((c for c in self.children if c.spec.name == "router"), None)
        last: Exception | None = None
        while time.monotonic() < deadline and not (self.stopping.is_set() or self.signalled):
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
            if child.spec.foreground or self.stopping.is_set() or self.signalled:
                continue
            self.spawn(child)
            if child.spec.name == "router":
                self.wait_for_router()

    def poll(self) -> None:
        """Restart crashed background processes, with backoff; leave refused ones stopped."""
        now = time.monotonic()
        for child in self.children:
            if child.spec.foreground or child.proc is None or self.stopping.is_set():
                continue
            if child.proc.poll() is None or child.restart_at == float("inf"):
                continue
            code = child.proc.returncode
            if code in NO_RESTART:
                self.leave_stopped(
                    child,
                    f"{child.spec.name} {NO_RESTART[code]} (exit {code}); not restarting "
                    f"it: {last_line(child.log_path)} (log: {child.log_path})",
                )
                continue
            if child.restart_at is None:
                if code > 0:
                    child.crashes.append(now)
                while child.crashes and now - child.crashes[0] > GIVE_UP_WINDOW_S:
                    child.crashes.popleft()
                if len(child.crashes) >= GIVE_UP_AFTER:
                    self.leave_stopped(
                        child,
                        f"{child.spec.name} failed {len(child.crashes)} times within "
                        f"{GIVE_UP_WINDOW_S:.0f} s (last exit {code}); gave up on it "
                        f"(log: {child.log_path})",
                    )
                    continue
                if now - child.started >= STABLE_AFTER_S:
                    child.backoff = BACKOFF_FIRST_S
                at_once = child.spec.name in RESTART_AT_ONCE and child.backoff == BACKOFF_FIRST_S
                child.restart_at = now + (0.0 if at_once else child.backoff)
                say(
                    f"{child.spec.name} exited with code {code}; restarting in "
                    f"{child.restart_at - now:.0f} s (log: {child.log_path})",
                    warning=True,
                )
                child.backoff = min(child.backoff * 2, BACKOFF_MAX_S)
            elif now >= child.restart_at:
                child.restarts += 1
                self.spawn(child)

    def leave_stopped(self, child: Child, text: str) -> None:
        child.restart_at = float("inf")
        self.left_stopped.append(child.spec.name)
        say(text, warning=True)

    def stop_groups(self) -> list[list[Child]]:
        running = [c for c in self.children if c.proc is not None and c.proc.poll() is None]
        first = [c for c in running if c.spec.name in STOP_FIRST]
        late = [c for c in running if c.spec.name in STOP_LATE]
        last = [c for c in running if c.spec.name in STOP_LAST]
        rest = [c for c in running if c not in first + late + last]
        return [g for g in (first, rest, late, last) if g]

    def stop(self) -> None:
        """SIGTERM in order (head, the others, the emulator, the router), SIGKILL what is left after the timeout."""
        self.stopping.set()
        groups = self.stop_groups()
        if groups:  # under load a stop takes seconds: say at once that it is under way (Ctrl-C was heard)
            names = ", ".join(c.spec.name for g in groups for c in g)
            say(f"stopping {names} (each stops cleanly; at most {self.stop_timeout:.0f} s before a SIGKILL)...")
        for group in groups:
            for child in group:
                try:
                    child.proc.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + self.stop_timeout
            for child in group:
                try:
                    child.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    say(f"{child.spec.name} did not stop within {self.stop_timeout:.0f} s; killing it", warning=True)
                    child.proc.kill()
                    child.proc.wait()
        for child in self.children:
            if child.log_file is not None:
                child.log_file.close()
                child.log_file = None
        say("stopped")


def last_line(path: Path) -> str:
    """The last line of a child's log: the one-line reason a refused process gives."""
    try:
        lines = [line for line in path.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return "no log"
    return lines[-1][-300:] if lines else "no output"


def config_args(args: argparse.Namespace) -> list[str]:
    return (["--config", args.config] if args.config else []) + [a for s in args.set for a in ("--set", s)]


def teaching_leaves_out(cfg: RigConfig | None) -> set[str]:
    """Processes a teaching loop (docs/teaching.md) does not run: without teacher.checkpoint the teacher;
    with it the child's own emotion process (the parent drives emotion/state), and on the wire the head
    and the camera too (the parent's valence goes straight to the agent)."""
    if cfg is None or not cfg.teacher.checkpoint:
        return {"teacher"}
    if cfg.teacher.channel == "wire":
        return {"emotion", "camera", "head", "head-emulator"}
    return {"emotion"}


def wanted_specs(args: argparse.Namespace, cfg: RigConfig | None = None) -> list[ProcessSpec]:
    left_out = teaching_leaves_out(cfg)
    wanted = [s for s in PROCESSES if not (args.headless and s.foreground) and s.name not in left_out]
    if args.only:
        names = set(args.only.split(","))
        unknown = names - {s.name for s in PROCESSES}
        if unknown:
            raise ConfigError(
                f"--only: unknown process(es) {sorted(unknown)}; known: {', '.join(s.name for s in PROCESSES)}"
            )
        wanted = [s for s in wanted if s.name in names or s.name == "router"]
    return wanted


def check(args: argparse.Namespace, specs: list[ProcessSpec]) -> tuple[dict[str, str | None], list[str]]:
    """`earl check` in a child process: which modules import, and every configuration problem."""
    out = subprocess.run(
        [sys.executable, "-m", "rig.check", "--json", "--only", ",".join(s.name for s in specs), *config_args(args)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    try:
        result = json.loads(out.stdout.strip().splitlines()[-1])
        for warning in result.get("warnings", []):
            say(f"warning: {warning}", warning=True)
        return result["imports"], result["problems"]
    except (ValueError, IndexError, KeyError):
        return {}, [f"the configuration check failed: {out.stderr.strip()[-500:]}"]


def plan(
    cfg: RigConfig, args: argparse.Namespace, imports: dict[str, str | None] | None = None
) -> tuple[list[Child], list[str]]:
    """The children to run and notes on the processes left out."""
    wanted = wanted_specs(args, cfg)
    problems = imports if imports is not None else check(args, wanted)[0]
    log_dir = Path(args.log_dir).expanduser()
    children, notes = [], []
    for spec in wanted:
        if problems.get(spec.name, "not checked"):
            notes.append(f"{spec.name} left out: {problems.get(spec.name, 'not checked')}")
            continue
        argv = local_command(spec, rig_id=cfg.rig.rig_id, config_args=config_args(args))
        children.append(Child(spec, argv, log_dir / f"{spec.name}.log"))
    return children, notes


def emulator_lock(cfg: RigConfig) -> dict[str, Path]:
    link = default_link(cfg.rig.rig_id)
    return {"head-emulator": link.with_name(link.name + ".lock")}


def already_up(cfg: RigConfig) -> str | None:
    """Why this rig is already up (what runs, who started it, how to stop it), or None."""
    names = [owner.UP_NAME, *(s.name for s in PROCESSES if not s.foreground)]
    held = owner.running(cfg, names, extra=emulator_lock(cfg) if cfg.head.port == "emulator" else None)
    lines = [f"  {owner.describe(info, name, how=False)}" for name, info in held.items()]
    try:
        with Bus.connect(
            cfg.rig.connect, process="up", rig_id=cfg.rig.rig_id, announce=False, log_to_bus=False, timeout=1.0
        ) as bus:
            alive = sorted(bus.alive(timeout=1.5))
        lines.append(
            f"  a router answers on {cfg.rig.connect}; alive there for rig {cfg.rig.rig_id}: "
            f"{', '.join(alive) or 'nothing (another rig, or a leftover router)'}"
        )
    except BusError:
        pass
    if not lines:
        return None
    return "\n".join(
        [
            f"rig {cfg.rig.rig_id} is already up (session directory "
            f"{Path(cfg.rig.session_dir).expanduser().resolve()}):",
            *lines,
            "stop it with `earl stop` (a systemd rig: `systemctl stop earl-rig.target`), then start again",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="earl up", description="start the whole rig on this machine")
    add_config_arguments(parser)
    parser.add_argument("--headless", action="store_true", help="no dashboard (servers, scripts, tests)")
    parser.add_argument("--log-dir", default="logs", help="where each process's log file goes (default: logs)")
    parser.add_argument("--only", metavar="NAMES", help="comma-separated processes to run (the router always)")
    parser.add_argument(
        "--stop-timeout", type=float, default=10.0, help="seconds to wait after SIGTERM before SIGKILL (default 10)"
    )
    parser.add_argument(
        "--teacher",
        metavar="CHECKPOINT",
        help="teaching loop: a trained parent agent teaches this rig's agent (docs/teaching.md)",
    )
    args = parser.parse_args(argv)
    if args.teacher:
        args.set = [*args.set, f"teacher.checkpoint={args.teacher}"]
    try:
        cfg = load_config(args.config, args.set)
        specs = wanted_specs(args, cfg)
    except ConfigError as e:
        for problem in e.problems:
            print(f"earl up: {problem}", file=sys.stderr)
        return EXIT_CONFIG
    why = already_up(cfg)
    if why is not None:
        say(why)
        return EXIT_ALREADY_RUNNING
    imports, problems = check(args, specs)
    if problems:
        for problem in problems:
            say(problem)
        say(f"{len(problems)} configuration problem(s); nothing was started (`earl check` lists them too)")
        return EXIT_CONFIG
    try:
        up_lock = owner.acquire(owner.lock_path(cfg, owner.UP_NAME), owner.UP_NAME, cfg)
    except AlreadyRunning as e:  # another `earl up` got there between the check and now
        say(str(e))
        return EXIT_ALREADY_RUNNING
    try:
        return run(cfg, args, imports)
    finally:
        up_lock.release()


def run(cfg: RigConfig, args: argparse.Namespace, imports: dict[str, str | None]) -> int:
    children, notes = plan(cfg, args, imports)
    for note in notes:
        say(note)
    supervisor = Supervisor(children, cfg, stop_timeout=args.stop_timeout)
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: setattr(supervisor, "signalled", True))
    say(
        f"rig {cfg.rig.rig_id} on {cfg.rig.connect}; logs in {Path(args.log_dir).expanduser().resolve()}/"
        f"<process>.log; sessions in {Path(cfg.rig.session_dir).expanduser().resolve()}"
    )
    foreground = next((c for c in children if c.spec.foreground), None)
    code = 0
    log_bus = None
    try:
        supervisor.start()
        if not supervisor.signalled:
            log_bus = Bus.connect(cfg, process="up", announce=False, log_to_bus=False)
            log_bus.publisher("log/up", history=UP_LOG_HISTORY)
            UpLog.bus = log_bus
            for note in notes:
                UpLog.publish(note)
        if foreground is not None and not supervisor.signalled:
            supervisor.spawn(foreground)
        else:
            say("running; Ctrl-C stops the rig")
        while not supervisor.signalled:
            if foreground is not None and foreground.proc.poll() is not None:
                break  # the experimenter closed the dashboard
            supervisor.poll()
            time.sleep(0.2)
    except BusError as e:
        say(str(e))
        code = 1
    finally:
        UpLog.bus = None
        supervisor.stop()
        if log_bus is not None:
            log_bus.close()
    if code == 0 and supervisor.left_stopped:
        say(f"exiting with status 1: {', '.join(supervisor.left_stopped)} did not run to the end (see above)")
        code = 1
    return code


if __name__ == "__main__":
    sys.exit(main())
