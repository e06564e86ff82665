"""The correspondence benchmark: metrics, ground-truth mappings, method/evaluation separation, and
a tiny end-to-end run."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import sparsedff  # noqa: F401  (selects the headless GL backend before mujoco is imported)
from sparsedff.bench import corr
from sparsedff.model import FitConfig, PruneConfig
from sparsedff.field.refine import RefineConfig
from sparsedff.methods import METHODS, method_of
from sparsedff.transforms import yaw_matrix_np

W, H = 160, 120


def _pose(yaw_deg: float, t: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = yaw_matrix_np(yaw_deg)
    T[:3, 3] = t
    return T


# ------------------------------------------------------------------------------ metrics


def test_rigid_truth_of_a_known_motion_gives_zero_error(rng):
    src, tgt = _pose(30.0, (0.01, -0.02, 0.0)), _pose(250.0, (-0.05, 0.07, 0.0))
    local = rng.uniform(-0.05, 0.05, (50, 3))
    q = local @ src[:3, :3].T + src[:3, 3]
    truth = corr.rigid_truth(q, src, tgt)
    np.testing.assert_allclose(truth, local @ tgt[:3, :3].T + tgt[:3, 3], atol=1e-12)
    m = corr.error_metrics(np.linalg.norm(truth - truth, axis=1))
    assert m["median_cm"] == 0.0 and m["within_1cm"] == 1.0 and m["n"] == 50


def test_error_metrics_counts_fractions_and_ignores_nan():
    e = np.array([0.005, 0.015, 0.03, 0.08, np.nan])
    m = corr.error_metrics(e)
    assert m["n"] == 4
    assert m["median_cm"] == pytest.approx(100 * np.median(e[:4]))
    assert (m["within_1cm"], m["within_2cm"], m["within_5cm"]) == (0.25, 0.5, 0.75)
    assert corr.error_metrics([])["median_cm"] is None


def test_part_accuracy_counts_only_labelled_queries_of_existing_parts():
    q = np.array([0, 1, 1, 2, 3, 3])
    m = np.array([1, 1, 0, 2, 2, 3])  # a match on background (0) is wrong
    assert corr.part_accuracy(q, m) == (pytest.approx(3 / 5), 5)
    acc, n = corr.part_accuracy(q, m, allowed=[1, 2])  # the target has no part 3
    assert n == 3 and acc == pytest.approx(2 / 3)
    assert corr.part_accuracy([0, 0], [1, 1]) == (None, 0)


def test_axis_errors_separate_rotation_about_the_axis_from_the_rest(rng):
    T = _pose(70.0, (0.03, -0.04, 0.0))
    r, theta, z = 0.07, rng.uniform(0, 2 * np.pi, 40), rng.uniform(0.0, 0.06, 40)
    local = np.stack([r * np.cos(theta), r * np.sin(theta), z], 1)
    turned = np.stack([r * np.cos(theta + 0.5), r * np.sin(theta + 0.5), z + 0.01], 1)
    world = lambda p: p @ T[:3, :3].T + T[:3, 3]  # noqa: E731
    angle, off = corr.axis_errors(world(local), world(turned), T)
    np.testing.assert_allclose(angle, math.degrees(0.5), atol=1e-9)
    np.testing.assert_allclose(off, 0.01, atol=1e-12)
    angle, _ = corr.axis_errors(world(local), world(-local * [1, 1, -1] + [0, 0, 0]), T)
    np.testing.assert_allclose(angle, 180.0, atol=1e-6)


def test_body_truth_maps_each_body_by_its_own_motion(rng):
    src = [_pose(0.0, (0, 0, 0)), _pose(20.0, (0.1, 0, 0))]
    tgt = [_pose(90.0, (0, 0.05, 0)), _pose(-40.0, (0.0, 0.2, 0.03))]
    body_local = rng.uniform(-0.02, 0.02, (6, 3))
    body = np.array([0, 1, 1, 0, -1, 1])
    q = np.array([body_local[i] @ src[b][:3, :3].T + src[b][:3, 3] for i, b in enumerate(np.maximum(body, 0))])
    out = corr.body_truth(q, body, src, tgt)
    for i, b in enumerate(body):
        if b < 0:
            assert np.isnan(out[i]).all()
        else:
            np.testing.assert_allclose(out[i], body_local[i] @ tgt[b][:3, :3].T + tgt[b][:3, 3], atol=1e-12)


def test_pixel_labels_reads_each_point_in_its_own_view():
    images = {"a": np.arange(12, dtype=np.uint8).reshape(3, 4), "b": 100 + np.arange(12, dtype=np.uint8).reshape(3, 4)}
    labels = corr.pixel_labels(images, ["a", "b"], np.array([0, 1, 1]), np.array([[3, 0], [0, 2], [1, 1]]))
    assert labels.tolist() == [3, 108, 105]


def test_view_consistency_is_one_for_view_independent_features_and_low_for_shuffled(rng):
    grid = np.stack(np.meshgrid(np.arange(10), np.arange(10), [0]), -1).reshape(-1, 3) * 0.02
    points = np.concatenate([grid, grid + 0.001])
    view = np.repeat([0, 1], len(grid))
    feats = np.concatenate([grid, grid]).astype(np.float32) * 10
    assert corr.view_consistency(points, view, feats) == 1.0
    shuffled = np.concatenate([feats[: len(grid)], rng.permutation(feats[len(grid):])])
    assert corr.view_consistency(points, view, shuffled) < 0.2
    assert corr.view_consistency(points[:100], view[:100], feats[:100]) is None  # one view only


def test_tasks_keep_validation_and_test_apart():
    val, test = corr.default_tasks("val"), corr.default_tasks("test")
    assert [t.name for t in val] == [t.name for t in test]
    assert {t.name: t.kind for t in test}["bowl1_to_mug"] == "cross-instance"
    for a, b in zip(val, test, strict=True):
        assert a.split == "val" and b.split == "test"
        assert not set(a.targets) & set(b.targets) and a.source != b.source
        for t in b.targets:
            assert 0 <= t.yaw_deg < 360 and max(abs(t.xy[0]), abs(t.xy[1])) <= corr.XY_RANGE_M
    assert corr.default_tasks("test", 2) == corr.default_tasks("test", 2)  # deterministic
    with pytest.raises(ValueError, match="unknown task"):
        corr.default_tasks("test", names=["nope"])


def test_method_configs_are_the_registered_methods_on_each_backbone():
    methods = corr.method_configs(["rgb"])
    assert list(methods) == [f"rgb/{m}" for m in METHODS]
    assert [method_of(c) for c in methods.values()] == list(METHODS)
    naive = methods["rgb/dff"]
    assert naive.refine is None and not naive.prune.enabled and naive.backbone == "rgb"


# ------------------------------------------------------------------------------ scenes


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> corr.SceneCache:
    return corr.SceneCache(tmp_path_factory.mktemp("corr-cache"))


def test_cached_scene_separates_the_method_side_from_ground_truth(cache):
    entry = cache.scene(corr.SceneSpec("box1", 20.0).request(0.0, W, H))
    assert (entry.scene_dir / "scene.json").is_file()
    assert not (entry.scene_dir / "gt.json").exists() and not (entry.scene_dir / "gt").exists()
    assert (entry.eval_dir / "gt.json").is_file()
    from sparsedff.sim.groundtruth import load_ground_truth

    assert load_ground_truth(entry.eval_dir).part_labels("cam0").shape == (H, W)
    again = cache.scene(corr.SceneSpec("box1", 20.0).request(0.0, W, H))
    assert again.key == entry.key


def test_bench_fit_and_apply_equal_the_pipeline_on_a_scene_without_ground_truth(cache):
    from sparsedff.pipeline import fit, scene_features
    from sparsedff.scene.io import read_scene

    task = corr.CorrTask("box1", "rigid", corr.SceneSpec("box1", 20.0), (corr.SceneSpec("box1", 120.0, (0.03, 0.0), seed=7),))
    src = cache.scene(task.source.request(0.0, W, H))
    tgt = cache.scene(task.targets[0].request(0.0, W, H))
    config = FitConfig(backbone="rgb", refine=RefineConfig(iterations=20, batch_pairs=32), prune=PruneConfig())
    demo = corr.demo_pose(task)
    model = fit(read_scene(src.scene_dir), demo, config)  # the scene directory has no gt.json
    cloud, raw, opts = cache.features(src, config)
    mine = corr.fit_features(cloud, raw, config, demo, opts)
    np.testing.assert_array_equal(mine.source.points, model.source.points)
    np.testing.assert_allclose(mine.source.features, model.source.features, atol=1e-6)
    assert mine.delta == pytest.approx(model.delta)
    ref = scene_features(model, read_scene(tgt.scene_dir))
    applied = corr.apply_features(mine, *cache.features(tgt, config)[:2])
    np.testing.assert_array_equal(applied.cloud.points, ref.cloud.points)
    np.testing.assert_array_equal(applied.cloud.pixel, ref.cloud.pixel)
    np.testing.assert_allclose(applied.features, ref.features, atol=1e-6)


def test_body_local_ground_truth_lands_on_the_reposed_toy(cache):
    """Source cloud points of a toy, mapped body by body, lie on the target's surface."""
    from sparsedff.sim.groundtruth import distance_to_surface, object_surface

    src = cache.scene(corr.SceneSpec("small_bear", 0.0, articulation=1).request(0.0, W, H))
    tgt = cache.scene(corr.SceneSpec("small_bear", 150.0, (0.04, -0.02), articulation=2, seed=3).request(0.0, W, H))
    s_ev, t_ev = corr._Eval.load(src.eval_dir), corr._Eval.load(tgt.eval_dir)
    cloud, names = cache.cloud(src, FitConfig())
    body = corr.pixel_labels(s_ev.bodies, names, cloud.view_id, cloud.pixel) - 1
    ok = body >= 0
    assert len(np.unique(body[ok])) >= 3
    truth = corr.body_truth(cloud.points[ok], body[ok], s_ev.body_poses(), t_ev.body_poses())
    d = distance_to_surface(object_surface(t_ev.gt), truth)
    assert np.median(d) < 0.003 and np.quantile(d, 0.9) < 0.01
    # a single rigid motion of the root does not explain the re-articulated limbs
    rigid = corr.rigid_truth(cloud.points[ok], s_ev.gt.world_from_object, t_ev.gt.world_from_object)
    assert np.quantile(distance_to_surface(object_surface(t_ev.gt), rigid), 0.9) > np.quantile(d, 0.9)


def test_tiny_end_to_end_run(tmp_path, cache):
    tasks = corr.default_tasks("test", 1, ["box1"])
    base = FitConfig(refine=RefineConfig(iterations=30, batch_pairs=64))
    methods = corr.method_configs(["rgb"], ["sparsedff", "dff"], base)
    rows = corr.run_corr_bench(tasks, methods, [0.0], [0], cache.root, corr.QuerySpec(n_object=100, n_grasp=50), W, H)
    assert {(r["method"], r["queries"]) for r in rows} == {(m, q) for m in methods for q in ("object", "grasp")}
    for r in rows:
        assert "error" not in r and r["task"] == "box1" and r["n"] > 0
        assert 0 <= r["median_cm"] < 30 and 0 <= r["within_5cm"] <= 1 and r["part_acc"] is not None
    assert next(r for r in rows if r["method"] == "rgb/dff")["seed"] is None
    text = corr.format_markdown(rows)
    assert "box1" in text and "rgb/sparsedff" in text and "| method |" in text

    corr.main_corr(tmp_path / "out", tasks=["box1"], backbones=["rgb"], methods=["dff"], noise=[0.0], poses=1,
                   width=W, height=H, cache=cache.root, quiet=True)
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert results["bench"] == "corr" and results["rows"] and results["config"]["width"] == W
    assert "box1" in (tmp_path / "out" / "report.md").read_text()
