"""The optimiser's synthetic timing workload (python -m sparsedff.bench.optimize_bench)."""

from __future__ import annotations

import json

from sparsedff.bench.optimize_bench import benchmark, main


def test_benchmark_reports_the_workload_and_its_timing():
    figures = benchmark(restarts=2, iterations=3, num_points=40, object_points=300, channels=8, halve_at=(0.5,))
    assert figures["restarts"] == 2 and figures["query_points"] == 40 and figures["penetration_points"] == 300
    assert figures["halve_at"] == "0.5" and figures["optimize_s"] > 0 and figures["best_total"] > 0


def test_main_prints_the_figures_as_json(capsys):
    main(["--restarts", "2", "--iterations", "2", "--num-points", "40", "--object-points", "300", "--channels", "4"])
    figures = json.loads(capsys.readouterr().out)
    assert figures["iterations"] == 2 and figures["halve_at"] is None and figures["knn_candidates"] is None
