"""The docs stand on their own: no citation of a design document outside the repository, every
"docs/design.md section N" names a section that exists, and relative links point at files in the repo."""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CITATION = re.compile(r"design\.md\)? sections? (\d+)(?: and (\d+))?")


def tracked_text_files() -> list[Path]:
    names = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    files = [ROOT / n for n in names.splitlines()]
    return [f for f in files if f.is_file() and f.suffix not in {".png", ".svg", ".jpg", ".parquet"}]


def test_nothing_cites_a_design_document_outside_the_repository():
    # the words are split so that this file does not match itself
    stale = re.compile("DESIGN" + r" sections?|" + "shared" + "/reference|/work" + "/shared")
    hits = [
        f"{f.relative_to(ROOT)}:{n}"
        for f in tracked_text_files()
        for n, line in enumerate(f.read_text(errors="replace").splitlines(), 1)
        if stale.search(line)
    ]
    assert not hits, f"cite docs/design.md instead: {hits}"


def test_design_sections_cited_exist():
    sections = {int(n) for n in re.findall(r"^## (\d+)\. ", (ROOT / "docs" / "design.md").read_text(), re.M)}
    assert sections == set(range(1, 7))
    cited = {}
    for f in tracked_text_files():
        for match in CITATION.finditer(f.read_text(errors="replace")):
            for n in filter(None, match.groups()):
                cited.setdefault(int(n), f.relative_to(ROOT))
    assert cited, "nothing cites docs/design.md"
    assert set(cited) <= sections, f"citations of sections that do not exist: {cited}"


def test_relative_links_in_docs_point_inside_the_repository():
    broken = []
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", doc.read_text()):
            if "://" in target:
                continue
            path = (doc.parent / target).resolve()
            if ROOT not in path.parents or not path.exists():
                broken.append(f"{doc.relative_to(ROOT)} -> {target}")
    assert not broken, broken
