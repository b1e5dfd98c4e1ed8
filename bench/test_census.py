"""Which tests start a subprocess or open a Zenoh session (a router or a client of one), and what CPU
each costs: a pytest plugin.

    .venv/bin/python -m pytest -q -n 2 --dist loadgroup -p bench.test_census   # the suite, counted
    .venv/bin/python bench/test_census.py                                          # the counts

Each test (its own body and setup, and the fixtures it uses, module- or session-scoped ones included)
is marked `subprocess` when a child process was started for it and `zenoh` when a Zenoh session was
opened for it; the loopback bus opens none. Every pytest-xdist worker appends its lines to
`$EARL_CENSUS` (default `.test-census.jsonl` in the working directory); this script, run alone, prints
the totals per kind and per test module, and the modules that cost the most CPU. A test's CPU is its
worker's user + system time over its setup, call and teardown, plus that of the child processes it
waited for (a module-scoped fixture's cost lands on the test that first used it).
"""

from __future__ import annotations

import collections
import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest

CENSUS = Path(os.environ.get("EARL_CENSUS", ".test-census.jsonl"))
_seen: set[str] = set()  # what was started since the mark was last read
_by_fixture: dict[str, set[str]] = {}  # fixture name -> what its setup started


def _patch() -> None:
    import zenoh

    popen_init = subprocess.Popen.__init__
    zenoh_open = zenoh.open

    def init(self, *args, **kwargs):
        _seen.add("subprocess")
        popen_init(self, *args, **kwargs)

    def open_session(*args, **kwargs):
        _seen.add("zenoh")
        return zenoh_open(*args, **kwargs)

    subprocess.Popen.__init__ = init  # type: ignore[method-assign]
    zenoh.open = open_session  # every caller here says `zenoh.open(...)`, so this is seen


def pytest_configure(config) -> None:
    _patch()


@pytest.hookimpl(hookwrapper=True)
def pytest_fixture_setup(fixturedef, request):
    before = set(_seen)
    _seen.clear()
    yield
    if _seen:
        _by_fixture.setdefault(fixturedef.argname, set()).update(_seen)
    _seen.update(before)


def _cpu_s() -> float:
    """User + system seconds of this process and of its children that were waited for."""
    mine, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return mine.ru_utime + mine.ru_stime + children.ru_utime + children.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _seen.clear()
    cpu = _cpu_s()
    yield
    cpu = _cpu_s() - cpu
    kinds = set(_seen)
    for name in getattr(item, "fixturenames", ()):
        kinds |= _by_fixture.get(name, set())
    with open(CENSUS, "a") as f:
        f.write(json.dumps({"test": item.nodeid, "kinds": sorted(kinds), "cpu_s": round(cpu, 3)}) + "\n")


def main() -> int:
    if not CENSUS.exists():
        print(f"no census at {CENSUS}: run the suite with -p bench.test_census first", file=sys.stderr)
        return 1
    rows, cpu = {}, collections.Counter()
    for line in CENSUS.read_text().splitlines():
        row = json.loads(line)
        rows[row["test"]] = set(row["kinds"])
        cpu[row["test"]] = row.get("cpu_s", 0.0)
    per_module: collections.Counter = collections.Counter()
    for test, kinds in rows.items():
        if kinds:
            per_module[test.split("::")[0]] += 1
    print(
        f"{len(rows)} tests; a subprocess: {sum('subprocess' in k for k in rows.values())}; a Zenoh session: "
        f"{sum('zenoh' in k for k in rows.values())}; either: {sum(bool(k) for k in rows.values())}; "
        f"neither: {sum(not k for k in rows.values())}"
    )
    for module, n in per_module.most_common():
        print(f"  {module}: {n}")
    cpu_by_module: collections.Counter = collections.Counter()
    for test, seconds in cpu.items():
        cpu_by_module[test.split("::")[0]] += seconds
    total = sum(cpu.values())
    print(f"CPU: {total:.0f} s in all (worker and waited-for children); the 25 costliest modules:")
    for module, seconds in cpu_by_module.most_common(25):
        print(f"  {seconds:7.1f} s  {100 * seconds / total:4.1f}%  {module}")
    print("the 15 costliest tests:")
    for test, seconds in cpu.most_common(15):
        print(f"  {seconds:7.1f} s  {test}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
