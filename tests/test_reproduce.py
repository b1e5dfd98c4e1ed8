"""`earl reproduce` end to end at a tiny size: outputs, refusals, and resuming after a crash or Ctrl-C."""

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import torch

from rig import checkpoint
from rig.agent.variants import VARIANTS
from rig.experiment.reproduce import CHECKPOINT_KIND, INTERRUPTED, Reproduction, build_parser, main, protocol_from_args
from tests.conftest import wait_for

ROOT = Path(__file__).resolve().parents[1]

# Windows early enough for a 6-trial run: every window (before, during, after) exists in each setting.
TINY_SETTINGS = """
[non-social]
[a]
magnitude = 0.5
window = [2, 3]
[b]
magnitude = 2.0
window = [3, 3]
[c]
magnitude = 2.0
window = [2, 4]
learns_social_model = true
"""


@pytest.fixture(scope="module")
def settings_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("settings") / "tiny.toml"
    path.write_text(TINY_SETTINGS)
    return path


def tiny_args(out: Path, settings_file: Path, *extra: str) -> list[str]:
    return [
        "--out",
        str(out),
        "--runs",
        "3",
        "--social-runs",
        "2",
        "--trials",
        "6",
        "--cap",
        "150",
        "--slots",
        "4",
        "--seed",
        "5",
        "--settings",
        str(settings_file),
        "--no-progress",
        *extra,
    ]


def rows(out: Path) -> list[tuple]:
    with open(out / "trials.csv") as f:
        return [tuple(r.values()) for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory, settings_file) -> Path:
    """An uninterrupted run: the rows every resumed run must reproduce."""
    out = tmp_path_factory.mktemp("reference") / "out"
    assert main(tiny_args(out, settings_file)) == 0
    return out


def test_uninterrupted_run_writes_every_row_once_and_all_outputs(reference):
    got = rows(reference)
    keys = [(r[0], r[1], r[2]) for r in got]
    assert len(keys) == len(set(keys)) == (3 + 3 * 2) * 6
    assert {k[0] for k in keys} == {"non-social", "a", "b", "c"}
    table = pq.read_table(reference / "trials.parquet")
    assert table.num_rows == len(got)
    assert sorted(table.column("steps").to_pylist()) == sorted(int(r[3]) for r in got)
    assert all(1 <= int(r[3]) <= 150 for r in got)
    assert all((r[4] == "true") == (int(r[3]) == 150 and float(r[5]) == 0.0) for r in got)
    summary = json.loads((reference / "summary.json").read_text())
    assert summary["observer"].startswith("scripted")
    assert (summary["seed"], summary["runs"], summary["social_runs"], summary["trials"]) == (5, 3, 2, 6)
    assert summary["arms"]["c"]["windows"]["after"]["trials"] == [5, 6]
    assert summary["timing"]["agent_steps"] == sum(int(r[3]) for r in got)
    # "default" is an alias: what it stood for is written out
    switches = VARIANTS["default"].switches()
    assert summary["variant"] == "default" and summary["variant_switches"] == switches
    assert json.loads((reference / "manifest.json").read_text())["protocol"]["variant_switches"] == switches
    text = (reference / "summary.md").read_text()
    assert "scripted" in text and f"| variant switches | `compensation={switches['compensation']}, " in text
    assert (reference / "figure2.png").stat().st_size > 10_000


def test_social_runs_share_the_non_social_runs_until_their_window(reference):
    # Common random numbers: run k of setting a equals non-social run k before a's window (trial 2).
    by_key = {(r[0], r[1], r[2]): r[3:] for r in rows(reference)}
    for run in ("0", "1"):
        assert by_key[("a", run, "1")][:1] == by_key[("non-social", run, "1")][:1]


def test_social_events_happen_only_inside_the_window(reference):
    windows = {"non-social": (0, -1), "a": (2, 3), "b": (3, 3), "c": (2, 4)}
    for setting, _run, trial, *_, events in rows(reference):
        first, last = windows[setting]
        if not first <= int(trial) <= last:
            assert int(events) == 0


def test_resume_after_a_crash_reproduces_the_same_rows(tmp_path, settings_file, reference):
    out = tmp_path / "crashed"
    args = build_parser().parse_args(tiny_args(out, settings_file))
    protocol, maze, settings = protocol_from_args(args)

    def crash(rows_written: int) -> None:
        if rows_written >= 12:  # rows are on disk, the checkpoint after them is not
            raise RuntimeError("injected crash")

    first = Reproduction(out, protocol, maze, settings, checkpoint_seconds=0.01, progress=False, on_rows=crash)
    with pytest.raises(RuntimeError, match="injected crash"):
        first.run()
    assert 12 <= len(rows(out)) < len(rows(reference))
    assert not (out / "summary.json").exists()
    # The crash came after rows were written but before the checkpoint that would cover them: the rerun
    # must cut those rows and compute them again, not keep them twice.
    covered = checkpoint.load(out / "checkpoint.pt", CHECKPOINT_KIND)["csv_bytes"]
    assert (out / "trials.csv").stat().st_size > covered
    assert main(tiny_args(out, settings_file)) == 0
    assert sorted(rows(out)) == sorted(rows(reference))
    assert len(set(rows(out))) == len(rows(out))


@pytest.mark.slow
def test_sigint_stops_cleanly_and_the_same_command_continues(tmp_path, settings_file, reference):
    out = tmp_path / "interrupted"
    command = [sys.executable, "-m", "rig.cli", "reproduce", *tiny_args(out, settings_file)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(
            lambda: process.poll() is not None or ((out / "trials.csv").exists() and len(rows(out)) >= 1),
            60,
            "a first trial row",
            interval=0.02,
        )
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    if process.returncode == 0:
        pytest.skip("the run finished before SIGINT arrived; nothing to resume")  # a very fast engine
    assert process.returncode == INTERRUPTED, stderr
    assert "Rerun the same command to continue" in stderr
    assert (out / "checkpoint.pt").exists() and not (out / "summary.json").exists()
    assert subprocess.run(command, cwd=ROOT, env=env, capture_output=True, timeout=120).returncode == 0
    assert sorted(rows(out)) == sorted(rows(reference))
    assert len(set(rows(out))) == len(rows(out))


def test_rerunning_a_finished_directory_recomputes_nothing(tmp_path, settings_file, reference):
    out = tmp_path / "again"
    shutil.copytree(reference, out)
    before = (out / "trials.csv").read_bytes()
    checkpoint = (out / "checkpoint.pt").stat().st_mtime_ns
    assert main(tiny_args(out, settings_file)) == 0
    assert (out / "trials.csv").read_bytes() == before
    assert (out / "checkpoint.pt").stat().st_mtime_ns == checkpoint


def test_a_directory_made_with_other_arguments_is_refused(reference, settings_file, capsys):
    args = tiny_args(reference, settings_file)
    args[args.index("--trials") + 1] = "7"
    args[args.index("--seed") + 1] = "6"
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "--trials: DIR has 6, this command 7" in err and "--seed: DIR has 5, this command 6" in err


def test_a_directory_made_when_its_variant_had_other_switches_is_refused(tmp_path, settings_file, reference, capsys):
    out = tmp_path / "older"
    shutil.copytree(reference, out)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["protocol"]["variant_switches"]["preference_clip"] = 0.25  # "default" meant another learner
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert main(tiny_args(out, settings_file)) == 2
    assert (
        "--variant: DIR's variant 'default' had other switches than 'default' has now (preference_clip)"
        in capsys.readouterr().err
    )
    manifest["protocol"]["variant_switches"]["preference_clip"] = VARIANTS["default"].preference_clip
    del manifest["protocol"]["variant_switches"]["preference_trace_scale"]  # a switch added since, at its default
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert main(tiny_args(out, settings_file)) == 0
    del manifest["protocol"]["variant_switches"]  # from before they were written: the name is all it knows
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert main(tiny_args(out, settings_file)) == 0


def test_a_foreign_non_empty_directory_is_refused(tmp_path, settings_file, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    assert main(tiny_args(tmp_path, settings_file)) == 2
    assert "was not made by earl reproduce" in capsys.readouterr().err


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--variant", "nope"], "unknown learner variant 'nope'"),
        (["--maze", "nowhere"], "no maze named 'nowhere'"),
        (["--checkpoint-seconds", "0"], "--checkpoint-seconds must be > 0"),
        (["--arms", "a,zz"], "--arms: unknown arm(s) zz; allowed: non-social, a, b, c"),
        (["--pairs", "3"], "--pairs N sets --runs and --social-runs to N"),
    ],
)
def test_bad_values_are_named(tmp_path, settings_file, capsys, flags, message):
    assert main(tiny_args(tmp_path / "x", settings_file, *flags)) == 2
    assert message in capsys.readouterr().err


def test_bad_numbers_are_refused_by_the_parser(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--out", str(tmp_path), "--runs", "0"])
    assert exit_info.value.code == 2
    assert "--runs: expected an integer >= 1, got 0" in capsys.readouterr().err


def test_a_settings_file_without_a_baseline_is_refused(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text("[a]\nmagnitude = 1.0\nwindow = [1, 2]\n")
    assert main(["--out", str(tmp_path / "x"), "--settings", str(path)]) == 2
    assert "no non-social setting" in capsys.readouterr().err


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_without_a_gpu_is_a_clear_error(tmp_path, settings_file, capsys):
    assert main(tiny_args(tmp_path / "x", settings_file, "--device", "cuda")) == 2
    assert "--device cuda: no CUDA device" in capsys.readouterr().err


def test_stop_after_trial_records_the_first_trials_of_the_full_schedule(tmp_path, settings_file, reference):
    # All 9 runs in one batch of 9 slots (the reference used 4): the per-run seed alone fixes the rows.
    out = tmp_path / "first3"
    args = tiny_args(out, settings_file, "--stop-after-trial", "3")
    args[args.index("--slots") : args.index("--slots") + 2] = []
    assert main(args) == 0
    expected = [r for r in rows(reference) if int(r[2]) <= 3]
    assert sorted(rows(out)) == sorted(expected)
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["trials"], summary["recorded_trials"], summary["slots"]) == (6, 3, 9)
    assert summary["arms"]["a"]["windows"]["after"] is None  # a's window is trials 2-3


def test_stop_after_trial_needs_every_run_in_one_torch_batch(tmp_path, settings_file, capsys):
    args = tiny_args(tmp_path / "x", settings_file, "--stop-after-trial", "3", "--engine", "torch")
    assert main(args) == 2  # --slots 4 < 9 runs
    assert "--slots must be >= 9" in capsys.readouterr().err


def test_the_torch_engine_runs_and_its_directory_is_its_own(tmp_path, settings_file, capsys):
    out = tmp_path / "torch"
    assert main(tiny_args(out, settings_file, "--engine", "torch")) == 0
    assert json.loads((out / "summary.json").read_text())["engine"] == "torch"
    assert len(rows(out)) == 9 * 6
    capsys.readouterr()
    assert main(tiny_args(out, settings_file)) == 2  # the default engine is cpu: other rows (float64)
    assert "--engine: DIR has 'torch', this command 'cpu'" in capsys.readouterr().err
    # A directory from before --engine existed was made by the torch engine.
    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["protocol"]["engine"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert main(tiny_args(out, settings_file, "--engine", "torch")) == 0


def test_float32_runs_and_its_directory_keeps_its_precision(tmp_path, settings_file, capsys):
    out = tmp_path / "float32"
    assert main(tiny_args(out, settings_file, "--precision", "float32")) == 0
    assert json.loads((out / "summary.json").read_text())["precision"] == "float32"
    assert json.loads((out / "manifest.json").read_text())["protocol"]["precision"] == "float32"
    assert len(rows(out)) == 9 * 6
    capsys.readouterr()
    assert main(tiny_args(out, settings_file)) == 2  # the cpu engine's default is float64: other rows
    assert "--precision: DIR has 'float32', this command 'float64'" in capsys.readouterr().err
    # A directory from before --precision existed was made in its engine's precision (the cpu engine's float64).
    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["protocol"]["precision"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert main(tiny_args(out, settings_file, "--precision", "float32")) == 2
    assert "--precision: DIR has 'float64', this command 'float32'" in capsys.readouterr().err


def test_the_torch_engine_takes_the_other_precision_too(tmp_path, settings_file):
    out = tmp_path / "torch64"
    assert main(tiny_args(out, settings_file, "--engine", "torch", "--precision", "float64")) == 0
    assert json.loads((out / "summary.json").read_text())["precision"] == "float64"
    assert checkpoint.load(out / "checkpoint.pt", CHECKPOINT_KIND)["runner"]["engine"]["w1t"].dtype == torch.float64


def test_an_unknown_precision_is_refused_with_the_allowed_ones(tmp_path, settings_file, capsys):
    assert main(tiny_args(tmp_path / "x", settings_file, "--precision", "float16")) == 2
    assert "--precision: 'float16' is not a precision; allowed: float64, float32" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_arms_and_pairs_choose_the_runs_and_the_summary_holds_the_paired_table(tmp_path, settings_file, reference):
    out = tmp_path / "arms"
    args = [
        "--out",
        str(out),
        "--arms",
        "c,a",
        "--pairs",
        "2",
        "--trials",
        "6",
        "--cap",
        "150",
        "--slots",
        "4",
        "--seed",
        "5",
        "--settings",
        str(settings_file),
        "--no-progress",
    ]
    assert main(args) == 0
    got = rows(out)
    assert {r[0] for r in got} == {"non-social", "a", "c"}  # the baseline is added
    # The same seeds give the same rows whichever other arms run beside them.
    assert sorted(got) == sorted(r for r in rows(reference) if r[0] in ("non-social", "a", "c") and int(r[1]) < 2)
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["arms"]) == ["c", "a"]
    during = summary["arms"]["a"]["windows"]["during"]
    assert {"ratio", "ci_low", "ci_high", "p_paired", "p_holm", "verdict", "pairs"} <= set(during)
    assert during["pairs"] == 2 and during["finding"] == 1
    assert summary["arms"]["a"]["windows"]["before"]["verdict"] == "identical"  # same run until the window
    assert summary["social_models"]["c"]["runs"] == 2
    text = (out / "summary.md").read_text()
    assert "| a | during | 2-3 | 1 | 2 |" in text and "R_social" in text
