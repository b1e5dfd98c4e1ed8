"""systemd units: generated from the process table `earl up` uses, valid for systemd-analyze."""

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from rig.launch import PROCESSES, SYSTEMD_BIN, systemd_command, unit_files

ROOT = Path(__file__).resolve().parents[1]
UNITS = ROOT / "systemd"


def exec_start(text: str) -> list[str]:
    (line,) = [line for line in text.splitlines() if line.startswith("ExecStart=")]
    return line.removeprefix("ExecStart=").split()


def test_committed_units_are_the_generated_ones():
    expected = unit_files()
    committed = {p.name: p.read_text() for p in UNITS.iterdir() if p.suffix in (".service", ".target")}
    assert committed == expected, "systemd/ is out of date: run `python -m rig.launch --write-units systemd/`"


def test_exec_start_matches_the_table_and_names_real_console_scripts():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    for spec in PROCESSES:
        assert scripts[spec.script] == spec.entry  # the table and pyproject agree
        if spec.foreground:
            assert not (UNITS / spec.unit).exists()
            continue
        argv = exec_start((UNITS / spec.unit).read_text())
        assert argv == systemd_command(spec)
        assert argv[0] == f"{SYSTEMD_BIN}/{spec.script}"


def test_target_groups_every_unit_and_units_restart_on_failure():
    target = (UNITS / "earl-rig.target").read_text()
    for spec in PROCESSES:
        if spec.foreground:
            continue
        text = (UNITS / spec.unit).read_text()
        assert spec.unit in target
        for line in (
            "Restart=on-failure",
            "User=earl",
            "NoNewPrivileges=yes",
            "ProtectSystem=strict",
            "PartOf=earl-rig.target",
            "WantedBy=earl-rig.target",
        ):
            assert line in text.splitlines(), f"{spec.unit}: missing {line}"
    assert "SupplementaryGroups=video" in (UNITS / "earl-camera.service").read_text()
    assert "SupplementaryGroups=dialout" in (UNITS / "earl-head.service").read_text()
    for name in ("earl-head.service", "earl-head-emulator.service"):
        assert "PrivateTmp=no" in (UNITS / name).read_text()  # both see /tmp/earl-<rig_id>-head
    assert "ReadWritePaths=/var/lib/earl" in (UNITS / "earl-agent.service").read_text()


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_systemd_analyze_verify(tmp_path):
    # verify wants each ExecStart binary to exist: point the units at this venv's console scripts
    venv_bin = str(Path(sys.executable).parent)
    for path in UNITS.iterdir():
        (tmp_path / path.name).write_text(path.read_text().replace(SYSTEMD_BIN, venv_bin))
    for spec in PROCESSES:
        assert spec.foreground or (Path(venv_bin) / spec.script).exists(), f"{spec.script} is not installed"
    units = sorted(str(p) for p in tmp_path.iterdir())
    out = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", *units], capture_output=True, text=True, timeout=120, cwd=tmp_path
    )
    assert out.returncode == 0, out.stdout + out.stderr
    problems = [line for line in (out.stdout + out.stderr).splitlines() if "earl-" in line]
    assert not problems, "\n".join(problems)
