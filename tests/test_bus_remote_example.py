"""examples/remote_learning_curve.py against a real secured router, and the bus docs being current."""

import ast
import runpy
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from processes.router import RouterService
from rig import docgen
from rig.bus import Bus
from rig.config import build_config
from rig.experiment.analysis import moving_average
from rig.messages import AgentTrial, encode
from tests.conftest import free_port

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "remote_learning_curve.py"

RUNNER = """
import runpy, sys
sys.argv = [sys.argv[1], *sys.argv[2:]]
try:
    runpy.run_path(sys.argv[0], run_name="__main__")
except SystemExit as e:
    code = e.code
else:
    code = 0
ours = sorted(m for m in sys.modules if m.split(".")[0] in ("rig", "processes", "firmware_protocol"))
print("PROJECT-MODULES", ours, flush=True)
sys.exit(code)
"""


def trial(n: int) -> AgentTrial:
    return AgentTrial(
        session="s1",
        setting="b",
        run=0,
        trial=n,
        steps=1000 - 10 * n,
        capped=False,
        env_reward=10.0,
        social_reward=0.0,
        social_events=0,
    )


def test_example_imports_only_zenoh_and_the_standard_library():
    tree = ast.parse(EXAMPLE.read_text())
    roots = {
        alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names
    }
    roots |= {node.module.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module}
    assert roots - set(sys.stdlib_module_names) == {"zenoh", "matplotlib"}  # matplotlib only for --plot


def test_example_smooths_as_the_analysis_does():
    example_average = runpy.run_path(str(EXAMPLE))["moving_average"]  # not __main__: defines, runs nothing
    values = np.random.default_rng(0).uniform(50, 5000, 40)
    values[[0, 4, 5, 17, 39]] = np.nan  # trials that have not arrived
    for arrived in (values[:12], values):  # part of a run, as live, and all of it
        steps = {trial: v for trial, v in enumerate(arrived, start=1) if not np.isnan(v)}
        expected = moving_average(arrived)
        assert [example_average(steps, t) for t in steps] == pytest.approx([expected[t - 1] for t in steps])


def test_remote_learning_curve_as_a_readonly_user(tmp_path):
    credentials = tmp_path / "users.txt"
    credentials.write_text("rig:pw-rig\nanalyst:pw-analyst\n")
    local, remote = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    cfg = build_config(
        {
            "rig": {"rig_id": "ex", "connect": local},
            "router": {"listen": local, "remote_listen": remote, "credentials_file": str(credentials)},
        }
    )
    router = RouterService(cfg)
    router.start()
    agent = Bus.connect(local, process="agent", rig_id="ex", user="rig", password="pw-rig", log_to_bus=False)
    try:
        publisher = agent.publisher("agent/trial", history=200)
        for n in range(1, 9):  # finished before the analyst connects: must come from the history cache
            publisher.put(encode(trial(n)))
        script = subprocess.Popen(
            [
                sys.executable,
                "-c",
                RUNNER,
                str(EXAMPLE),
                "--connect",
                remote,
                "--rig-id",
                "ex",
                "--user",
                "analyst",
                "--credentials",
                str(credentials),
                "--count",
                "10",
                "--timeout",
                "60",
                "--plot",
                str(tmp_path / "curve.png"),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=tmp_path,
        )
        publisher.put(encode(trial(9)))  # two more trials while it runs, half a second apart as a rig's come
        time.sleep(0.5)
        publisher.put(encode(trial(10)))
        out, err = script.communicate(timeout=60)
    finally:
        agent.close()
        router.close()
    assert script.returncode == 0, err
    rows = [line.split("\t") for line in out.splitlines()[1:] if not line.startswith("PROJECT-MODULES")]
    assert [int(r[1]) for r in rows] == list(range(1, 11))
    assert [int(r[2]) for r in rows] == [1000 - 10 * n for n in range(1, 11)]
    assert float(rows[-1][3]) == sum(1000 - 10 * n for n in range(7, 11)) / 4  # centred: trials 7-10 so far
    assert "PROJECT-MODULES []" in out  # nothing of this project was imported
    assert (tmp_path / "curve.png").stat().st_size > 1000


def test_the_old_password_file_flag_says_what_replaced_it(tmp_path):
    (tmp_path / "pw.txt").write_text("pw-analyst\n")
    out = subprocess.run(
        [sys.executable, str(EXAMPLE), "--user", "analyst", "--password-file", str(tmp_path / "pw.txt")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "--credentials FILE with user:password lines" in out.stderr, out.stderr


def test_generated_docs_are_current():
    assert (ROOT / "docs" / "bus.md").read_text() == docgen.bus_markdown(), (
        "docs/bus.md is out of date: run `python -m rig.docgen`"
    )
    assert (ROOT / "docs" / "config.md").read_text() == docgen.config_markdown(), (
        "docs/config.md is out of date: run `python -m rig.docgen`"
    )


def test_bus_doc_lists_every_key_and_schema():
    text = (ROOT / "docs" / "bus.md").read_text()
    from rig import messages

    for key, kind in messages.KEYS.items():
        assert f"`{key}`" in text and messages.schema_of(kind) in text
