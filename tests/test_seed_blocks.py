"""Seed blocks in `earl reproduce`: disjoint seeds, the single-block protocol unchanged, and the block rule."""

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from rig.agent.core import run_seed
from rig.experiment import analysis
from rig.experiment.analysis import BLOCK_RUNS, MAX_BLOCKS, PairedWindow, block_agreement, pooled_matrix
from rig.experiment.reproduce import analyse_rows, main, protocol_from_args, protocol_specs, build_parser
from rig.settings import load_settings

# Long enough trials (cap 1000) that runs differ: the analysis has something to say.
SETTINGS = """
[non-social]
[a]
magnitude = 2.0
window = [2, 3]
[c]
magnitude = 2.0
window = [2, 4]
learns_social_model = true
"""


@pytest.fixture(scope="module")
def settings_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("settings") / "blocks.toml"
    path.write_text(SETTINGS)
    return path


def args(out: Path, settings_file: Path, *extra: str) -> list[str]:
    return [
        "--out",
        str(out),
        "--runs",
        "4",
        "--social-runs",
        "3",
        "--trials",
        "6",
        "--cap",
        "1000",
        "--seed",
        "5",
        "--settings",
        str(settings_file),
        "--no-progress",
        *extra,
    ]


def rows(out: Path) -> list[tuple]:
    with open(out / "trials.csv") as f:
        return sorted(tuple(r.values()) for r in csv.DictReader(f))


@pytest.fixture(scope="module")
def one_block(tmp_path_factory, settings_file) -> Path:
    out = tmp_path_factory.mktemp("one") / "out"
    assert main(args(out, settings_file)) == 0
    return out


@pytest.fixture(scope="module")
def three_blocks(tmp_path_factory, settings_file) -> Path:
    out = tmp_path_factory.mktemp("three") / "out"
    assert main(args(out, settings_file, "--blocks", "3")) == 0
    return out


def test_blocks_have_disjoint_seeds_and_block_one_is_the_old_protocol(settings_file, tmp_path):
    protocol, _, settings = protocol_from_args(
        build_parser().parse_args(args(tmp_path, settings_file, "--blocks", "3"))
    )
    specs = protocol_specs(protocol, settings)
    assert len(specs) == 3 * (4 + 3 + 3)
    by_setting = {}
    for s in specs:
        by_setting.setdefault(s.setting.name, []).append(s)
    for group in by_setting.values():
        seeds = [s.seed for s in group]
        assert len(set(seeds)) == len(seeds)  # no seed twice within an arm
        assert [s.seed for s in group if s.run < BLOCK_RUNS] == [run_seed(5, k) for k in range(len(group) // 3)]
    # Pairs share their seed across arms, and no block reaches another --seed's runs.
    assert {s.seed for s in by_setting["a"]} <= {s.seed for s in by_setting["non-social"]}
    highest = run_seed(5, (MAX_BLOCKS - 1) * BLOCK_RUNS + BLOCK_RUNS - 1)
    assert highest < run_seed(6, 0)


def test_one_block_rows_and_summary_are_those_of_the_single_block_protocol(
    one_block, three_blocks, settings_file, tmp_path
):
    assert main(args(tmp_path / "explicit", settings_file, "--blocks", "1")) == 0
    assert rows(tmp_path / "explicit") == rows(one_block)
    one, explicit = (json.loads((d / "summary.json").read_text()) for d in (one_block, tmp_path / "explicit"))
    assert "blocks" not in one and one["arms"] == explicit["arms"] and one["findings"] == explicit["findings"]
    assert "Seed blocks" not in (one_block / "summary.md").read_text()
    # Block 0 of three is the single-block protocol, row for row.
    assert [r for r in rows(three_blocks) if int(r[1]) < BLOCK_RUNS] == rows(one_block)
    assert {int(r[1]) // BLOCK_RUNS for r in rows(three_blocks)} == {0, 1, 2}


def test_the_pooled_matrices_analyse_one_block_as_the_single_block_analysis(one_block, settings_file, tmp_path):
    """The padded, id-aligned matrices that pool blocks give, for one block, today's numbers exactly."""
    protocol, _, settings = protocol_from_args(build_parser().parse_args(args(tmp_path, settings_file)))
    with open(one_block / "trials.csv") as f:
        table = list(csv.DictReader(f))
    columns = {
        "setting": [r["setting"] for r in table],
        "run": [int(r["run"]) for r in table],
        "trial": [int(r["trial"]) for r in table],
        "steps": [int(r["steps"]) for r in table],
    }
    _, single, _ = analyse_rows(columns, settings, "non-social", protocol)
    ids = list(range(4))
    pooled = {
        n: pooled_matrix(columns["setting"], columns["run"], columns["trial"], columns["steps"], n, 6, ids)
        for n in settings
    }
    assert np.isnan(pooled["a"][3]).all()  # a has 3 runs: row 3 is padding
    again = analysis.analyse(pooled, settings, "non-social", 6)
    assert [a.windows for a in again] == [a.windows for a in single]


def test_the_summary_shows_each_block_and_the_verdicts_follow_the_block_rule(three_blocks):
    summary = json.loads((three_blocks / "summary.json").read_text())
    assert [b["block"] for b in summary["blocks"]] == [1, 2, 3]
    assert [b["runs"] for b in summary["blocks"]] == [
        [0, 3],
        [BLOCK_RUNS, BLOCK_RUNS + 3],
        [2 * BLOCK_RUNS, 2 * BLOCK_RUNS + 3],
    ]
    for name, arm in summary["arms"].items():
        for window, pooled in arm["windows"].items():
            if pooled is None:
                continue
            assert pooled["pairs"] == sum(b["arms"][name][window]["pairs"] for b in summary["blocks"])
            ratios = [b["arms"][name][window]["ratio"] for b in summary["blocks"]]
            if pooled["verdict"] == "holds":
                assert all(r < 1 for r in ratios)
    text = (three_blocks / "summary.md").read_text()
    assert "## Seed blocks" in text and "| block 1 | block 2 | block 3 |" in text
    assert "seed blocks | 3" in text


def window(verdict: str, ratio: float, finding: int | None = 1) -> PairedWindow:
    return PairedWindow(
        "during", (2, 3), 10, ratio, ratio * 0.9, ratio * 1.1, 8, 0.01, None, 1.0, 1.0, None, finding, 0.02, verdict
    )


def test_a_pooled_verdict_stands_only_when_every_block_points_its_way():
    holds = window("holds", 0.7)
    assert block_agreement(holds, [window("", 0.8), window("", 0.6), window("", 0.95)]) == "holds"
    against = block_agreement(holds, [window("", 0.8), window("", 1.05), window("", 0.6)])
    assert against.startswith("does not hold") and "block 2" in against
    assert block_agreement(holds, [window("", 1.3)]) == "holds"  # one block: the pooled verdict as it was
    reversed_ = window("reversed", 1.3, 3)
    assert block_agreement(reversed_, [window("", 1.2), window("", 0.9)]).startswith("does not hold")
    assert block_agreement(window("equivalent", 1.0, 2), [window("", 1.1), window("", 1.25)]).startswith(
        "not shown equivalent"
    )
    assert block_agreement(window("fewer steps", 0.8, None), [window("", 0.9), window("", 1.1)]).startswith("mixed")
    assert block_agreement(window("does not hold", 0.95), [window("", 0.5), window("", 1.5)]) == "does not hold"


def test_finding_two_is_asked_only_where_finding_one_holds_under_the_block_rule():
    settings = load_settings(None)
    arm = analysis.ArmAnalysis(
        settings["a"],
        {
            "during": dataclasses.replace(
                window("", 0.7), verdict=block_agreement(window("holds", 0.7), [window("", 0.7), window("", 1.1)])
            ),
            "post": window("equivalent", 1.0, 2),
        },
    )
    verdicts = analysis.finding_verdicts([arm])
    assert verdicts[1]["a"].startswith("does not hold") and verdicts[2]["a"].startswith("not testable")


def test_blocks_are_checked_and_a_directory_keeps_its_blocks(one_block, settings_file, tmp_path, capsys):
    assert main(args(tmp_path / "x", settings_file, "--blocks", str(MAX_BLOCKS + 1))) == 2
    assert f"at most {MAX_BLOCKS}" in capsys.readouterr().err
    assert (
        main(
            [
                "--out",
                str(tmp_path / "y"),
                "--runs",
                str(BLOCK_RUNS + 1),
                "--social-runs",
                "1",
                "--trials",
                "2",
                "--blocks",
                "2",
                "--settings",
                str(settings_file),
                "--no-progress",
            ]
        )
        == 2
    )
    assert f"at most {BLOCK_RUNS} runs" in capsys.readouterr().err
    assert main(args(one_block, settings_file, "--blocks", "3")) == 2
    assert "--blocks: DIR has 1, this command 3" in capsys.readouterr().err
    # A directory from before --blocks (no "blocks" in its manifest) is a one-block one, and continues.
    manifest = json.loads((one_block / "manifest.json").read_text())
    del manifest["protocol"]["blocks"]
    (one_block / "manifest.json").write_text(json.dumps(manifest))
    assert main(args(one_block, settings_file)) == 0
