"""The package's shape: no import cycle inside ``pipeline/`` (every static import, function-level and
``TYPE_CHECKING`` ones included), no module over 450 lines and no function over 80, few modules at the root and no
two with one name, every registered stage states what a stage states, moved paths fail naming their new home."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 450
MAX_FUNCTION_LINES = 80
MAX_ROOT_MODULES = 12


def module_files(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` under ``root/pipeline`` (a package is its ``__init__``)."""
    mods = {}
    for path in sorted((root / "pipeline").rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        mods[".".join(parts)] = path
    return mods


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the package modules it imports anywhere in its file. ``from a import b`` is an edge to ``a.b``
    when that is a module, else to ``a``; a name that is no module resolves to its nearest enclosing module."""
    def nearest(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    edges: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(parent + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            for t in targets:
                target = nearest(t)
                if target is not None and target != mod:
                    edges[mod].add(target)
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def test_cycle_finder_finds_a_planted_cycle(tmp_path):
    """The checker can fail: a three-module circle through a function-level and a TYPE_CHECKING import."""
    pkg = tmp_path / "pipeline"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pipeline.sub import b\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from pipeline import c\n")
    (pkg / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pipeline.a import X\n")
    (pkg / "d.py").write_text("from pipeline.a import X\n")
    found = cycles(import_graph(module_files(tmp_path)))
    assert found == [["pipeline.a", "pipeline.c", "pipeline.sub.b"]]


def test_no_import_cycle_inside_pipeline():
    found = cycles(import_graph(module_files()))
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)


def test_nothing_below_run_imports_it():
    """``pipeline.run`` is the top, below only the draws over it: only the command line and ``pipeline.draws``
    may import it, and only the command line imports the draws."""
    edges = import_graph(module_files())
    importers = sorted(m for m, targets in edges.items() if "pipeline.run" in targets)
    assert importers == ["pipeline.cli", "pipeline.draws"], importers
    assert sorted(m for m, targets in edges.items() if "pipeline.draws" in targets) == ["pipeline.cli"]


@pytest.mark.parametrize("path", sorted(module_files().values()), ids=lambda p: str(p.relative_to(ROOT)))
def test_module_length(path):
    n = len(path.read_text().splitlines())
    assert n <= MAX_LINES, f"{path.relative_to(ROOT)}: {n} lines (at most {MAX_LINES}; split it into named steps)"


def test_every_registered_stage_states_name_config_and_run():
    from pipeline.runtime import registry

    modules = registry.modules()
    assert list(modules) == list(registry.stage_names())
    for name, module in modules.items():
        assert module.NAME == name
        for reads in getattr(module, "READS", ()):
            assert reads in modules, f"{name}.READS names {reads!r}, not a stage"
        assert module.__doc__, f"{module.__name__} has no docstring"


def test_every_package_says_what_it_is_and_what_to_read_first():
    """Every package (a method family's folder, the runtime, stats, report, world, mdp) opens with what it is and
    the file to read first."""
    for init in sorted((ROOT / "pipeline").rglob("*/__init__.py")):
        doc = ast.get_docstring(ast.parse(init.read_text())) or ""
        assert "Read first" in doc and ".py" in doc, f"{init.relative_to(ROOT)}: say what to read first"


@pytest.mark.parametrize("old, new", [("pipeline.prm", "pipeline.stages.prm"),
                                      ("pipeline.compat", r"nothing \(removed\)"),
                                      ("pipeline.report_html", "pipeline.report.html"),
                                      ("pipeline.stages.ppo.config", "pipeline.stages.ppo.ppo_config")])
def test_a_moved_module_path_is_an_error_naming_its_new_home(old, new):
    import importlib

    with pytest.raises(ModuleNotFoundError, match=f"{old}.*moved to {new}"):
        importlib.import_module(old)


def _functions(path: Path) -> list[tuple[str, int]]:
    tree = ast.parse(path.read_text())
    return [(n.name, n.end_lineno - n.lineno + 1) for n in ast.walk(tree)
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]


@pytest.mark.parametrize("path", sorted(module_files().values()), ids=lambda p: str(p.relative_to(ROOT)))
def test_function_length(path):
    """A function fits on a screen: from ``def`` to its last line at most MAX_FUNCTION_LINES."""
    long = [(name, n) for name, n in _functions(path) if n > MAX_FUNCTION_LINES]
    assert not long, f"{path.relative_to(ROOT)}: {long} (at most {MAX_FUNCTION_LINES} lines; split into named steps)"


def test_few_modules_at_the_package_root():
    """The architecture shows in folders: at most MAX_ROOT_MODULES modules directly in ``pipeline/``."""
    root = sorted(p.name for p in (ROOT / "pipeline").glob("*.py"))
    assert len(root) <= MAX_ROOT_MODULES, root


def test_no_two_modules_share_a_file_name():
    """A file is named by what it holds: no two modules of ``pipeline/`` with the same name (``__init__`` aside)."""
    names: dict[str, list[str]] = {}
    for path in (ROOT / "pipeline").rglob("*.py"):
        if path.name != "__init__.py":
            names.setdefault(path.name, []).append(str(path.relative_to(ROOT)))
    assert not {k: v for k, v in names.items() if len(v) > 1}


def test_code_explains_and_does_not_narrate():
    """History belongs in git and docs/results.md: no issue numbers in the package's code, docstrings or the
    text it writes into reports."""
    import re

    hits = [f"{p.relative_to(ROOT)}:{i}" for p in sorted((ROOT / "pipeline").rglob("*.py"))
            for i, line in enumerate(p.read_text().splitlines(), 1) if re.search(r"issue [0-9]", line, re.I)]
    assert not hits, hits
