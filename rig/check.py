"""`earl check`: the whole configuration, for every process, with every problem printed at once.

It loads the config (every section, every key, every value), then runs each process's own check
(`SERVICE.check` in its module: the maze, the settings file and setting, the learner variant, the emotion
model and its parameters, the camera's script, user and calibration, the router's credentials and users),
and that `rig.user`, if set, has its line in `rig.credentials_file`, which every process logs in with.
Exit 0: nothing wrong; 2: problems, one line each naming the key. `earl up` runs it first, in a child
process (so that `earl up` itself does not import torch or OpenCV), and starts nothing on a problem.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

from rig.bus import login
from rig.config import ConfigError, RigConfig, add_config_arguments, endpoint_port, load_config_problems
from rig.launch import PROCESSES, ProcessSpec, installed


def check_processes(cfg: RigConfig | None, specs: list[ProcessSpec]) -> tuple[dict[str, str | None], list[str]]:
    """name -> why its module does not import (None: it does); and every problem of the config."""
    imports: dict[str, str | None] = {}
    problems: list[str] = []
    for spec in specs:
        if not installed(spec):
            imports[spec.name] = "module not found"
            continue
        try:
            module = importlib.import_module(spec.module)
        except Exception as e:  # report any import failure as text
            imports[spec.name] = f"{type(e).__name__}: {e}"
            continue
        imports[spec.name] = None
        service = getattr(module, "SERVICE", None)
        if cfg is None or service is None or not spec.takes_config:
            continue
        for problem in service.check(cfg):
            if problem not in problems:  # one line per problem, however many processes find it
                problems.append(problem)
    return imports, problems


def check_login(cfg: RigConfig | None) -> list[str]:
    """Every process logs in as rig.user with its line of rig.credentials_file: with a file it cannot read,
    or one without that line, each would retry its login until it gave up, and be restarted."""
    if cfg is None or cfg.rig.user is None:
        return []
    try:
        login(cfg.rig.credentials_file, cfg.rig.user, key="config key rig.credentials_file")
    except ConfigError as e:
        return [str(e)]
    return []


def check_warnings(cfg: RigConfig | None) -> list[str]:
    """What works but may not give the data one expects (printed, never a reason to stop)."""
    from rig.agent.reactions import SHORTEST_ATTRIBUTABLE_PACE_S  # no science stack: messages only

    warnings = []
    if cfg is not None and cfg.agent.pacing == "realtime" and cfg.agent.pace_seconds < SHORTEST_ATTRIBUTABLE_PACE_S:
        warnings.append(
            f"config key agent.pace_seconds: {cfg.agent.pace_seconds} s is below "
            f"{SHORTEST_ATTRIBUTABLE_PACE_S} s, the shortest pace at which at least 99% of paced steps "
            "were judged by a reading of their own move on the development machine "
            "(bench/causal_loop.py; docs/design.md section 4.1); expect before_move and no_fresh_reading "
            "outcomes (counted per trial)"
        )
    return warnings


LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")


def check_endpoints(cfg: RigConfig | None) -> list[str]:
    """The rig's processes reach the router at rig.connect: on this machine that must be router.listen."""
    if cfg is None:
        return []
    connect, listen = cfg.rig.connect, cfg.router.listen
    host = connect.partition("/")[2].rpartition(":")[0]
    if host.startswith("127.") or host in LOOPBACK_HOSTS:
        if endpoint_port(connect) != endpoint_port(listen):
            return [
                f"config key rig.connect: {connect!r} does not reach router.listen {listen!r} (another "
                "port): the rig's processes would never find their router; give both the same port"
            ]
    return []


def check_session_dir(cfg: RigConfig | None) -> list[str]:
    """rig.session_dir must be (or become) a directory: every process keeps its lock file there."""
    if cfg is None:
        return []
    path = Path(cfg.rig.session_dir).expanduser()
    for parent in (path, *path.parents):
        if parent.exists():
            if not parent.is_dir():
                return [
                    f"config key rig.session_dir: {str(path)!r} is not allowed; {parent} is a file, not a directory"
                ]
            return []
    return []


def run_checks(config: str | None, overrides: list[str], specs: list[ProcessSpec]):
    """(which modules import, every problem, every warning)."""
    cfg, problems = load_config_problems(config, overrides)
    imports, more = check_processes(cfg, specs)
    more = check_login(cfg) + check_endpoints(cfg) + check_session_dir(cfg) + more
    return imports, problems + [p for p in more if p not in problems], check_warnings(cfg)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="earl check", description=__doc__.split("\n")[0])
    add_config_arguments(parser)
    parser.add_argument("--only", metavar="NAMES", help="comma-separated processes to check (default: all)")
    parser.add_argument("--json", action="store_true", help="one JSON object: imports and problems (earl up)")
    args = parser.parse_args(argv)
    names = set(args.only.split(",")) if args.only else None
    specs = [s for s in PROCESSES if names is None or s.name in names]
    imports, problems, warnings = run_checks(args.config, args.set, specs)
    if args.json:
        print(json.dumps({"imports": imports, "problems": problems, "warnings": warnings}))
        return 2 if problems else 0
    for warning in warnings:
        print(f"earl check: warning: {warning}", file=sys.stderr)
    for name, why in imports.items():
        if why is not None:
            print(f"earl check: {name} cannot run here: {why}", file=sys.stderr)
    for problem in problems:
        print(f"earl check: {problem}", file=sys.stderr)
    if problems:
        print(f"earl check: {len(problems)} problem(s)", file=sys.stderr)
        return 2
    print("earl check: the configuration is good for " + ", ".join(n for n, w in imports.items() if w is None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
