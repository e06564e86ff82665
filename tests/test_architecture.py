"""The one-way data flow of docs/architecture.md, checked on the import graph (parsed, not
imported; the graph and its rule are those of ``test_import_graph.py``)."""

from __future__ import annotations

from test_import_graph import package_imports

#: The method side: what a user runs on real captures. It never reads the simulation, the
#: benchmarks, the pictures or the command line.
METHOD_SIDE = {"scene", "features", "field", "hand", "model", "methods", "pipeline", "grasp_transfer",
               "transforms", "validation", "errors", "atomic", "outputs", "overrides", "versions", "_version",
               "interrupt", "shipped", "raster", "device"}

#: Top-level part → the parts it must not import.
FORBIDDEN: dict[str, set[str]] = {
    **{part: {"sim", "bench", "viz", "cli", "end_to_end"} for part in METHOD_SIDE},
    "sim": {"bench", "viz", "cli", "end_to_end", "features", "field", "pipeline", "model", "grasp_transfer", "methods"},
    "viz": {"bench", "cli", "end_to_end", "sim"},
    "bench": {"cli", "end_to_end"},
    "end_to_end": {"cli"},
}


def part(module: str) -> str:
    """``sparsedff.hand.model`` → ``hand``; the package itself → ``(root)``."""
    pieces = module.split(".")
    return pieces[1] if len(pieces) > 1 else "(root)"


def test_every_part_is_classified():
    parts = {part(e.source) for e in package_imports()} | {part(e.target) for e in package_imports()}
    assert parts - {"(root)"} <= set(FORBIDDEN) | {"cli"}, parts - set(FORBIDDEN)


def test_the_data_flow_runs_one_way():
    wrong = sorted(f"{e.path}:{e.line}: {e.source} imports {e.target}"
                   for e in package_imports() if part(e.target) in FORBIDDEN.get(part(e.source), set()))
    assert not wrong, "\n".join(wrong)


def test_the_method_side_never_reads_the_simulation_ground_truth():
    """No module of the method side imports the simulator, where ``gt.json`` is written and read."""
    assert all(not part(e.target) == "sim" for e in package_imports() if part(e.source) in METHOD_SIDE)
