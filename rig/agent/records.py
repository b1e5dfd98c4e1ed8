"""The per-trial record every engine produces (re-exported by `rig.agent.runner`)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TrialRecord:
    """One finished trial of one run. `trial` is numbered from 1. `social_reward` is the total social
    reward added to the learning reward (r_human in the window; R_social(s') after it in setting c);
    `social_events` counts the steps where a non-zero r_human was applied."""

    setting: str
    run: int
    trial: int
    steps: int
    capped: bool
    env_reward: float
    social_reward: float
    social_events: int
