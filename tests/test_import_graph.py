"""No import circles between the package's modules (issue 15).

The modules under ``src/sparsedff/`` are parsed with :mod:`ast` (nothing is imported) and every
import of a ``sparsedff`` module becomes an edge of the module graph: top-level imports, imports
inside functions, methods and ``if TYPE_CHECKING:`` blocks alike, absolute and relative. A
strongly connected component with more than one module, or a module that imports itself, is an
import circle and fails the test.

The rule that maps an import to its target module:

* a module's name comes from its path; ``a/b/__init__.py`` is the package ``sparsedff.a.b``;
* ``import sparsedff.a.b`` (also ``as``) is an edge to ``sparsedff.a.b``;
* ``from sparsedff.a import y`` is an edge to ``sparsedff.a.y`` when that is a module (a
  submodule imported by name), else to ``sparsedff.a`` — the package ``__init__``, where the
  name ``y`` is defined or re-exported;
* relative imports (``from . import y``, ``from ..a import y``) are resolved against the
  importing module's package first and then follow the same rule;
* the parent packages that Python initialises on the way to a submodule (``import
  sparsedff.a.b`` first runs ``sparsedff/__init__.py`` and ``sparsedff/a/__init__.py``) are
  *not* edges. Otherwise every package ``__init__`` that re-exports its submodules would be in a
  circle with them. A package ``__init__`` may therefore import its own submodules; a submodule
  that imports a name from its package ``__init__`` (``from sparsedff.a import name`` in
  ``sparsedff/a/b.py``) is an explicit edge to the ``__init__`` and makes a circle with it if the
  ``__init__`` (directly or not) imports that submodule.

Imports by a computed name (``importlib.import_module``) are not seen; the package uses them
for third-party modules only.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIR = ROOT / "src" / "sparsedff"
PACKAGE = "sparsedff"

#: Import circles that are known and not fixed yet, each as the sorted tuple of its modules.
#: Empty: every circle found so far was removed (issue 15). Add one only with a comment saying
#: why it cannot be broken by moving code.
KNOWN_CIRCLES: frozenset[tuple[str, ...]] = frozenset()


@dataclass(frozen=True)
class Import:
    """One edge of the module graph: ``source`` imports ``target`` at ``path:line``."""

    source: str
    target: str
    path: str
    line: int


def module_name(path: Path, package_dir: Path = PACKAGE_DIR, package: str = PACKAGE) -> str:
    """Dotted module name of a file under ``package_dir``; ``__init__.py`` names the package."""
    parts = list(path.relative_to(package_dir).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([package, *parts])


def _resolve(target: str, modules: set[str]) -> str | None:
    """The longest prefix of ``target`` that is a module (``None`` outside the package)."""
    parts = target.split(".")
    for n in range(len(parts), 0, -1):
        name = ".".join(parts[:n])
        if name in modules:
            return name
    return None


def imports_of(
    source: str, tree: ast.AST, modules: set[str], is_package: bool, path: str = "<string>"
) -> list[Import]:
    """Every import of a module in ``modules`` anywhere in ``tree`` (see the module docstring)."""
    own_package = source if is_package else source.rpartition(".")[0]
    found: list[Import] = []

    def add(target: str | None, node: ast.stmt) -> None:
        if target is not None:
            found.append(Import(source, target, path, node.lineno))

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(_resolve(alias.name, modules), node)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = own_package.split(".")
                if node.level > 1:
                    base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(p for p in [*base_parts, node.module or ""] if p)
            else:
                base = node.module or ""
            for alias in node.names:
                submodule = f"{base}.{alias.name}"
                if alias.name != "*" and submodule in modules:
                    add(submodule, node)
                else:
                    add(_resolve(base, modules), node)
    return found


def package_imports(package_dir: Path = PACKAGE_DIR, package: str = PACKAGE) -> list[Import]:
    """Every ``sparsedff`` → ``sparsedff`` import in the source tree."""
    files = sorted(package_dir.rglob("*.py"))
    modules = {module_name(p, package_dir, package) for p in files}
    edges: list[Import] = []
    for path in files:
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        edges += imports_of(
            module_name(path, package_dir, package),
            tree,
            modules,
            is_package=path.name == "__init__.py",
            path=str(path.relative_to(package_dir.parent.parent)),
        )
    return edges


def import_circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of a module graph: its strongly connected components with more than
    one module, and single modules that import themselves; each sorted, the list sorted.

    Tarjan's algorithm, iterative (no recursion limit)."""
    nodes = sorted(set(graph) | {t for targets in graph.values() for t in targets})
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[list[str]] = []
    counter = 0
    for root in nodes:
        if root in index:
            continue
        work: list[tuple[str, list[str]]] = [(root, sorted(graph.get(root, ())))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, pending = work[-1]
            if pending:
                nxt = pending.pop()
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, sorted(graph.get(nxt, ()))))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1 or node in graph.get(node, ()):
                    components.append(sorted(component))
    return sorted(components)


def _graph(edges: list[Import]) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for edge in edges:
        graph.setdefault(edge.source, set()).add(edge.target)
    return graph


def _describe(circle: list[str], edges: list[Import]) -> str:
    members = set(circle)
    lines = sorted({
        (e.path, e.line, f"  {e.path}:{e.line}: {e.source} -> {e.target}")
        for e in edges
        if e.source in members and e.target in members
    })
    return " <-> ".join(circle) + "\n" + "\n".join(line for *_, line in lines)


# --- the cycle finder and the import rule on synthetic inputs ----------------------------------


def test_cycle_finder_finds_circles_and_self_imports():
    graph = {
        "a": {"b"},
        "b": {"c"},
        "c": {"a", "d"},  # a → b → c → a
        "d": {"e"},
        "e": set(),  # d → e: no circle
        "f": {"f"},  # self-import
        "g": {"h"},
        "h": {"g"},  # g ↔ h
    }
    assert import_circles(graph) == [["a", "b", "c"], ["f"], ["g", "h"]]
    assert import_circles({"a": {"b"}, "b": {"c"}, "c": set()}) == []
    assert import_circles({}) == []


def test_cycle_finder_handles_a_long_chain_without_recursion():
    n = 5000
    chain = {f"m{i}": {f"m{i + 1}"} for i in range(n)}
    assert import_circles(chain) == []
    chain[f"m{n}"] = {"m0"}
    assert import_circles(chain) == [sorted(f"m{i}" for i in range(n + 1))]


def test_import_rule_on_synthetic_modules():
    modules = {"pkg", "pkg.a", "pkg.a.b", "pkg.a.c", "pkg.d"}
    code = """
import os
import pkg.a.b
from pkg.a import c, helper
from pkg import d
from . import c as cc
from .. import d as dd
from ..d import thing
from pkg.a.b import name

def later():
    from pkg.a import b
    import pkg
"""
    found = imports_of("pkg.a.c", ast.parse(code), modules, is_package=False)
    assert [(e.target, e.line) for e in found] == [
        ("pkg.a.b", 3),
        ("pkg.a.c", 4),  # the submodule c: a self-import
        ("pkg.a", 4),  # helper is a name of pkg/a/__init__.py
        ("pkg.d", 5),
        ("pkg.a.c", 6),
        ("pkg.d", 7),
        ("pkg.d", 8),
        ("pkg.a.b", 9),
        ("pkg.a.b", 12),
        ("pkg", 13),
    ]
    # in a package __init__, ``.`` is the package itself
    found = imports_of("pkg.a", ast.parse("from . import b\nfrom .b import x\n"), modules, is_package=True)
    assert [e.target for e in found] == ["pkg.a.b", "pkg.a.b"]
    graph = _graph(imports_of("pkg.a.c", ast.parse(code), modules, is_package=False))
    assert import_circles(graph) == [["pkg.a.c"]]


# --- the package itself --------------------------------------------------------------------------


def test_the_parser_sees_the_package():
    edges = package_imports()
    sources = {e.source for e in edges}
    # sanity: a few imports known to exist are found, including one inside a function
    assert ("sparsedff.features.offline", "sparsedff.features.base") in {(e.source, e.target) for e in edges}
    assert "sparsedff.cli" in sources
    assert all(e.target.startswith("sparsedff") for e in edges)


def test_no_import_circles():
    edges = package_imports()
    circles = import_circles(_graph(edges))
    unknown = [c for c in circles if tuple(c) not in KNOWN_CIRCLES]
    assert not unknown, "import circles:\n" + "\n".join(_describe(c, edges) for c in unknown)
    stale = sorted(set(KNOWN_CIRCLES) - {tuple(c) for c in circles})
    assert not stale, f"known circles that no longer exist (remove them from KNOWN_CIRCLES): {stale}"
