"""Train a parent for the teaching loop: one non-social LiveRun on agent.maze, saved when it has finished.

    .venv/bin/python bench/teach_parent.py --out parent.bin --trials 200 --seed 7

(docs/teaching.md; on the 2-core development machine 200 trials took about 3 minutes.)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from rig.agent.live import LiveRun
from rig.config import load_config
from rig.settings import Setting
from rig.world.maze import load_maze


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args(argv)
    cfg = load_config(None, [])
    run = LiveRun(
        load_maze(cfg.agent.maze), Setting(name="non-social", magnitude=0.0), trials=args.trials, seed=args.seed
    )
    started = time.monotonic()
    while not run.finished:
        run.act()
        record = run.learn().trial_record
        if record is not None and record.trial % 20 == 0:
            print(f"trial {record.trial}: {record.steps} steps ({time.monotonic() - started:.0f} s)", flush=True)
    run.save(args.out)
    print(f"saved {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
