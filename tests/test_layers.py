"""The house: stage packages that import only downward, no cycles, and a module map that is true.

The import graph is grimp's (the library import-linter builds on), which sees every import,
those inside functions and under ``TYPE_CHECKING`` included: a deferred import hides a cycle, it
does not remove it.  ``pyproject.toml`` holds the same order as an import-linter layers contract
(``lint-imports``), checked here too.
"""
from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[1]

#: bottom to top; a module may import its own layer and those below it
LAYERS = ("benchmark.core", "benchmark.scene", "benchmark.world", "benchmark.render", "benchmark.sensor",
          "benchmark.data", "benchmark.detect", "benchmark.solve", "solvers", "benchmark.score",
          "benchmark.report", "benchmark.run")
#: the modules that load plug-ins by name (a solver's "module:Class"), the one allowed dynamic import
PLUGIN_LOADERS = {"benchmark/solve/registry.py"}


@pytest.fixture(scope="module")
def graph():
    return grimp.build_graph("benchmark", "solvers", cache_dir=None)


def layer_of(module: str) -> int | None:
    for i, name in enumerate(LAYERS):
        if module == name or module.startswith(name + "."):
            return i
    return None


def test_every_module_has_a_layer(graph):
    loose = sorted(m for m in graph.modules if m not in ("benchmark",) and layer_of(m) is None)
    assert not loose, f"modules outside every stage package: {loose}"


def upward_imports(graph) -> list[str]:
    up = []
    for m in sorted(graph.modules):
        for t in sorted(graph.find_modules_directly_imported_by(m)):
            a, b = layer_of(m), layer_of(t)
            if a is not None and b is not None and b > a:
                up.append(f"{m} -> {t}")
    return up


def import_cycles(graph) -> list[list[str]]:
    """Tarjan's strongly connected components over every module (a package's __init__ counts as
    the module it is)."""
    edges = {m: sorted(graph.find_modules_directly_imported_by(m)) for m in graph.modules}
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return cycles


def test_imports_go_only_downward(graph):
    up = upward_imports(graph)
    assert not up, "upward imports:\n" + "\n".join(up)


def test_no_import_cycles(graph):
    cycles = import_cycles(graph)
    assert not cycles, f"import cycles: {cycles}"


def test_the_checks_fail_on_a_planted_import():
    """Both checks can fail: an import from core up to run is upward, and one from the scene
    schema's checks back to the schema closes a cycle."""
    g = grimp.build_graph("benchmark", "solvers", cache_dir=None)
    g.add_import(importer="benchmark.core.camera", imported="benchmark.run.cli")
    g.add_import(importer="benchmark.scene.checks", imported="benchmark.scene.schema")
    assert "benchmark.core.camera -> benchmark.run.cli" in upward_imports(g)
    assert any({"benchmark.scene.checks", "benchmark.scene.schema"} <= set(c) for c in import_cycles(g))


def _dynamic_imports(path: Path) -> list[int]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call)
            and ((isinstance(n.func, ast.Attribute) and n.func.attr in ("import_module", "__import__"))
                 or (isinstance(n.func, ast.Name) and n.func.id in ("import_module", "__import__")))]


def test_no_import_hidden_in_a_string():
    found = []
    for d in ("benchmark", "solvers"):
        for p in sorted((ROOT / d).rglob("*.py")):
            rel = p.relative_to(ROOT).as_posix()
            if rel in PLUGIN_LOADERS or rel == "benchmark/__init__.py":
                continue
            found += [f"{rel}:{line}" for line in _dynamic_imports(p)]
    assert not found, f"imports by string outside the plug-in loader: {found}"


def test_the_api_names_resolve_through_its_table():
    """``benchmark/__init__`` loads its names lazily from a fixed table of modules (the one other
    string import): each is a module of the tree."""
    import benchmark
    for name, module in benchmark._EXPORTS.items():
        assert (ROOT / (module.replace(".", "/") + ".py")).exists() or \
            (ROOT / module.replace(".", "/") / "__init__.py").exists(), (name, module)


def test_import_linter_contract():
    exe = Path(sys.executable).with_name("lint-imports")      # the venv's, on PATH or not
    if not exe.exists():
        exe = shutil.which("lint-imports")
    assert exe, "import-linter is not installed (it is in the test extra)"
    out = subprocess.run([str(exe), "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    block = pyproject[pyproject.index("[[tool.importlinter.contracts]]"):]
    contract = re.findall(r'"([\w.]+)"', block[block.index("layers"):block.index("]", block.index("layers"))])
    assert tuple(reversed(contract)) == LAYERS, "pyproject's layers contract and LAYERS disagree"


def test_module_map_is_the_tree():
    """docs/design.md's module map lists every module of benchmark/ and solvers/, and only those."""
    text = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    section = text[text.index("## The house"):]
    section = section[:section.index("\n## ", 5)]
    mapped = set(re.findall(r"^\| `((?:benchmark|solvers)/[\w/]+\.py)` \|", section, re.M))
    tree = {p.relative_to(ROOT).as_posix() for d in ("benchmark", "solvers") for p in (ROOT / d).rglob("*.py")}
    assert not tree - mapped, f"modules missing from docs/design.md's module map: {sorted(tree - mapped)}"
    assert not mapped - tree, f"docs/design.md maps modules that do not exist: {sorted(mapped - tree)}"
    order = re.findall(r"^\| `(benchmark/\w+|solvers)/", section, re.M)
    seen = list(dict.fromkeys(p.replace("/", ".") for p in order))
    assert seen == [name for name in LAYERS if name != "benchmark"], \
        f"the map's packages are not in the layers' order: {seen}"
