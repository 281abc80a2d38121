"""The package's shape, checked from its source: no import cycles, no private names across
modules (nor in tests, benchmarks and scripts), short functions, short files, and a core that
imports no integration and no task generator.

The import graph is read with :mod:`ast`, so it sees function-level (lazy) imports too, and
imports under ``if TYPE_CHECKING:``: they never run, but a cycle they close is a tangle all the same.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "tlfsd_torch"
NAME = "tlfsd_torch"

# the core: what a reproduction needs, and nothing else
CORE = ("errors", "config", "compat", "preprocess", "geometry", "quadratic", "mixture", "tlfsd", "clearance",
        "model")
# integrations and the task generators (tests and benchmarks)
OUTSIDE_CORE = ("datasets", "policies", "envs", "kinematics", "cli", "tasks", "paper", "demo", "plotting")
MAX_FUNCTION_LINES = 80
MAX_FILE_LINES = 600


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _imports(tree: ast.AST):
    """Every Import / ImportFrom node, wherever it stands (``TYPE_CHECKING`` blocks and functions too)."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node


def _resolve(module: str, node: ast.ImportFrom) -> str:
    """Absolute name of the module an ``ImportFrom`` reads from."""
    if node.level == 0:
        return node.module or ""
    is_pkg = MODULES[module].name == "__init__.py"
    base = module.split(".")
    base = base if is_pkg else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _targets(module: str, node: ast.AST) -> list[tuple[str, str | None]]:
    """``(imported module, imported name or None)`` pairs inside our package."""
    out = []
    if isinstance(node, ast.Import):
        out = [(a.name, None) for a in node.names]
    else:
        src = _resolve(module, node)
        for a in node.names:
            sub = f"{src}.{a.name}"
            out.append((sub, None) if sub in MODULES else (src, a.name))
    return [(m, n) for m, n in out if m == NAME or m.startswith(NAME + ".")]


def _graph() -> dict[str, set[str]]:
    g: dict[str, set[str]] = {m: set() for m in MODULES}
    for m, p in MODULES.items():
        for node in _imports(ast.parse(p.read_text())):
            for target, _ in _targets(m, node):
                # importing a.b.c runs a and a.b too, but those parents' own imports are their edges
                if target in MODULES and target != m:
                    g[m].add(target)
    return g


def _cycle(g: dict[str, set[str]]) -> list[str] | None:
    colour = dict.fromkeys(g, 0)
    path: list[str] = []

    def visit(u: str) -> list[str] | None:
        colour[u] = 1
        path.append(u)
        for v in sorted(g[u]):
            if colour[v] == 1:
                return path[path.index(v):] + [v]
            if colour[v] == 0 and (c := visit(v)):
                return c
        colour[u] = 2
        path.pop()
        return None

    for u in sorted(g):
        if colour[u] == 0 and (c := visit(u)):
            return c
    return None


def test_graph_sees_lazy_imports():
    # the checker itself: a function-level import is an edge (the model imports the solver)
    assert f"{NAME}.solver" in _graph()[f"{NAME}.model"] or any(
        t.startswith(f"{NAME}.tlfsd") for t in _graph()[f"{NAME}.model"])
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}
    assert _cycle(g) == ["a", "b", "c", "a"]


def test_no_import_cycle():
    assert _cycle(_graph()) is None, f"import cycle: {' -> '.join(_cycle(_graph()))}"


def test_no_private_names_imported_across_modules():
    bad = []
    for m, p in MODULES.items():
        for node in _imports(ast.parse(p.read_text())):
            for target, name in _targets(m, node):
                if name and name.startswith("_") and not name.startswith("__"):
                    bad.append(f"{m}: from {target} import {name}")
    assert not bad, "\n".join(bad)


def _private_attribute_uses(path: Path) -> list[str]:
    """``x._name`` where ``x`` is not ``self`` / ``cls`` (and ``_name`` not a dunder)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            owner = node.value
            if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
                continue
            if isinstance(owner, ast.Call) and isinstance(owner.func, ast.Name) and owner.func.id == "super":
                continue
            out.append(f"{path.relative_to(ROOT)}:{node.lineno} .{node.attr}")
    return out


def test_tests_and_benchmarks_use_no_private_names():
    files = [f for d in ("tests", "benchmarks", "scripts") for f in sorted((ROOT / d).rglob("*.py"))]
    bad = [u for f in files if f.name != Path(__file__).name for u in _private_attribute_uses(f)]
    # private module imports from our package in tests/benchmarks
    for f in files:
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(NAME):
                bad += [f"{f.relative_to(ROOT)}: from {node.module} import {a.name}" for a in node.names
                        if a.name.startswith("_") and not a.name.startswith("__")]
    assert not bad, "\n".join(bad)


def test_package_uses_no_private_attributes_of_other_objects():
    bad = [u for p in MODULES.values() for u in _private_attribute_uses(p)]
    assert not bad, "\n".join(bad)


def test_functions_are_short():
    long = []
    for p in MODULES.values():
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{p.relative_to(ROOT)}:{node.lineno} {node.name}: {n} lines")
    assert not long, "\n".join(long)


def test_files_are_short():
    long = [f"{p.relative_to(ROOT)}: {n} lines" for p in MODULES.values()
            if (n := len(p.read_text().splitlines())) > MAX_FILE_LINES]
    assert not long, "\n".join(long)


def test_checker_sees_type_checking_imports():
    tree = ast.parse("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from tlfsd_torch import model\n")
    assert [n.module for n in _imports(tree) if isinstance(n, ast.ImportFrom)] == ["typing", "tlfsd_torch"]


def test_model_is_a_thin_facade():
    n = len((PKG / "model.py").read_text().splitlines())
    assert n < 400, f"model.py has {n} lines"


def _top(name: str) -> str:
    return name.split(".")[1] if name.count(".") >= 1 else ""


def test_core_imports_no_integration():
    g = _graph()
    core = [m for m in g if _top(m) in CORE]
    assert len(core) >= len(CORE), f"core modules not found: {sorted(set(CORE) - {_top(m) for m in core})}"
    # transitively: nothing the core reaches is outside it
    bad = []
    for m in core:
        seen, todo = set(), [m]
        while todo:
            u = todo.pop()
            for v in g[u]:
                if v not in seen:
                    seen.add(v)
                    todo.append(v)
        bad += [f"{m} -> {v}" for v in sorted(seen) if _top(v) in OUTSIDE_CORE]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("third_party", ["gymnasium", "lerobot", "pytorch_kinematics", "matplotlib"])
def test_import_registers_and_imports_nothing_heavy(fresh_imports, third_party):
    # a fresh interpreter (conftest's fresh_imports, one for every such check) after
    # ``import tlfsd_torch; from tlfsd_torch import TLFSD``
    modules = fresh_imports.modules_after(f"from {NAME} import TLFSD")
    assert third_party not in modules, sorted(m for m in modules if third_party in m)
