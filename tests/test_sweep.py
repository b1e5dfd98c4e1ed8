"""`earl sweep` on one local Ray (shared by this module): a cell's rows are `earl reproduce`'s, an interrupted
sweep resumes by skipping finished chunks, the report covers the grid, and a bad SWEEP.toml is named."""

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from rig.experiment import reproduce, sweep as sweep_cli, sweep_run
from rig.experiment.sweep_config import SweepError, load_sweep, parse_sweep
from rig.experiment.sweep_report import cell_rows

# one local Ray at a time on this machine: the Ray tests share one pytest-xdist worker (--dist loadgroup)
pytestmark = pytest.mark.xdist_group("ray")

SETTINGS = """
[non-social]
[a]
magnitude = 2.0
window = [2, 3]
[c-bias]
magnitude = 2.0
window = [2, 4]
learns_social_model = true
model_use = "bias"
"""

ORDER = [("setting", "ascending"), ("run", "ascending"), ("trial", "ascending")]


@pytest.fixture(scope="module")
def settings_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("settings") / "sweep.toml"
    path.write_text(SETTINGS)
    return path


def sweep_file(directory: Path, settings_file: Path, bias_gain=(1.0,), **changes) -> Path:
    values = {
        "seed": 5,
        "blocks": 2,
        "pairs": 3,
        "trials": 6,
        "cap": 1000,
        "chunk_runs": 3,
        "settings": str(settings_file),
        **changes,
    }
    text = "".join(f"{k} = {json.dumps(v)}\n" for k, v in values.items())
    text += (
        f'[grid]\narms = ["a", "c-bias"]\nbias_gain = {json.dumps(list(bias_gain))}\n'
        'populations = ["observer", "typical"]\n'
    )
    path = directory / "SWEEP.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def local_ray():
    sweep_run.start_ray(None, cpus=1, object_store_mb=100)  # one worker: its imports are most of the cost
    import ray

    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def resumed(tmp_path_factory, settings_file, local_ray):
    """A sweep stopped (as by Ctrl-C) after 3 chunks, then run again to the end: what it ran each time."""
    directory = tmp_path_factory.mktemp("sweep")
    sweep = load_sweep(sweep_file(directory, settings_file))
    out = directory / "out"
    sweep_cli.prepare(out, sweep, "test")

    def interrupt(done):
        if done == 3:
            raise KeyboardInterrupt

    assert sweep_cli.run(out, sweep, progress=False, on_chunk=interrupt) == sweep_cli.INTERRUPTED
    kept = sorted(p.name for p in (out / "chunks").iterdir())
    ran = []
    assert sweep_cli.run(out, sweep, progress=False, on_chunk=ran.append) == 0
    return out, sweep, kept, len(ran)


def test_the_grid_makes_a_cell_per_combination_where_the_parameter_acts(tmp_path, settings_file):
    sweep = load_sweep(sweep_file(tmp_path, settings_file, bias_gain=(0.25, 1.0), chunk_runs=2))
    ids = [c.id for c in sweep.cells()]
    # bias_gain (k) acts only in the bias arm: a has one cell per population, c-bias two.
    assert sorted(ids) == sorted(
        [
            "a~m2~k-~w-~default~observer",
            "a~m2~k-~w-~default~typical",
            "c-bias~m2~k0.25~w-~default~observer",
            "c-bias~m2~k1~w-~default~observer",
            "c-bias~m2~k0.25~w-~default~typical",
            "c-bias~m2~k1~w-~default~typical",
        ]
    )
    # Baselines once per population, then every cell; 2 blocks of 3 runs in chunks of 2 runs.
    assert len(sweep.chunks()) == (2 + 6) * 2 * 2


def test_an_interrupted_sweep_resumes_by_skipping_the_finished_chunks(resumed):
    out, sweep, kept, ran = resumed
    chunks = sweep.chunks()
    assert len(kept) >= 3 and ran == len(chunks) - len(kept)
    assert all(sweep_run.finished(out, c) for c in chunks)
    # A torn rows file is not finished: the next run computes that chunk, and only that one, again.
    first = chunks[0]
    path = sweep_run.chunk_file(out, first)
    before = path.read_bytes()
    path.write_bytes(before[: len(before) // 2])
    assert not sweep_run.finished(out, first)
    again = []
    assert sweep_run.execute(out, sweep, chunks, progress=False, on_chunk=again.append) == 1
    assert again == [1] and path.read_bytes() == before


def test_a_cell_has_the_rows_and_summary_of_earl_reproduce(resumed, settings_file, tmp_path):
    out, sweep, _, _ = resumed
    cell = next(c for c in sweep.cells() if c.id == "c-bias~m2~k1~w-~default~typical")
    settings = tmp_path / "k1.toml"
    settings.write_text(SETTINGS.replace('model_use = "bias"', 'model_use = "bias"\nbias_gain = 1.0'))
    target = tmp_path / "reproduce"
    assert (
        reproduce.main(
            [
                "--out",
                str(target),
                "--arms",
                "c-bias",
                "--pairs",
                "3",
                "--blocks",
                "2",
                "--trials",
                "6",
                "--cap",
                "1000",
                "--seed",
                "5",
                "--population",
                "typical",
                "--settings",
                str(settings),
                "--no-progress",
            ]
        )
        == 0
    )
    expected = pq.read_table(target / "trials.parquet").sort_by(ORDER)
    got = cell_rows(out, sweep, cell).drop_columns(["block"]).sort_by(ORDER)
    assert got.equals(expected)
    assert len(set(got.column("steps").to_pylist())) > 3  # the runs did differ: the comparison means something
    mine = json.loads((out / "cells" / cell.id / "summary.json").read_text())
    theirs = json.loads((target / "summary.json").read_text())
    assert mine["arms"] == theirs["arms"] and mine["findings"] == theirs["findings"]
    assert mine["blocks"] == theirs["blocks"]
    # Another population watching the same seeds gives other rows for the arm (not a shared copy).
    observer = next(c for c in sweep.cells() if c.id == "c-bias~m2~k1~w-~default~observer")
    assert not cell_rows(out, sweep, observer).drop_columns(["block"]).sort_by(ORDER).equals(got)


def test_the_report_covers_every_cell_with_its_blocks(resumed):
    out, sweep, _, _ = resumed
    summary = json.loads((out / "summary.json").read_text())
    assert [c["cell"] for c in summary["cells"]] == [c.id for c in sweep.cells()]
    assert all(len(c["block_ratios"]) == 2 for c in summary["cells"] if c["pairs"])
    assert {c["window"] for c in summary["cells"]} == {"during", "after"}
    text = (out / "summary.md").read_text()
    assert all(f"| {c.id} |" in text for c in sweep.cells())
    assert (out / "grid.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = pq.ParquetDataset(out / "rows").read()  # the dataset reads whole, partitioned by cell
    assert set(rows.column("cell").to_pylist()) == {c.id for c in sweep.cells()} | {
        "baseline~default~observer",
        "baseline~default~typical",
    }


def test_a_directory_is_continued_only_with_the_same_protocol(resumed, tmp_path, settings_file):
    out, _, _, _ = resumed
    other = load_sweep(sweep_file(tmp_path, settings_file, seed=6, cap=900))
    with pytest.raises(SweepError, match="other cap, seed"):
        sweep_cli.prepare(out, other, "test")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "x").write_text("x")
    with pytest.raises(SweepError, match="not made by earl sweep"):
        sweep_cli.prepare(foreign, other, "test")


GOOD = {"pairs": 3, "grid": {"arms": ["a"]}}


@pytest.mark.parametrize(
    "change, message",
    [
        ({"pair": 3}, "unknown key(s) pair; allowed: seed, blocks"),
        ({"pairs": 1}, "pairs must be an integer >= 2; got 1"),
        ({"pairs": None, "runs": 3}, "say how many runs"),
        ({"runs": 3}, "give either pairs or those two"),
        ({"blocks": 101}, "blocks must be at most 100"),
        ({"cap": "5000"}, "cap must be an integer >= 1; got '5000'"),
        ({"grid": None}, "missing [grid] table"),
        ({"grid": {"arms": ["non-social"]}}, "grid.arms: non-social is not a social setting"),
        ({"grid": {"arms": ["a"], "magnitude": [0]}}, "grid.magnitude must be a list of numbers > 0"),
        ({"grid": {"arms": ["a"], "m": [1]}}, "unknown key(s) grid.m; allowed: arms, magnitude, bias_gain"),
        ({"grid": {"arms": ["a"], "variants": ["fast"]}}, "grid.variants: unknown fast; allowed: "),
        ({"grid": {"arms": ["a"], "populations": ["nobody"]}}, "grid.populations: "),
        ({"grid": {"arms": ["a"], "credit_window": [9]}}, "grid.credit_window must be a list of integers 1..8"),
        ({"grid": {"arms": "a"}}, "grid.arms must be a list of social setting names"),
        ({"maze": "nowhere"}, "maze: "),
    ],
)
def test_a_bad_sweep_file_names_the_key_and_what_is_allowed(change, message):
    table = {**GOOD, **change}
    table = {k: v for k, v in table.items() if v is not None}
    with pytest.raises(SweepError) as caught:
        parse_sweep(table, "SWEEP.toml")
    assert message in str(caught.value) and str(caught.value).startswith("SWEEP.toml: ")


def test_the_command_line_reports_a_bad_file_without_starting_ray(tmp_path, capsys):
    path = tmp_path / "SWEEP.toml"
    path.write_text('pairs = 3\n[grid]\narms = ["zz"]\n')
    assert sweep_cli.main([str(path), "--out", str(tmp_path / "out")]) == 2
    assert "earl sweep: " in capsys.readouterr().err and not (tmp_path / "out").exists()
