"""`earl gate`: does the rig's own camera path deliver what the offline protocol assumes?

For each arm it runs a real rig (`earl up --headless --only camera,agent`: router, camera and agent as
their own processes, on a port and in a directory of its own) with `agent.pacing = "frame_per_move"`:
the camera renders the scripted observer's face for every paced move, recognises it and publishes the
reading, and the agent waits for exactly that reading. It then runs the same run offline as `earl
reproduce` does (the CPU engine, or `--engine torch`, the live agent's own engine, with the observer wired
straight into the learner) and compares them trial by trial through `--through`: same steps, same capped
flags, same social events, same rewards (to REWARD_TOLERANCE: the live agent learns in float32, the CPU
engine in float64, and setting c's R_social sums differ by about 1e-5 after its window).
Any difference means the camera path changed what the learner got (a misrecognised frame, a lost
message), and the first differing trial is printed. Exit 0 when every arm agrees, 1 when one does not.

With `--population NAME` a virtual participant watches instead of the ideal observer, live (the camera's
face shows their reaction, `camera.participant_population`) and offline (`earl reproduce --population`):
seed k's run 0 is watched by participant 0 drawn with seed k, in both. Their faces are blends of some
intensity, which the recogniser reads near 0.5 differently from the offline rule (intensity > 0.5), so
the runs part; `--seeds` gives several participants and the summary compares live with offline over
them (`rig.experiment.live_offline`).

    earl gate --arms a,b,c,c-policy-bias --through 60 [--cap 5000] [--seed 0] [--parallel 2] [--out DIR]
    earl gate --arms non-social,c-policy-bias --population typical --seeds 0-7 --through 60
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import msgspec
from tqdm import tqdm

from rig.messages import PACED_OUTCOMES

EXACT = ("trial", "steps", "capped", "social_events", "env_reward")
# social_reward: a float32 learner's sum against a float64 one (after c's window it sums R_social(s') over
# hundreds of steps: relative differences of about 1e-5 were seen)
REWARD_TOLERANCE = 1e-4
POLL_S = 0.2
# numba's threading layer aborts the process when two threads launch its parallel kernels at once: the
# offline runs take turns (the live rigs, the slow part, still run side by side)
_OFFLINE_TURN = threading.Lock()
_STOPPING = threading.Event()  # Ctrl-C or SIGTERM: stop every rig and say so


class GateError(RuntimeError):
    """A gate that could not run (a rig that would not start or stalled), with what to look at."""


@dataclass(frozen=True)
class ArmResult:
    arm: str
    seed: int
    live: list[dict]
    offline: list[dict]
    differences: list[str]
    live_seconds: float
    paced_steps: int
    face_judged: int  # paced steps whose reaction was the move's own recognised frame

    @property
    def agrees(self) -> bool:
        return not self.differences


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def compare(live: list[dict], offline: list[dict], through: int) -> list[str]:
    """Every difference between the live and offline rows of trials 1..through (first ones first)."""
    out = []
    if len(live) < through or len(offline) < through:
        out.append(f"rows: live has {len(live)}, offline {len(offline)}, wanted {through}")
    for a, b in zip(live[:through], offline[:through]):
        diff = [f"{k} live {a[k]!r} offline {b[k]!r}" for k in EXACT if a[k] != b[k]]
        if abs(a["social_reward"] - b["social_reward"]) > REWARD_TOLERANCE * max(1.0, abs(b["social_reward"])):
            diff.append(f"social_reward live {a['social_reward']!r} offline {b['social_reward']!r}")
        if diff:
            out.append(f"trial {a['trial']}: " + "; ".join(diff))
    return out


def offline_rows(
    arm: str,
    *,
    settings_file: str | None,
    maze: str,
    seed: int,
    trials: int,
    cap: int,
    through: int,
    engine: str = "cpu",
    population: str | None = None,
    pace_seconds: float = 1.0,
) -> list[dict]:
    """Run 0 of `arm` under `seed` offline, as `earl reproduce` runs it: the scripted observer wired in (and
    participant 0 of `population` drawn with `seed` between it and the learner)."""
    from rig.agent.core import run_seed
    from rig.agent.runner import RunSpec
    from rig.settings import load_settings
    from rig.world.maze import load_maze
    from rig.world.scripted_observer import ScriptedObserver

    setting = load_settings(settings_file)[arm]
    loaded = load_maze(maze)
    specs = [RunSpec(setting, 0, run_seed(seed, 0))]
    if engine == "torch":
        from rig.agent.runner import BatchRunner

        runner = BatchRunner(
            loaded, specs, slots=1, trials=trials, cap=cap, observer=ScriptedObserver(loaded), horizon=through
        )
    else:
        from rig.agent.cpu_engine import CpuRunner
        from rig.participants import load_population

        people = [load_population(population).participant(0, seed)] if population else None
        runner = CpuRunner(
            loaded,
            specs,
            trials=trials,
            cap=cap,
            observer=ScriptedObserver(loaded),
            stop_after_trial=through,
            threads=1,
            participants=people,
            pace_seconds=pace_seconds,
        )
    records = []
    while not runner.finished:
        records += runner.advance(10_000)
    return [msgspec.structs.asdict(r) for r in sorted(records, key=lambda r: r.trial) if r.trial <= through]


def live_rows(
    arm: str,
    out: Path,
    *,
    settings_file: str | None,
    maze: str,
    seed: int,
    trials: int,
    cap: int,
    through: int,
    stall_s: float,
    extra: list[str],
    population: str | None = None,
) -> tuple[list[dict], float]:
    """Trials 1..through of a real rig's run of `arm` (frame per move), and how long they took."""
    port, rig_id = free_port(), f"gate{uuid.uuid4().hex[:8]}"
    here = out / f"{arm}-seed{seed}"
    sessions = here / "sessions"
    overrides = {
        "rig.rig_id": rig_id,
        "rig.connect": f"tcp/127.0.0.1:{port}",
        "router.listen": f"tcp/127.0.0.1:{port}",
        "rig.session_dir": str(sessions),
        "agent.setting": arm,
        "agent.pacing": "frame_per_move",
        "agent.maze": maze,
        "agent.seed": seed,
        "agent.trials": trials,
        "agent.cap": cap,
        "camera.source": "synthetic",
        "camera.synthetic_driver": "observer",
        "camera.calibration_dir": str(out / "calibration"),  # the built-in prototypes, nobody's calibration
        "camera.participant_population": population or "",
    }
    if settings_file is not None:
        overrides["agent.settings_file"] = settings_file
    flags = [a for key, value in overrides.items() for a in ("--set", f"{key}={json.dumps(value)}")]
    command = [
        sys.executable,
        "-m",
        "rig.cli",
        "up",
        "--headless",
        "--only",
        "camera,agent",
        "--log-dir",
        str(here / "logs"),
        *flags,
        *extra,
    ]
    up = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, start_new_session=True)
    started = time.monotonic()
    rows: list[dict] = []
    try:
        with tqdm(total=through, desc=f"live {arm}", unit="trial", leave=False) as bar:
            last_change = time.monotonic()
            while len(rows) < through:
                if _STOPPING.is_set():
                    raise GateError("interrupted (Ctrl-C or SIGTERM); the rig was stopped")
                if up.poll() is not None:
                    raise GateError(f"earl up for arm {arm} exited with {up.returncode}; logs in {here / 'logs'}")
                got = _read_rows(sessions)
                if len(got) > len(rows):
                    bar.update(min(len(got), through) - len(rows))
                    rows, last_change = got, time.monotonic()
                elif time.monotonic() - last_change > stall_s:
                    raise GateError(
                        f"arm {arm}: no trial finished for {stall_s:.0f} s after trial {len(rows)}; "
                        f"logs in {here / 'logs'}"
                    )
                time.sleep(POLL_S)
        return rows[:through], time.monotonic() - started
    finally:
        _stop(up)


def _read_rows(sessions: Path) -> list[dict]:
    files = list(sessions.glob("*/trials.jsonl"))
    if not files:
        return []
    rows = []
    for line in files[0].read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            break  # a line being written
    return rows


def _stop(up: subprocess.Popen) -> None:
    if up.poll() is None:
        os.killpg(up.pid, signal.SIGTERM)
        try:
            up.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)
            up.wait()


def run_arm(
    arm: str,
    out: Path,
    *,
    settings_file: str | None = None,
    maze: str = "reference",
    seed: int = 0,
    trials: int = 200,
    cap: int = 5000,
    through: int = 60,
    stall_s: float = 300.0,
    extra: list[str] | None = None,
    engine: str = "cpu",
    population: str | None = None,
) -> ArmResult:
    live, seconds = live_rows(
        arm,
        out,
        settings_file=settings_file,
        maze=maze,
        seed=seed,
        trials=trials,
        cap=cap,
        through=through,
        stall_s=stall_s,
        extra=extra or [],
        population=population,
    )
    with _OFFLINE_TURN:
        offline = offline_rows(
            arm,
            settings_file=settings_file,
            maze=maze,
            seed=seed,
            trials=trials,
            cap=cap,
            through=through,
            engine=engine,
            population=population,
        )
    paced = sum(sum(int(r.get(f"n_{o}", 0)) for o in PACED_OUTCOMES) for r in live)
    return ArmResult(
        arm,
        seed,
        live,
        offline,
        compare(live, offline, through),
        seconds,
        paced,
        sum(int(r.get("n_face", 0)) for r in live),
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="earl gate", description=__doc__.split("\n")[0])
    parser.add_argument(
        "--arms",
        default="a,b,c,c-policy-bias",
        metavar="A,B,...",
        help="settings to check (default a,b,c,c-policy-bias)",
    )
    parser.add_argument("--through", type=int, default=60, metavar="N", help="compare trials 1..N (default 60)")
    parser.add_argument(
        "--trials", type=int, default=200, metavar="N", help="trials of the run's schedules (default 200)"
    )
    parser.add_argument("--cap", type=int, default=5000, metavar="N", help="step cap per trial (default 5000)")
    parser.add_argument(
        "--seeds",
        type=seed_list,
        default=[0],
        metavar="A-B|A,B,...",
        help="base seeds; run 0 of each is compared (default 0)",
    )
    parser.add_argument(
        "--population",
        default=None,
        metavar="NAME|FILE",
        help="a virtual participant instead of the ideal observer, live and offline",
    )
    parser.add_argument("--maze", default="reference", metavar="NAME|FILE")
    parser.add_argument("--settings", default=None, metavar="FILE", help="settings file (default the shipped one)")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="where the rigs' sessions and logs go (default a temporary directory, kept)",
    )
    parser.add_argument(
        "--stall-seconds",
        type=float,
        default=300.0,
        metavar="S",
        help="give up on an arm when no trial finishes for this long (default 300)",
    )
    parser.add_argument(
        "--engine",
        choices=("cpu", "torch"),
        default="cpu",
        help="offline engine: cpu (earl reproduce's default) or torch (the live agent's own)",
    )
    parser.add_argument("--parallel", type=int, default=1, metavar="N", help="rigs at once (default 1)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="further config overrides for the rig (e.g. camera.synthetic_noise=1.0)",
    )
    return parser


def seed_list(text: str) -> list[int]:
    """'0-7' or '0,3,5' -> the seeds."""
    try:
        if "-" in text:
            first, last = (int(v) for v in text.split("-"))
            seeds = list(range(first, last + 1))
        else:
            seeds = [int(v) for v in text.split(",") if v]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected A-B or A,B,... of seeds >= 0") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected A-B or A,B,... of seeds >= 0")
    return seeds


def window_effects(results: list[ArmResult], settings: dict, through: int) -> list[str]:
    """Live against offline over the seeds (participants): for each social arm, its window's mean log steps,
    live minus offline per participant (Wilcoxon signed-rank), and its paired effect against the
    non-social arm (geometric mean ratio of steps, live and offline)."""
    import numpy as np
    from scipy.stats import wilcoxon

    def window_mean(rows: list[dict], first: int, last: int) -> float:
        return float(np.mean([np.log(r["steps"]) for r in rows if first <= r["trial"] <= last]))

    by_arm: dict[str, dict[int, ArmResult]] = {}
    for r in results:
        by_arm.setdefault(r.arm, {})[r.seed] = r
    baseline = next((a for a in by_arm if not settings[a].social), None)
    lines = []
    for arm, runs in by_arm.items():
        if not settings[arm].social:
            continue
        first, last = settings[arm].window[0], min(settings[arm].window[1], through)
        seeds = sorted(runs)
        live = np.array([window_mean(runs[k].live, first, last) for k in seeds])
        offline = np.array([window_mean(runs[k].offline, first, last) for k in seeds])
        same = sum(runs[k].agrees for k in seeds)
        p = wilcoxon(live, offline).pvalue if np.any(live != offline) else 1.0
        line = (
            f"{arm} trials {first}-{last}, {len(seeds)} participants ({same} with identical rows): mean log "
            f"steps live {live.mean():.3f}, offline {offline.mean():.3f}; live - offline "
            f"{(live - offline).mean():+.3f}, Wilcoxon signed-rank p = {p:.3f}"
        )
        if baseline is not None and set(seeds) <= set(by_arm[baseline]):
            base = by_arm[baseline]
            base_live = np.array([window_mean(base[k].live, first, last) for k in seeds])
            base_offline = np.array([window_mean(base[k].offline, first, last) for k in seeds])
            ratio_live, ratio_off = np.exp(np.mean(live - base_live)), np.exp(np.mean(offline - base_offline))
            line += f"; steps ratio to {baseline}: live {ratio_live:.3f}, offline {ratio_off:.3f}"
        lines.append(line)
    return lines


def _interrupt(signum, frame) -> None:
    _STOPPING.set()  # each rig's watcher sees it and stops its rig (live_rows' finally)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _interrupt)
    signal.signal(signal.SIGINT, _interrupt)
    from rig.config import ConfigError
    from rig.participants import load_population
    from rig.settings import load_settings

    try:
        settings = load_settings(args.settings)
        if args.population is not None:
            load_population(args.population)
    except ConfigError as e:
        print(f"earl gate: {e}", file=sys.stderr)
        return 2
    arms = [a for a in args.arms.split(",") if a]
    unknown = [a for a in arms if a not in settings]
    if unknown or not arms or args.through < 1 or args.through > args.trials:
        why = (
            f"--arms: unknown {', '.join(unknown)}; allowed: {', '.join(settings)}"
            if unknown or not arms
            else f"--through must be 1..--trials ({args.trials}), got {args.through}"
        )
        print(f"earl gate: {why}", file=sys.stderr)
        return 2
    out = args.out or Path(tempfile.mkdtemp(prefix="earl-gate-"))
    extra = [a for s in args.set for a in ("--set", s)]
    who = f"population {args.population}" if args.population else "the ideal observer"
    print(
        f"earl gate: {len(arms)} arm(s) x {len(args.seeds)} seed(s), {who}, through trial {args.through}, "
        f"cap {args.cap}; rigs in {out}"
    )

    def one(job: tuple[str, int]) -> ArmResult | GateError:
        arm, seed = job
        try:
            return run_arm(
                arm,
                out,
                settings_file=args.settings,
                maze=args.maze,
                seed=seed,
                trials=args.trials,
                cap=args.cap,
                through=args.through,
                stall_s=args.stall_seconds,
                extra=extra,
                engine=args.engine,
                population=args.population,
            )
        except GateError as e:
            return e

    jobs = [(arm, seed) for seed in args.seeds for arm in arms]
    with ThreadPoolExecutor(max(1, args.parallel)) as pool:
        results = list(pool.map(one, jobs))
    agree = True
    for (arm, seed), result in zip(jobs, results):
        if isinstance(result, GateError):
            print(f"{arm} seed {seed}: could not run: {result}")
            agree = False
            continue
        agree &= result.agrees
        events = sum(r["social_events"] for r in result.live)
        verdict = "EQUAL" if result.agrees else f"DIFFERENT ({len(result.differences)} trials)"
        print(
            f"{arm:<16} seed {seed:<3} {verdict:<22} live {result.live_seconds:6.1f} s  paced steps "
            f"{result.paced_steps}  judged by their own frame {result.face_judged}  social events {events}"
        )
        for line in result.differences[:3]:
            print(f"    {line}")
    done = [r for r in results if isinstance(r, ArmResult)]
    if args.population is not None and done:
        for line in window_effects(done, settings, args.through):
            print(line)
        return 0 if len(done) == len(jobs) else 1  # participants' blends part the runs: agreement is in distribution
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main())
