"""Publishing a recording back onto the bus with its timing, as if the session were live.

What the recording's subscribers got, they get again, in order and with the recorded gaps divided by
`speed` (0: as fast as possible). Every `agent/status` goes out with `replay=true`, and the replay holds
the liveliness token `alive/replay`, so nothing takes it for a live run: the live agent refuses to start
on a rig where a replay is playing, and a replay refuses a rig whose agent, camera, emotion or head is
live (those would act on replayed steps and faces). Commands (`cmd/*`) are not replayed: they were
addressed to the live processes. `agent/trial` and `agent/status` keep a history cache, as the agent's do,
so a dashboard that joins mid-replay gets the learning curve so far.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterable

from rig import messages
from rig.bus import Bus
from rig.messages import AgentStatus, MessageError
from rig.recording.channels import is_image
from rig.recording.reader import Recorded

log = logging.getLogger(__name__)

PROCESS = "replay"
LIVE_CONSUMERS = frozenset({"agent", "camera", "emotion", "head"})
HISTORY = {"agent/trial": 100_000, "agent/status": 1}  # as the live agent caches them


class ReplayError(RuntimeError):
    """A replay that must not start (a live rig on the target id)."""


def check_target(bus: Bus, timeout: float = 1.0) -> None:
    live = sorted(LIVE_CONSUMERS & bus.alive(timeout=timeout))
    if live:
        raise ReplayError(
            f"rig {bus.rig_id} is live ({', '.join(live)} running): a replay there would feed "
            f"them past steps and faces; replay onto another id, e.g. --rig-id {bus.rig_id}-replay"
        )


def replay_playing(bus: Bus, timeout: float = 1.0) -> bool:
    """Whether a replay holds `alive/replay` on this rig (the live agent asks before it starts)."""
    return bus.present(PROCESS, timeout=timeout)


def marked_as_replay(payload: bytes) -> bytes:
    try:
        status = messages.decode(payload, AgentStatus)
    except MessageError:
        return payload  # malformed then, malformed now: subscribers drop it as they did
    status.replay = True
    return messages.encode(status)


def replay(bus: Bus, recorded: Iterable[Recorded], *, speed: float = 1.0, stop: threading.Event | None = None) -> int:
    """Publish `recorded` on `bus`; returns how many messages went out (stops early when `stop` is set)."""
    stop = stop or threading.Event()
    first_ns: int | None = None  # the first message's log time, and when it was sent (paced replay)
    start = 0.0
    sent = 0
    for message in recorded:
        key = message.key
        if key.startswith("cmd/"):
            continue
        if speed > 0:
            if first_ns is None:
                first_ns, start = message.log_time_ns, time.monotonic()
            wait = start + (message.log_time_ns - first_ns) / 1e9 / speed - time.monotonic()
            if wait > 0 and stop.wait(wait):
                break
        elif stop.is_set():
            break
        if is_image(key):
            bus.publish_image(key, message.payload)
        else:
            payload = marked_as_replay(message.payload) if key == "agent/status" else message.payload
            bus.publisher(key, history=HISTORY.get(key, 0), block=True)  # the same options every time
            bus.publish_encoded(key, payload)
        sent += 1
    return sent
