"""`earl sessions`: list the live runs' session directories; `check DIR` / `repair DIR` one of them.

The list says `running` only for the run this rig's agent is running now (it holds the agent's lock);
a run left unfinished by an agent that stopped or died is `interrupted (resumable)`.

`check` compares trials.csv, trials.jsonl and the checkpoint's trial records (what the agent also does
when it resumes a session) and prints every disagreement; exit 1 if there is any. `repair` makes both row
files hold exactly the checkpoint's trials (rows past it move to trials.superseded.jsonl, a torn last
line is dropped, a missing row is restored), the same repair the agent makes on resume.
"""

from __future__ import annotations

import argparse
import calendar
import shutil
import sys
import time
from pathlib import Path

from rig import checkpoint
from rig.agent.reactions import describe, totals
from rig.checkpoint import CheckpointError
from rig.config import ConfigError, RigConfig, add_config_arguments, load_config
from rig.owner import holder, lock_path
from rig.session import CHECKPOINT_KIND, Session


def open_session(path: str) -> Session:
    found = [s for s in Session.all_in(Path(path).expanduser().resolve().parent) if s.path.name == Path(path).name]
    if not found:
        raise ConfigError(f"{path} is not a session directory (no readable session.json)")
    return found[0]


def shown_states(sessions: list[Session], agent: dict | None) -> list[str]:
    """What each session is now. On disk `running` only means "not ended" (resumable): it is the run an
    agent is running only while this rig's agent holds its lock, and then only the newest such session
    written to since that agent started; every other one is an interrupted run that `start` resumes."""
    states = [s.state for s in sessions]
    live = None
    if agent is not None:
        since = _utc_seconds(agent.get("since"))
        candidates = [i for i, s in enumerate(sessions) if s.state == "running" and _touched(s) >= since - 1]
        live = candidates[-1] if candidates else None
    return [
        "running" if i == live else "interrupted (resumable)" if state == "running" else state
        for i, state in enumerate(states)
    ]


def _touched(session: Session) -> float:
    times = [p.stat().st_mtime for p in session.path.iterdir() if p.is_file()]
    return max(times, default=0.0)


def _utc_seconds(stamp: str | None) -> float:
    try:
        return calendar.timegm(time.strptime(stamp or "", "%Y-%m-%dT%H:%M:%SZ"))
    except ValueError:
        return 0.0


def checkpoint_records(session: Session, cfg: RigConfig) -> tuple[list[dict] | None, list[str], bool]:
    """The trial records of the checkpoint the agent would resume from, and what a resume would say of the
    files (the agent's own check, `rig.checkpoint_validation`): a fallback or a refusal is a problem; and
    whether the resume would fall back to the previous file."""
    from rig.agent.live import live_for_session  # the science stack only for check and repair
    from rig.checkpoint_validation import check_session_state
    from rig.settings import load_settings
    from rig.world.maze import MazeError, load_maze

    try:
        maze = load_maze(session.info.maze)
        settings = load_settings(cfg.agent.settings_file)
    except (MazeError, ConfigError) as e:
        return None, [f"cannot build this session's learner: {e}"], False
    if session.info.setting not in settings:
        return None, [f"setting {session.info.setting!r} is not in {cfg.agent.settings_file}"], False
    setting = settings[session.info.setting]

    def fits(state: dict) -> None:
        check_session_state(state, lambda: live_for_session(cfg, session.info, maze, setting))

    try:
        found = checkpoint.load_latest(session.checkpoint_path, CHECKPOINT_KIND, check=fits)
    except CheckpointError as e:
        return None, [f"a resume would refuse this session (no usable checkpoint): {e}"], False
    if found is None:
        return None, [], False
    state, skipped = found
    problems = (
        []
        if skipped is None
        else [f"a resume would fall back to {session.previous_checkpoint_path.name} (one trial older): {skipped}"]
    )
    return list(state["records"]), problems, skipped is not None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="earl sessions", description=__doc__.split("\n")[0])
    add_config_arguments(parser)
    parser.add_argument("action", nargs="?", choices=["list", "check", "repair"], default="list")
    parser.add_argument("dir", nargs="?", help="a session directory (check, repair)")
    args = parser.parse_args(argv)
    try:
        if args.action == "list":
            cfg = load_config(args.config, args.set)
            sessions = Session.all_in(cfg.rig.session_dir)
            if not sessions:
                print(f"no sessions under {Path(cfg.rig.session_dir).expanduser().resolve()}")
            agent = holder(lock_path(cfg, "agent"))
            for s, state in zip(sessions, shown_states(sessions, agent)):
                rows = s.read_trials()
                print(f"{state:<23} {len(rows):>4}/{s.info.trials:<4} trials  {s.path}  ({describe(totals(rows))})")
            return 0
        if not args.dir:
            parser.error(f"{args.action} needs a session directory")
        cfg = load_config(args.config, args.set)
        session = open_session(args.dir)
    except ConfigError as e:
        print(f"earl sessions: {e}", file=sys.stderr)
        return 2
    records, problems, falls_back = checkpoint_records(session, cfg)
    problems += session.verify(records)
    if args.action == "check":
        for p in problems:
            print(f"{session.path}: {p}")
        print(f"{session.path}: {'ok' if not problems else f'{len(problems)} problem(s)'}")
        return 1 if problems else 0
    has_checkpoint = session.checkpoint_path.exists() or session.previous_checkpoint_path.exists()
    if records is None and has_checkpoint:  # repair mends row files; it cannot make a checkpoint fit
        print(f"{session.path}: not repaired: {problems[0]}")
        return 1
    if falls_back and session.checkpoint_path.exists():
        moved = checkpoint.set_aside(session.checkpoint_path)  # what the agent's resume does with it
        shutil.copyfile(session.previous_checkpoint_path, session.checkpoint_path)
        print(f"{session.path}: the unusable checkpoint is kept as {moved.name}; the previous one is the newest")
    if records is None:
        records = session.read_trials()  # no checkpoint: the whole JSON lines are the reference
    session.reconcile_trials(records)
    left = session.verify(records)
    for p in left:
        print(f"{session.path}: still {p}")
    print(f"{session.path}: {'repaired' if problems and not left else 'ok' if not left else 'not repaired'}")
    return 1 if left else 0


if __name__ == "__main__":
    sys.exit(main())
