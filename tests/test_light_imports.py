"""What a module loads, from a fresh interpreter: the numpy-only paths load no torch and no scipy, and the
batch tools' CPU path no torch, scipy.stats or matplotlib until they are used (issue 25, 26: torch takes
seconds to import, scipy.stats most of one)."""

import json
import subprocess
import sys

import pytest

HEAVY = ("torch", "scipy", "scipy.stats", "matplotlib")


def loaded_after(statement: str) -> set[str]:
    """Which of HEAVY are in sys.modules after running `statement` in a new interpreter."""
    code = f"import json, sys\n{statement}\nprint(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize(
    "module",
    [
        "rig.world.gym_env",
        "rig.agent.reference",
        "processes.dashboard",
        "processes.camera",
        "processes.agent",  # the live agent runs the CPU kernel: torch only for torch checkpoints and CUDA
        "processes.emotion",
        "processes.head",
        "processes.recorder",
        "processes.teacher",  # the parent's value net is numpy
    ],
)
def test_numpy_only_paths_load_no_torch_or_scipy(module):
    assert loaded_after(f"import {module}") == set()


def test_the_cpu_engine_and_reproduce_load_no_torch_scipy_stats_or_matplotlib():
    # numba itself imports the scipy package when it is installed (for its linear algebra), not scipy.stats
    assert loaded_after("import rig.experiment.reproduce, rig.agent.cpu_engine, rig.world.scripted_observer") <= {
        "scipy"
    }


def test_the_cli_help_loads_nothing_heavy():
    assert loaded_after("from rig import cli\ncli.usage()") == set()
