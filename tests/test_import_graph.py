"""The import graph between the project's packages has no cycle (computed from the source by
bench/import_graph.py, which prints its facts)."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_graph_module():
    spec = importlib.util.spec_from_file_location("import_graph", ROOT / "bench" / "import_graph.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


graph_module = load_graph_module()


def test_no_package_imports_another_that_imports_it_back():
    graph = graph_module.package_graph()
    assert {"rig.agent", "rig.experiment", "rig.settings", "processes"} <= set(graph)
    assert "rig.settings" in graph["rig.agent"] and "rig.agent" in graph["rig.experiment"]
    assert graph_module.cycles(graph) == []


def test_cycles_are_found_through_relative_and_lazy_imports(tmp_path):
    # A small project of its own: rig.a imports rig.b at module top, rig.b imports rig.a inside a function
    # through a relative import; processes imports rig.a and nothing imports processes back.
    (tmp_path / "rig" / "a").mkdir(parents=True)
    (tmp_path / "rig" / "b").mkdir()
    (tmp_path / "processes").mkdir()
    (tmp_path / "firmware_protocol").mkdir()
    (tmp_path / "rig" / "__init__.py").write_text("")
    (tmp_path / "rig" / "a" / "__init__.py").write_text("from rig.b.thing import Thing\n")
    (tmp_path / "rig" / "b" / "thing.py").write_text("def f():\n    from ..a import x\n")
    (tmp_path / "processes" / "run.py").write_text("import rig.a\n")
    graph = graph_module.package_graph(tmp_path)
    assert graph == {"rig": set(), "rig.a": {"rig.b"}, "rig.b": {"rig.a"}, "processes": {"rig.a"}}
    assert graph_module.cycles(graph) == [["rig.a", "rig.b"]]
