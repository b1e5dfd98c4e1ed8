"""What every process's `main()` does the same way: logging to stderr, stopping on SIGTERM/SIGINT."""

from __future__ import annotations

import logging
import signal
import sys
import threading
from collections.abc import Callable

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def setup_logging(level: str) -> None:
    """Log lines to stderr (journald under systemd, `logs/<process>.log` under `earl up`)."""
    logging.basicConfig(level=level, stream=sys.stderr, format=LOG_FORMAT)


def on_stop_signals(callback: Callable[[], None]) -> None:
    """Call `callback()` on SIGTERM (systemd, `earl up`) and SIGINT (Ctrl-C)."""
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: callback())


def stop_event() -> threading.Event:
    """An event that SIGTERM or SIGINT sets: the service loop waits on it."""
    stop = threading.Event()
    on_stop_signals(stop.set)
    return stop
