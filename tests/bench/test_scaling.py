"""`sparsedff bench perf --scaling`: the measurement plumbing on a tiny problem (the figures
themselves are a benchmark, docs/performance.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sparsedff.bench import scaling as S


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmRSS")


def test_peak_rss_sees_an_allocation():
    before = S.peak_rss_mb()
    size_mb = max(0.0, before - _rss_mb()) + 300.0  # lifts the resident size 300 MiB above the old peak
    block = np.ones(int(size_mb * 2**20) // 8)
    after = S.peak_rss_mb()
    assert block[-1] == 1.0 and np.isfinite(before) and after - before > 250


def test_resolution_scales_both_sides_to_multiples_of_8():
    assert S._resolution(1.0) == (640, 480)
    w, h = S._resolution(2.0 ** 0.5)
    assert (w, h) == (904, 680) and w % 8 == 0 and h % 8 == 0
    assert S._resolution(0.001) == (16, 16)


@pytest.fixture(scope="module")
def tiny():
    axes = {"points": (3000,), "query_points": (100,), "restarts": (16,), "views": (4,)}
    return S.main_scaling(axes=axes, base=(160, 120), fit_iterations=20, iterations=5)


def test_tiny_scaling_run_measures_every_axis(tiny, tmp_path):
    assert set(tiny["axes"]) == {"points", "query_points", "restarts", "views"}
    assert tiny["baseline_rss_mb"] > 100
    for axis, rows in tiny["axes"].items():
        assert len(rows) == 1, axis
        r = rows[0]
        assert r["fit"]["fit_s"] > 0 and r["transfer"]["transfer_s"] > 0
        assert r["fit"]["peak_rss_mb"] > tiny["baseline_rss_mb"] and r["transfer"]["peak_rss_mb"] > tiny["baseline_rss_mb"]
        assert r["transfer"]["transfer_s_excluding_backbone"] < r["transfer"]["transfer_s"]
    assert tiny["axes"]["query_points"][0]["query_points"] == 100
    assert tiny["axes"]["views"][0] == tiny["axes"]["restarts"][0]  # the default run, measured once
    points = tiny["axes"]["points"][0]
    assert points["voxel_m"] == 0.0 and points["resolution"] != [160, 120]
    assert 1500 < points["fit"]["source_points"] < 6000  # about the requested 3000

    out = tmp_path / "perf.json"
    out.write_text(json.dumps({"fit_s": 1.0}))
    S.write_scaling(out, tiny)
    data = json.loads(out.read_text())
    assert data["fit_s"] == 1.0 and data["scaling"]["axes"].keys() == tiny["axes"].keys()
    S.plot_scaling(tiny, tmp_path / "scaling.png")
    assert (tmp_path / "scaling.png").stat().st_size > 10_000
    table = S.format_scaling(tiny)
    assert len(table.splitlines()) == 6 and "points" in table
