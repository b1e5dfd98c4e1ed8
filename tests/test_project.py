"""Project-level promises: the README's two commands, CI calling the test one, the `earl` dispatcher."""

import os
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
    for command in (run, test):  # a first install takes minutes and gigabytes: it says so before it starts
        assert command.startswith('echo "installing: 2 to 5 minutes and about 2 GB'), command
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


def _returns_zero(argv) -> int:
    return 0


def test_only_the_program_freezes_the_collector_for_a_fast_exit(monkeypatch):
    """`earl reproduce` as a process skips the exit's collection; called with argv (tests, other
    programs), the caller's collector is left alone."""
    import gc

    monkeypatch.setitem(cli.COMMANDS, "reproduce", ("tests.test_project:_returns_zero", ""))
    assert "reproduce" in cli.FAST_EXIT
    try:
        assert cli.main(["reproduce"]) == 0 and gc.get_freeze_count() == 0
        monkeypatch.setattr(sys, "argv", ["earl", "reproduce"])
        assert cli.main() == 0 and gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()


def normalised(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def test_dependencies_are_ranges_and_constraints_pin_each_one():
    lines = (ROOT / "constraints.txt").read_text().splitlines()
    assert "torch==2.13.0" in lines  # the CPU build the suite is run with
    pinned = {normalised(line.split("==")[0]) for line in lines if "==" in line}
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    for dep in project["dependencies"] + [d for extra in project["optional-dependencies"].values() for d in extra]:
        name = normalised(re.split(r"[<>=!~ \[]", dep, maxsplit=1)[0])
        assert "==" not in dep, f"{dep}: pyproject takes a range, the exact pin belongs in constraints.txt"
        assert name in pinned, f"{name} is a dependency but not pinned in constraints.txt"


def test_no_other_installed_distribution_claims_our_top_level_names():
    # `processes` and `firmware_protocol` are generic import names (the directories are fixed by the
    # developers' guide); a dependency that brought a package of the same name would shadow ours unseen.
    import importlib.metadata

    claims = importlib.metadata.packages_distributions()
    for name in ("rig", "processes", "firmware_protocol"):
        assert set(claims.get(name, [])) == {"earl-rig"}, f"top-level {name!r} is also installed by {claims[name]}"


def test_package_data_names_only_files_that_exist():
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    for package, patterns in globs.items():
        for pattern in patterns:
            assert list((ROOT / package).glob(pattern)), f"package data {package}/{pattern} matches nothing"


@pytest.mark.parametrize(
    "override, message",
    [
        ("agent.pace_seconds=-1", "agent.pace_seconds"),
        ("camera.source=usb", "camera.source"),
        ("agent.nope=1", "unknown config key agent.nope"),
        ("nosection.key=1", "unknown config section"),
    ],
)
def test_bad_config_names_the_key(override, message):
    from rig.config import ConfigError, load_config

    with pytest.raises(ConfigError, match=re.escape(message)):
        load_config(overrides=[override])


def test_bench_scripts_import_the_installed_package_from_any_directory(tmp_path):
    # One interpreter loads every script as a module (its main() not run), from a directory that is not
    # the repository and without PYTHONPATH: what `.venv/bin/python bench/<name>.py` needs.
    scripts = sorted(str(p) for p in (ROOT / "bench").glob("*.py"))
    load = (
        "import importlib.util, sys\n"
        "sys.path.insert(0, sys.argv[1].rsplit('/', 1)[0])\n"  # as for a script: its own folder first
        "for path in sys.argv[1:]:\n"
        "    spec = importlib.util.spec_from_file_location('bench_script', path)\n"
        "    module = sys.modules['bench_script'] = importlib.util.module_from_spec(spec)\n"  # as a run script is
        "    spec.loader.exec_module(module)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    done = subprocess.run(
        [sys.executable, "-c", load, *scripts], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180
    )
    assert done.returncode == 0, done.stderr
