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


def torch_engine_refusal(setting: Setting) -> str | None:
    """Why the torch engine cannot run `setting`, and so neither the live agent (it runs that engine for
    torch checkpoints and CUDA); None when it can."""
    if setting.feedback == "credit":
        return (
            f'setting {setting.name!r}: feedback "credit" runs in earl reproduce on the CPU engine only '
            "(--engine cpu); the torch engine does not implement its credit assignment, and the live agent "
            "does not offer it yet"
        )
    return None
