"""A run to make (`RunSpec`) and its identity in checkpoints, shared by every engine (numpy only)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from rig.agent.variants import Variant
from rig.settings import Setting


@dataclass(frozen=True)
class RunSpec:
    """One run to make. `variant`, when set, overrides the runner's variant for this run (to compare
    variants within one batch)."""

    setting: Setting
    run: int
    seed: int
    variant: Variant | None = None


def _spec_key(spec: RunSpec) -> list:
    variant = dataclasses.asdict(spec.variant) if spec.variant is not None else None
    return [spec.setting.as_dict(), spec.run, spec.seed, variant]
