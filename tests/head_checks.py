"""Driving a head link with random poses and checking what the device applied (pty and URL tests)."""

from __future__ import annotations

import random

from firmware_protocol.codec import SetPose
from rig.head.link import HeadLink, HeadLinkError

N_JOINTS = 6


def random_pose(rng: random.Random) -> tuple[int, ...]:
    return tuple(rng.randint(-1000, 1000) for _ in range(N_JOINTS))


def drive(link: HeadLink, count: int, seed: int = 0):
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


def is_subsequence(part, whole) -> bool:
    it = iter(whole)
    return all(any(x == y for y in it) for x in part)


def check_no_wrong_pose(emulator, sent, acked):
    applied = [(a.positions, a.duration_ms) for a in emulator.applied_poses() if a.source == "host"]
    assert is_subsequence(applied, sent), "a pose the host never sent (or out of order, or twice) was applied"
    assert is_subsequence(acked, applied), "an acknowledged pose was not applied"
    return applied
