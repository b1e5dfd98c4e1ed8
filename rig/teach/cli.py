"""`earl teach CHECKPOINT`: the teaching loop on this machine, a trained parent teaching this rig's agent
(docs/teaching.md). It is `earl up --teacher CHECKPOINT` with the child's camera on the parent's head:

    camera.source = "head", camera.user = "head" (calibrate once: `earl calibrate --user head --auto
    --set camera.source=head`), agent.pacing = "frame_per_move" (unless --realtime), head.state_hz = 50
    (the camera waits for the head to reach each reaction), dashboard.expected_processes without the
    child's emotion process (which the loop does not run) and with the teacher

`--wire` runs the control arm instead: the parent's valence straight to the agent, no head, no camera.
Every other option (--headless, --config, --set, --log-dir, --only) is passed to `earl up`.
"""

from __future__ import annotations

import argparse
import sys

from rig import up


def up_arguments(checkpoint: str, *, wire: bool = False, realtime: bool = False) -> list[str]:
    """The `earl up` arguments of a teaching loop (before the user's own, which override them)."""
    sets = [
        f"teacher.channel={'wire' if wire else 'face'}",
        f"dashboard.expected_processes={['agent', 'teacher'] if wire else ['agent', 'camera', 'teacher', 'head']}",
    ]
    if not wire:
        sets += ["camera.source=head", "camera.user=head", "head.state_hz=50"]
    if not realtime:
        sets.append("agent.pacing=frame_per_move")
    return ["--teacher", checkpoint, *(a for s in sets for a in ("--set", s))]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="earl teach",
        description=__doc__.split("\n\n")[0],
        epilog="other options go to earl up (see earl up --help)",
    )
    parser.add_argument("checkpoint", help="the parent: a finished run's session directory or checkpoint")
    parser.add_argument("--wire", action="store_true", help="the control arm: valence as a number, no head/camera")
    parser.add_argument("--realtime", action="store_true", help="agent.pacing = realtime instead of frame_per_move")
    args, rest = parser.parse_known_args(argv)
    return up.main([*up_arguments(args.checkpoint, wire=args.wire, realtime=args.realtime), *rest])


if __name__ == "__main__":
    sys.exit(main())
