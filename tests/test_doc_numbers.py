"""The run counts that README.md and docs/ quote for `earl reproduce` come from the settings file.

`earl reproduce` runs `--runs` of each non-social setting and `--social-runs` of each social one, over every
setting of `rig/settings.toml`: when a setting is added, "200 + 3 x 15" silently becomes wrong. Each
"N + K x M" the docs write must be today's full or quick protocol, or say that it was the size at the time.
"""

import re
from pathlib import Path

from rig.experiment.reproduce import FULL, QUICK
from rig.settings import load_settings

REPO = Path(__file__).parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
SIZE = re.compile(r"(\d+) \+ (\d+) x (\d+)(?: = (\d+))?")


def protocol(sizes: dict) -> tuple[int, int, int, int]:
    """(non-social runs, social settings, runs of each, total runs) of `sizes` over the shipped settings."""
    settings = load_settings().values()
    non_social = sum(1 for s in settings if not s.social)
    social = sum(1 for s in settings if s.social)
    return (
        non_social * sizes["runs"],
        social,
        sizes["social_runs"],
        non_social * sizes["runs"] + social * sizes["social_runs"],
    )


def quoted(sizes: dict) -> str:
    runs, social, each, total = protocol(sizes)
    return f"{runs} + {social} x {each} = {total} runs"


def flat(path: Path) -> str:
    return " ".join(path.read_text().split())


def test_the_readme_and_experiments_page_quote_todays_full_and_quick_protocol():
    assert quoted(FULL) in flat(REPO / "README.md")
    experiments = flat(REPO / "docs" / "experiments.md")
    assert quoted(FULL) in experiments and quoted(QUICK) in experiments


def test_every_protocol_size_in_the_docs_is_todays_or_says_it_was_then():
    today = {protocol(FULL)[:3], protocol(QUICK)[:3]}
    stale = []
    for path in DOCS:
        for line in path.read_text().splitlines():
            for match in SIZE.finditer(line):
                size = tuple(int(g) for g in match.groups()[:3])
                if size not in today and "at the time" not in line:
                    stale.append(f"{path.name}: {match.group(0)!r} in {line.strip()[:100]!r}")
                if match.group(4) is not None and size in today:
                    assert int(match.group(4)) == size[0] + size[1] * size[2], line
    assert not stale, "protocol sizes the settings file does not make (add 'at the time' if historical):\n" + "\n".join(
        stale
    )
