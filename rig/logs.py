"""One logging setup for every entry point: the rig's processes (`rig.service.run_service`), `earl` commands
that log while they work (reproduce, plan, gate, recording), the head emulator."""

from __future__ import annotations

import logging
import sys

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def setup_logging(level: str | int = "INFO") -> None:
    """Log lines to stderr (journald under systemd, `logs/<process>.log` under `earl up`, the terminal for a
    command)."""
    logging.basicConfig(level=level, stream=sys.stderr, format=LOG_FORMAT)
