"""Checking what the device applied after `drive` (rig.head.random_poses) sent random poses (pty and URL tests)."""

from __future__ import annotations

from firmware_protocol.joints import JOINTS

N_JOINTS = len(JOINTS)


def is_subsequence(part, whole) -> bool:
    it = iter(whole)
    return all(any(x == y for y in it) for x in part)


def check_no_wrong_pose(emulator, sent, acked):
    applied = [(a.positions, a.duration_ms) for a in emulator.applied_poses() if a.source == "host"]
    assert is_subsequence(applied, sent), "a pose the host never sent (or out of order, or twice) was applied"
    assert is_subsequence(acked, applied), "an acknowledged pose was not applied"
    return applied
