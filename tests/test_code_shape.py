"""The shape of the code (issue 15): a module does one job and stays under 600 lines; a function
stays under 80 lines. Parsed with ``ast``; nothing is imported."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parents[1] / "src" / "sparsedff"
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80


def module_lines(package_dir: Path = PACKAGE_DIR) -> dict[str, int]:
    """Line count of every module under ``package_dir`` (path relative to it)."""
    return {str(p.relative_to(package_dir)): len(p.read_text(encoding="utf-8").splitlines())
            for p in sorted(package_dir.rglob("*.py"))}


def long_functions(source: str, limit: int) -> list[tuple[str, int]]:
    """``(qualified name, lines)`` of every function or method in ``source`` longer than ``limit``
    lines (decorators excluded, docstring included)."""
    out: list[tuple[str, int]] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = f"{prefix}{child.name}"
                if not isinstance(child, ast.ClassDef) and child.end_lineno - child.lineno + 1 > limit:
                    out.append((name, child.end_lineno - child.lineno + 1))
                visit(child, name + ".")

    visit(ast.parse(source), "")
    return out


def test_long_functions_are_found_nested_too():
    body = "\n".join(f"    x{i} = {i}" for i in range(5))
    source = f"def short():\n    pass\n\nclass A:\n    def long(self):\n{body}\n        \n    def ok(self):\n        pass\n"
    source = source.replace("    x", "        x")
    assert long_functions(source, 5) == [("A.long", 6)]
    assert long_functions(source, 6) == []


def test_no_module_is_over_the_limit():
    over = {m: n for m, n in module_lines().items() if n > MAX_MODULE_LINES}
    assert not over, f"modules over {MAX_MODULE_LINES} lines: {over}"


def test_no_function_is_over_the_limit():
    over = {f"{p.relative_to(PACKAGE_DIR)}:{name}": n
            for p in sorted(PACKAGE_DIR.rglob("*.py"))
            for name, n in long_functions(p.read_text(encoding="utf-8"), MAX_FUNCTION_LINES)}
    assert not over, f"functions over {MAX_FUNCTION_LINES} lines: {over}"
