"""The correspondence benchmark: tasks, ground-truth mappings on rendered scenes, method/evaluation
separation, and a tiny end-to-end run. The metrics alone (no simulator) are in
``test_corr_metrics.py``."""

from __future__ import annotations

import json

import numpy as np
import pytest

import sparsedff  # noqa: F401  (selects the headless GL backend before mujoco is imported)
from sparsedff.bench import corr
from sparsedff.errors import InputError
from sparsedff.bench.cache import SceneCache
from sparsedff.bench.corr_match import demo_pose
from sparsedff.bench.corr_metrics import body_truth, pixel_labels, rigid_truth
from sparsedff.bench.corr_report import format_markdown
from sparsedff.bench.corr_tasks import XY_RANGE_M, CorrTask, QuerySpec, SceneSpec, default_tasks, method_configs
from sparsedff.model import FitConfig, PruneConfig
from sparsedff.pipeline import apply_features, fit_features
from sparsedff.field.refine import RefineConfig
from sparsedff.methods import METHODS, method_of

W, H = 160, 120


# ------------------------------------------------------------------------------ tasks


def test_tasks_keep_validation_and_test_apart():
    val, test = default_tasks("val"), default_tasks("test")
    assert [t.name for t in val] == [t.name for t in test]
    assert {t.name: t.kind for t in test}["bowl1_to_mug"] == "cross-instance"
    for a, b in zip(val, test, strict=True):
        assert a.split == "val" and b.split == "test"
        assert not set(a.targets) & set(b.targets) and a.source != b.source
        for t in b.targets:
            assert 0 <= t.yaw_deg < 360 and max(abs(t.xy[0]), abs(t.xy[1])) <= XY_RANGE_M
    assert default_tasks("test", 2) == default_tasks("test", 2)  # deterministic
    with pytest.raises(ValueError, match="unknown task"):
        default_tasks("test", names=["nope"])


def test_method_configs_are_the_registered_methods_on_each_backbone():
    methods = method_configs(["rgb"])
    assert list(methods) == [f"rgb/{m}" for m in METHODS]
    assert [method_of(c) for c in methods.values()] == list(METHODS)
    naive = methods["rgb/dff"]
    assert naive.refine is None and not naive.prune.enabled and naive.backbone == "rgb"


# ------------------------------------------------------------------------------ scenes


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> SceneCache:
    return SceneCache(tmp_path_factory.mktemp("corr-cache"))


def test_cached_scene_separates_the_method_side_from_ground_truth(cache):
    entry = cache.scene(SceneSpec("box1", 20.0).request(0.0, W, H))
    assert (entry.scene_dir / "scene.json").is_file()
    assert not (entry.scene_dir / "gt.json").exists() and not (entry.scene_dir / "gt").exists()
    assert (entry.eval_dir / "gt.json").is_file()
    from sparsedff.sim.groundtruth import load_ground_truth

    assert load_ground_truth(entry.eval_dir).part_labels("cam0").shape == (H, W)
    again = cache.scene(SceneSpec("box1", 20.0).request(0.0, W, H))
    assert again.key == entry.key


def test_bench_fit_and_apply_equal_the_pipeline_on_a_scene_without_ground_truth(cache):
    from sparsedff.pipeline import fit, scene_features
    from sparsedff.scene.io import read_scene

    task = CorrTask("box1", "rigid", SceneSpec("box1", 20.0), (SceneSpec("box1", 120.0, (0.03, 0.0), seed=7),))
    src = cache.scene(task.source.request(0.0, W, H))
    tgt = cache.scene(task.targets[0].request(0.0, W, H))
    config = FitConfig(backbone="rgb", refine=RefineConfig(iterations=20, batch_pairs=32), prune=PruneConfig())
    demo = demo_pose(task)
    model = fit(read_scene(src.scene_dir), demo, config)  # the scene directory has no gt.json
    cloud, raw, opts = cache.features(src, config)
    mine = fit_features(cloud, raw, config, demo, opts)
    np.testing.assert_array_equal(mine.source.points, model.source.points)
    np.testing.assert_allclose(mine.source.features, model.source.features, atol=1e-6)
    assert mine.delta == pytest.approx(model.delta)
    ref = scene_features(model, read_scene(tgt.scene_dir))
    applied = apply_features(mine, *cache.features(tgt, config)[:2])
    np.testing.assert_array_equal(applied.cloud.points, ref.cloud.points)
    np.testing.assert_array_equal(applied.cloud.pixel, ref.cloud.pixel)
    np.testing.assert_allclose(applied.features, ref.features, atol=1e-6)


def test_body_local_ground_truth_lands_on_the_reposed_toy(cache):
    """Source cloud points of a toy, mapped body by body, lie on the target's surface."""
    from sparsedff.sim.groundtruth import distance_to_surface, object_surface

    src = cache.scene(SceneSpec("small_bear", 0.0, articulation=1).request(0.0, W, H))
    tgt = cache.scene(SceneSpec("small_bear", 150.0, (0.04, -0.02), articulation=2, seed=3).request(0.0, W, H))
    s_ev, t_ev = corr._Eval.load(src.eval_dir), corr._Eval.load(tgt.eval_dir)
    cloud, names = cache.cloud(src, FitConfig())
    body = pixel_labels(s_ev.bodies, names, cloud.view_id, cloud.pixel) - 1
    ok = body >= 0
    assert len(np.unique(body[ok])) >= 3
    truth = body_truth(cloud.points[ok], body[ok], s_ev.body_poses(), t_ev.body_poses())
    d = distance_to_surface(object_surface(t_ev.gt), truth)
    assert np.median(d) < 0.003 and np.quantile(d, 0.9) < 0.01
    # a single rigid motion of the root does not explain the re-articulated limbs
    rigid = rigid_truth(cloud.points[ok], s_ev.gt.world_from_object, t_ev.gt.world_from_object)
    assert np.quantile(distance_to_surface(object_surface(t_ev.gt), rigid), 0.9) > np.quantile(d, 0.9)


def test_tiny_end_to_end_run(tmp_path, cache):
    tasks = default_tasks("test", 1, ["box1"])
    base = FitConfig(refine=RefineConfig(iterations=30, batch_pairs=64))
    methods = method_configs(["rgb"], ["sparsedff", "dff"], base)
    rows = corr.run_corr_bench(tasks, methods, [0.0], [0], cache.root, QuerySpec(n_object=100, n_grasp=50), W, H)
    assert {(r["method"], r["queries"]) for r in rows} == {(m, q) for m in methods for q in ("object", "grasp")}
    for r in rows:
        assert "error" not in r and r["task"] == "box1" and r["n"] > 0
        assert 0 <= r["median_cm"] < 30 and 0 <= r["within_5cm"] <= 1 and r["part_acc"] is not None
    assert next(r for r in rows if r["method"] == "rgb/dff")["seed"] is None
    text = format_markdown(rows)
    assert "box1" in text and "rgb/sparsedff" in text and "| method |" in text

    corr.main_corr(tmp_path / "out", tasks=["box1"], backbones=["rgb"], methods=["dff"], noise=[0.0], poses=1,
                   width=W, height=H, cache=cache.root, quiet=True, command="sparsedff bench corr --tasks box1")
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert results["bench"] == "corr" and results["rows"] and results["config"]["width"] == W
    report = (tmp_path / "out" / "report.md").read_text()
    assert "box1" in report
    assert report.splitlines()[:3] == ["# Correspondence benchmark", "", "Reproduce: `sparsedff bench corr --tasks box1`"]


def test_the_cli_passes_its_command_line_to_the_report(tmp_path, monkeypatch):
    from sparsedff.cli import main

    seen = {}
    monkeypatch.setattr(corr, "main_corr", lambda out, **kw: seen.update(kw))
    args = ["bench", "corr", "--tasks", "box1", "--quiet", "--out", str(tmp_path / "o")]
    monkeypatch.setattr("sys.argv", ["/somewhere/bin/sparsedff", *args])
    assert main(args) == 0
    assert seen["command"] == f"sparsedff bench corr --tasks box1 --quiet --out {tmp_path / 'o'}"
    monkeypatch.setattr("sys.argv", ["pytest"])  # called as a library: no command to quote
    assert main(args) == 0 and seen["command"] is None


def test_an_unknown_split_is_one_line_naming_the_flag(tmp_path):
    with pytest.raises(InputError) as info:
        corr.main_corr(tmp_path / "out", split="train", quiet=True)
    assert info.value.source == "--split" and "'val' or 'test'" in info.value.problem
    assert not (tmp_path / "out").exists()
