"""The pieces of ``bench perf``: side-by-side field and training-step figures."""

from __future__ import annotations

import numpy as np
import torch

from sparsedff.bench import perf
from sparsedff.field.field import FeatureField
from sparsedff.field.refine import RefineConfig


def test_field_speedup_times_both_paths_on_the_same_queries(rng):
    x = rng.uniform(-0.05, 0.05, (3000, 3))
    field = FeatureField(x, rng.normal(size=(3000, 16)).astype(np.float32))
    queries = torch.tensor(rng.uniform(-0.06, 0.06, (4, 100, 3)), dtype=torch.float32)
    figures = perf.field_speedup(field, queries, repeats=2)
    assert figures["queries"] == 400 and figures["points"] == 3000 and figures["channels"] == 16
    assert figures["knn_s"] > 0 and figures["dense_s"] > 0
    assert figures["speedup"] == figures["dense_s"] / figures["knn_s"]


def test_train_step_figures_count_the_paper_configuration():
    figures = perf.train_step_speedup(dim=64, steps=2, repeats=1)
    assert figures["paper_architecture"]["hidden"] == [3072] and figures["paper_architecture"]["residual"] is False
    # paper: Linear 64→3072, Linear 3072→768 (out_dim 768), head 768→64
    assert figures["paper_parameters"] == 64 * 3072 + 3072 + 3072 * 768 + 768 + 768 * 64 + 64
    assert figures["ours_parameters"] == perf._parameters(64, RefineConfig())
    assert figures["speedup"] == figures["paper_step_s"] / figures["ours_step_s"]


def test_cpu_name_is_a_string():
    assert isinstance(perf.cpu_name(), str) and perf.cpu_name()


def test_format_table_lists_the_optimiser_variants():
    variants = {f"threads={t} halving={h}": {"optimize_s": 1.0 + t, "best_index": 0, "total": 0.01}
                for t in (1, 2) for h in ("off", "on")}
    figures = {
        "fit_s": 20.0, "fit_iterations": 2000, "transfer_s": 5.0, "transfer_s_excluding_backbone": 2.5,
        "optimize_s_300it": 2.4, "restarts": 16, "query_points": 500, "optimize_variants": variants,
        "field_query_speedup_vs_dense": 55.0, "field_query": {"points": 6736},
        "train_step_speedup_vs_paper_config": 6.0,
        "paper_config_quality": {"ours": 0.38, "paper_config": 0.47, "no_refinement": 0.63},
        "threads": {"torch": 2}, "cpu": "cpu", "cpu_count": 2,
    }
    table = perf.format_table(figures).splitlines()
    assert len(table) == 7 + 4
    assert any("threads=2 halving=on" in line and "3.0 s" in line for line in table)


def test_the_device_and_backbone_are_named_in_the_table():
    import torch

    assert perf.device_name(torch.device("cpu")) == "cpu" and perf.device_name("cpu") == "cpu"
    figures = {
        "fit_s": 20.0, "fit_iterations": 2000, "transfer_s": 5.0, "transfer_s_excluding_backbone": 2.5,
        "optimize_s_300it": 2.4, "restarts": 16, "query_points": 500, "optimize_variants": {},
        "field_query_speedup_vs_dense": 55.0, "field_query": {"points": 6736},
        "train_step_speedup_vs_paper_config": 6.0,
        "paper_config_quality": {"ours": 0.38, "paper_config": 0.47, "no_refinement": 0.63},
        "threads": {"torch": 2}, "cpu": "cpu", "cpu_count": 2, "device": "cuda:0 (NVIDIA H100)", "backbone": "dinov2-b14",
    }
    assert perf.format_table(figures).splitlines()[-1].split() == ["device", "cuda:0", "(NVIDIA", "H100)", "(backbone",
                                                                   "dinov2-b14)"]
