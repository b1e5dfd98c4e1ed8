"""Random poses driven through a `HeadLink`: the load of the head's link tests and of bench/head.py."""

from __future__ import annotations

import random

from firmware_protocol.codec import SetPose
from firmware_protocol.joints import JOINTS
from rig.head.link import HeadLink, HeadLinkError


def random_pose(rng: random.Random) -> tuple[int, ...]:
    """Thousandths per joint, anywhere in -1000..1000 (every joint's full range)."""
    return tuple(rng.randint(-1000, 1000) for _ in JOINTS)


def drive(link: HeadLink, count: int, seed: int = 0) -> tuple[list, list]:
    """Send `count` random poses; return (sent, acked) as lists of (positions, duration_ms)."""
    rng = random.Random(seed)
    sent, acked = [], []
    for _ in range(count):
        command = (random_pose(rng), rng.randint(0, 500))
        sent.append(command)
        try:
            link.request(SetPose(*command))
            acked.append(command)
        except HeadLinkError:
            pass  # counted in link.stats.failed
    return sent, acked
