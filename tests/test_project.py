"""Project-level promises: the README's two commands, CI calling the test one, the `earl` dispatcher."""

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from rig import cli

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    blocks = re.findall(r"```bash\n(.*?)\n```", (ROOT / "README.md").read_text(), re.S)
    return [b.strip() for b in blocks[:2]]


def test_readme_opens_with_two_commands_and_ci_runs_the_test_one():
    run, test = readme_commands()
    assert "pip install" in run and ".venv/bin/earl" in run
    assert "pytest" in test
    ci = (ROOT / ".ci" / "run").read_text()
    assert test in ci.splitlines()


def test_every_console_script_points_at_a_main():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    for name, target in scripts.items():
        module, func = target.split(":")
        path = ROOT / (module.replace(".", "/") + ".py")
        assert path.is_file(), f"console script {name} -> {target}: no {path}"
        assert f"def {func}(" in path.read_text(), f"console script {name}: {path} has no {func}()"


def test_every_earl_command_points_at_a_real_function():
    for name, (target, _) in cli.COMMANDS.items():
        module, func = target.split(":")
        path = ROOT / (module.replace(".", "/") + ".py")
        assert path.is_file(), f"earl {name} -> {target}: no {path}"
        assert f"def {func}(" in path.read_text(), f"earl {name}: {path} has no {func}()"


def test_earl_without_command_prints_usage_and_fails():
    proc = subprocess.run([sys.executable, "-m", "rig.cli"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "reproduce" in proc.stdout and "usage" in proc.stdout


def test_unknown_earl_command_is_refused(capsys):
    assert cli.main(["frobnicate"]) == 2
    assert "unknown command 'frobnicate'" in capsys.readouterr().err


def test_constraints_pin_the_cpu_torch():
    lines = (ROOT / "constraints.txt").read_text().splitlines()
    assert "torch==2.13.0" in lines
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    assert "torch==2.13.0" in deps
    pinned = {line.split("==")[0].lower() for line in lines if "==" in line}
    for dep in deps:
        name = re.split(r"[<>=!~ \[]", dep, 1)[0].lower()
        assert name in pinned, f"{name} is a dependency but not pinned in constraints.txt"


@pytest.mark.parametrize("override, message", [
    ("agent.pace_seconds=-1", "agent.pace_seconds"),
    ("camera.source=usb", "camera.source"),
    ("agent.nope=1", "unknown config key agent.nope"),
    ("nosection.key=1", "unknown config section"),
])
def test_bad_config_names_the_key(override, message):
    from rig.config import ConfigError, load_config
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_config(overrides=[override])
