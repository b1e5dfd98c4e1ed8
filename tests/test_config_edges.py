"""Config edge cases, as real commands: exit 2, one line naming the key or file, no traceback, nothing started.

Before: `--config /bin/true` and rig.session_dir under a regular file gave tracebacks, a binary settings file
a traceback fragment without its key, and `earl check` passed agent.device = "cuda" on a CPU-only torch
(which then crash-looped) and rig.connect ports that cannot exist or miss router.listen."""

import subprocess
import sys

import pytest
import torch


def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def regular_file(tmp_path):
    path = tmp_path / "file"
    path.write_text("not a directory")
    return path


@pytest.fixture
def binary_file(tmp_path):
    path = tmp_path / "binary.toml"
    path.write_bytes(open(sys.executable, "rb").read(400))
    return path


CASES = {
    "config file is a binary": (["--config", sys.executable], str(sys.executable)),
    "session_dir under a file": (["--set", "rig.session_dir={file}/sessions"], "rig.session_dir"),
    "binary settings file": (["--set", "agent.settings_file={binary}"], "agent.settings_file"),
    "impossible port": (["--set", "rig.connect=tcp/127.0.0.1:99999"], "rig.connect"),
    "port without router": (["--set", "rig.connect=tcp/127.0.0.1:7001"], "rig.connect"),
    "settings file with a path as a name": (["--set", "agent.settings_file={slashed}"], "agent.settings_file"),
}
if not torch.cuda.is_available():
    CASES["cuda on a CPU-only torch"] = (["--set", "agent.device=cuda"], "agent.device")


@pytest.mark.parametrize("case", sorted(CASES))
def test_earl_check_names_the_key_in_one_line(case, regular_file, binary_file, tmp_path):
    slashed = tmp_path / "slashed.toml"
    slashed.write_text('["../escape"]\nmagnitude = 1.0\n')
    flags, named = CASES[case]
    flags = [f.format(file=regular_file, binary=binary_file, slashed=slashed) for f in flags]
    done = run("rig.cli", "check", *flags)
    assert done.returncode == 2, done.stderr
    lines = [line for line in done.stderr.splitlines() if not line.endswith("problem(s)")]
    assert len(lines) == 1 and named in lines[0], done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize(
    "case",
    ["config file is a binary", "binary settings file", "impossible port", "session_dir under a file"]
    + (["cuda on a CPU-only torch"] if not torch.cuda.is_available() else []),
)
def test_the_agent_refuses_to_start_with_one_line(case, regular_file, binary_file, tmp_path):
    flags, named = CASES[case]
    flags = [f.format(file=regular_file, binary=binary_file) for f in flags]
    done = run("processes.agent", *flags)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr and named in done.stderr, done.stderr
    assert "agent up" not in done.stderr  # nothing started
