"""The time a service reads, behind one small interface, so a test can own it.

Every service reads time through its bus (`bus.clock`): wall time for the `*_time` fields of its messages,
monotonic time for its intervals, and its timed waits. On the Zenoh bus that is `SYSTEM`, the machine's
clocks. A test of a service's own logic on the loopback bus can give the hub a `ManualClock` instead:
time then moves only when the test calls `advance()`, so a paced step, a status interval or the head's
command rate is decided by the test and not by how loaded the machine is.

    clock = ManualClock()
    hub = LoopbackHub(clock=clock)
    service = AgentService(cfg, hub.bus("agent"))   # its waits now end when the test advances the clock
    clock.advance(cfg.agent.pace_seconds)
"""

from __future__ import annotations

import itertools
import threading
import time

POLL_S = 0.005  # how often a wait on a manual clock looks at its event and at the time (real seconds)


class Clock:
    """The machine's clocks and plain waits."""

    def time(self) -> float:
        """Wall clock, Unix seconds (every `*_time` field)."""
        return time.time()

    def monotonic(self) -> float:
        """Seconds for intervals and deadlines."""
        return time.monotonic()

    def wait(self, event: threading.Event, seconds: float) -> bool:
        """Wait until `event` is set or `seconds` pass; whether it was set (as `Event.wait`)."""
        return event.wait(max(0.0, seconds))

    def wait_condition(self, condition: threading.Condition, seconds: float) -> None:
        """Wait on `condition` (held by the caller) for a notify or at most `seconds`. The caller loops on
        its own predicate and deadline (read from this clock), as with `Condition.wait`."""
        condition.wait(max(0.0, seconds))


SYSTEM = Clock()


class ManualClock(Clock):
    """A clock that moves only by `advance()`. Waits on it end when their event is set or the clock passes
    their deadline; they look every `POLL_S` real seconds, because an event set elsewhere cannot wake
    them otherwise. `wait_until_waiting()` tells a test that a service has reached a timed wait."""

    # monotonic time starts far from 0, as the machine's does (seconds since boot): a service that keeps
    # 0.0 for "never" sees its first interval as long over
    MONOTONIC_START = 1_000_000.0

    def __init__(self, start: float = 1_800_000_000.0) -> None:
        self._start = start
        self._elapsed = 0.0
        self._changed = threading.Condition()
        self._deadlines: dict[int, float] = {}  # id of a wait in progress -> its deadline (elapsed seconds)
        self._ids = itertools.count()

    def time(self) -> float:
        with self._changed:
            return self._start + self._elapsed

    def monotonic(self) -> float:
        with self._changed:
            return self.MONOTONIC_START + self._elapsed

    def advance(self, seconds: float) -> None:
        if seconds < 0:
            raise ValueError(f"a clock cannot go back ({seconds} s)")
        with self._changed:
            self._elapsed += seconds
            self._changed.notify_all()

    def wait_until_waiting(self, timeout: float = 30.0) -> float:
        """Once a thread waits on this clock for a time still to come, how long until the first such wait
        ends (so a test advances only after the service has set its deadline)."""
        with self._changed:
            if not self._changed.wait_for(self._pending, timeout):
                raise TimeoutError(f"no thread began a timed wait on the clock within {timeout:g} s")
            return min(d for d in self._deadlines.values() if d > self._elapsed) - self._elapsed

    def _pending(self) -> bool:
        return any(d > self._elapsed for d in self._deadlines.values())

    def wait(self, event: threading.Event, seconds: float) -> bool:
        with self._changed:
            wait_id, deadline = next(self._ids), self._elapsed + seconds
            self._deadlines[wait_id] = deadline
            self._changed.notify_all()
            try:
                while not event.is_set() and self._elapsed < deadline:
                    self._changed.wait(POLL_S)
                return event.is_set()
            finally:
                del self._deadlines[wait_id]

    def wait_condition(self, condition: threading.Condition, seconds: float) -> None:
        if seconds <= 0:
            return
        with self._changed:
            wait_id = next(self._ids)
            self._deadlines[wait_id] = self._elapsed + seconds
            self._changed.notify_all()
        try:
            condition.wait(POLL_S)  # the caller rereads this clock and its deadline after each slice
        finally:
            with self._changed:
                del self._deadlines[wait_id]
