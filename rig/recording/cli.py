"""`earl replay SESSION_OR_FILE`, `earl export SESSION_OR_FILE --out DIR` and `earl recording check
SESSION_OR_FILE` (docs/recording.md).

SESSION_OR_FILE is a `recording-NNN.mcap` file, a session directory, or a session's name under
`rig.session_dir`; a session is read part after part.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from pathlib import Path

from rig.bus import Bus, BusError
from rig.config import ConfigError, RigConfig, add_config_arguments, load_config
from rig.logs import setup_logging
from rig.recording.export import export
from rig.recording.check import check_recording, report
from rig.recording.reader import RecordingError, read_metadata, read_recording, recording_parts
from rig.recording.replay import PROCESS, ReplayError, check_target, replay
from rig.service import StopSignals

log = logging.getLogger("earl.replay")


def _source_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "source",
        metavar="SESSION_OR_FILE",
        help="a recording-NNN.mcap, a session directory, or a session name under rig.session_dir",
    )
    add_config_arguments(parser)


def _load(args: argparse.Namespace, prog: str) -> tuple[RigConfig, list[Path]] | None:
    """The config and the recording's parts; None (after saying why) when either is wrong."""
    try:
        cfg = load_config(args.config, args.set)
        parts = recording_parts(args.source, cfg.rig.session_dir)
    except (ConfigError, RecordingError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return None
    setup_logging(cfg.rig.log_level)
    return cfg, parts


def replay_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="earl replay", description="publish a recording back onto the bus")
    _source_argument(parser)
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="playback speed: 2 = twice as fast, 0 = as fast as possible (default 1)",
    )
    parser.add_argument("--rig-id", help="publish as this rig (default: rig.rig_id)")
    args = parser.parse_args(argv)
    if args.speed < 0:
        print("earl replay: --speed must be >= 0", file=sys.stderr)
        return 2
    loaded = _load(args, "earl replay")
    if loaded is None:
        return 2
    cfg, parts = loaded
    stop = threading.Event()
    StopSignals(stop.set)  # SIGTERM / Ctrl-C end the replay between two messages
    try:
        bus = Bus.connect(cfg, process=PROCESS, rig_id=args.rig_id, log_to_bus=False)
    except BusError as e:
        print(f"earl replay: {e}", file=sys.stderr)
        return 1
    with bus:
        try:
            check_target(bus)
        except ReplayError as e:
            print(f"earl replay: {e}", file=sys.stderr)
            return 1
        meta = read_metadata(parts[0])
        log.info(
            "replaying session %s (rig %s, %d part(s)) onto rig %s at speed %s",
            meta.get("session", "?"),
            meta.get("rig_id", "?"),
            len(parts),
            bus.rig_id,
            args.speed,
        )
        sent = replay(bus, read_recording(args.source, cfg.rig.session_dir), speed=args.speed, stop=stop)
        log.info("replayed %d messages", sent)
    return 0


def export_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="earl export", description="write a recording as Parquet, one file per key")
    _source_argument(parser)
    parser.add_argument("--out", required=True, metavar="DIR", help="directory for the .parquet files")
    args = parser.parse_args(argv)
    loaded = _load(args, "earl export")
    if loaded is None:
        return 2
    cfg, parts = loaded
    counts = export(read_recording(args.source, cfg.rig.session_dir), args.out)
    for key, rows in sorted(counts.items()):
        print(f"{key:<20} {rows:>9} rows")
    return 0


def recording_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="earl recording", description="look into a session's recording")
    commands = parser.add_subparsers(dest="command", required=True)
    check = commands.add_parser(
        "check",
        help="counts per key, parts, torn tails, gaps, and whether every trial "
        "of the session's trials.jsonl is in the recording (exit 1 if one is not)",
    )
    _source_argument(check)
    args = parser.parse_args(argv)
    loaded = _load(args, "earl recording check")
    if loaded is None:
        return 2
    cfg, _parts = loaded
    result = check_recording(args.source, cfg.rig.session_dir)
    print("\n".join(report(result)))
    return 0 if result.ok else 1
