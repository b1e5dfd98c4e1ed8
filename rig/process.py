"""Logging the same way in every process (`rig.service.run_service` calls it; so do the batch tools)."""

from __future__ import annotations

import logging
import sys

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def setup_logging(level: str) -> None:
    """Log lines to stderr (journald under systemd, `logs/<process>.log` under `earl up`)."""
    logging.basicConfig(level=level, stream=sys.stderr, format=LOG_FORMAT)

