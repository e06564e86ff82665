"""The correspondence benchmark's metrics and ground-truth mappings (``sparsedff.bench.corr_metrics``)
on random arrays, against naive per-point references. Nothing here imports the simulator."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from sparsedff.bench.corr_metrics import (
    axis_errors,
    body_truth,
    error_metrics,
    part_accuracy,
    pixel_labels,
    rigid_truth,
    view_consistency,
)
from sparsedff.transforms import make_transform_np, yaw_matrix_np


def _yaw_pose(yaw_deg: float, t: tuple[float, float, float]) -> np.ndarray:
    return make_transform_np(yaw_matrix_np(yaw_deg), np.asarray(t, dtype=np.float64))


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    """A random rigid transform (a proper rotation from the QR decomposition of a Gaussian matrix)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = q, rng.uniform(-0.2, 0.2, 3)
    return T


def _apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """One point through a 4 × 4 transform, in homogeneous coordinates."""
    return (T @ np.append(p, 1.0))[:3]


def test_the_metrics_module_imports_neither_the_simulator_nor_mujoco():
    code = ("import sys, sparsedff.bench.corr_metrics as m, numpy as np\n"
            "m.view_consistency(np.zeros((4, 3)), np.array([0, 0, 1, 1]), np.eye(4, dtype=np.float32))\n"
            "print(sorted(n for n in sys.modules if n == 'mujoco' or n.startswith(('sparsedff.sim', 'sparsedff.hand'))))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "[]", proc.stdout


# ------------------------------------------------------------------------------ ground truth


def test_rigid_truth_of_a_known_motion_gives_zero_error(rng):
    src, tgt = _yaw_pose(30.0, (0.01, -0.02, 0.0)), _yaw_pose(250.0, (-0.05, 0.07, 0.0))
    local = rng.uniform(-0.05, 0.05, (50, 3))
    q = local @ src[:3, :3].T + src[:3, 3]
    truth = rigid_truth(q, src, tgt)
    np.testing.assert_allclose(truth, local @ tgt[:3, :3].T + tgt[:3, 3], atol=1e-12)
    m = error_metrics(np.linalg.norm(truth - truth, axis=1))
    assert m["median_cm"] == 0.0 and m["within_1cm"] == 1.0 and m["n"] == 50


def test_rigid_truth_equals_the_per_point_homogeneous_product(rng):
    src, tgt = _random_pose(rng), _random_pose(rng)
    points = rng.uniform(-0.3, 0.3, (40, 3))
    naive = np.array([_apply(tgt @ np.linalg.inv(src), p) for p in points])
    np.testing.assert_allclose(rigid_truth(points, src, tgt), naive, atol=1e-12)


def test_body_truth_maps_each_body_by_its_own_motion(rng):
    src = [_yaw_pose(0.0, (0, 0, 0)), _yaw_pose(20.0, (0.1, 0, 0))]
    tgt = [_yaw_pose(90.0, (0, 0.05, 0)), _yaw_pose(-40.0, (0.0, 0.2, 0.03))]
    body_local = rng.uniform(-0.02, 0.02, (6, 3))
    body = np.array([0, 1, 1, 0, -1, 1])
    q = np.array([body_local[i] @ src[b][:3, :3].T + src[b][:3, 3] for i, b in enumerate(np.maximum(body, 0))])
    out = body_truth(q, body, src, tgt)
    for i, b in enumerate(body):
        if b < 0:
            assert np.isnan(out[i]).all()
        else:
            np.testing.assert_allclose(out[i], body_local[i] @ tgt[b][:3, :3].T + tgt[b][:3, 3], atol=1e-12)


def test_body_truth_equals_a_per_point_loop_on_random_bodies(rng):
    n_bodies = 4
    src = [_random_pose(rng) for _ in range(n_bodies)]
    tgt = [_random_pose(rng) for _ in range(n_bodies)]
    points = rng.uniform(-0.2, 0.2, (60, 3))
    body = rng.integers(-1, n_bodies, 60)
    out = body_truth(points, body, src, tgt)
    for p, b, o in zip(points, body, out, strict=True):
        if b < 0:
            assert np.isnan(o).all()
        else:
            np.testing.assert_allclose(o, _apply(tgt[b] @ np.linalg.inv(src[b]), p), atol=1e-12)


def test_pixel_labels_reads_each_point_in_its_own_view():
    images = {"a": np.arange(12, dtype=np.uint8).reshape(3, 4), "b": 100 + np.arange(12, dtype=np.uint8).reshape(3, 4)}
    labels = pixel_labels(images, ["a", "b"], np.array([0, 1, 1]), np.array([[3, 0], [0, 2], [1, 1]]))
    assert labels.tolist() == [3, 108, 105]


def test_pixel_labels_equals_a_per_point_lookup(rng):
    names = ["cam0", "cam1", "cam2"]
    images = {n: rng.integers(0, 256, (7, 9)).astype(np.uint8) for n in names}
    view_id = rng.integers(0, 3, 50)
    pixel = np.stack([rng.integers(0, 9, 50), rng.integers(0, 7, 50)], 1)  # (u, v)
    out = pixel_labels(images, names, view_id, pixel)
    assert out.dtype == np.int64
    assert out.tolist() == [int(images[names[v]][u_v[1], u_v[0]]) for v, u_v in zip(view_id, pixel, strict=True)]


# ------------------------------------------------------------------------------ metrics


def test_error_metrics_counts_fractions_and_ignores_nan():
    e = np.array([0.005, 0.015, 0.03, 0.08, np.nan])
    m = error_metrics(e)
    assert m["n"] == 4
    assert m["median_cm"] == pytest.approx(100 * np.median(e[:4]))
    assert (m["within_1cm"], m["within_2cm"], m["within_5cm"]) == (0.25, 0.5, 0.75)
    assert error_metrics([])["median_cm"] is None


def test_error_metrics_equals_a_naive_count(rng):
    e = rng.uniform(0.0, 0.08, 101)
    e[rng.choice(101, 10, replace=False)] = np.nan
    finite = sorted(x for x in e if not math.isnan(x))
    k = len(finite)
    median = finite[k // 2] if k % 2 else (finite[k // 2 - 1] + finite[k // 2]) / 2
    m = error_metrics(e)
    assert m["n"] == k == 91
    assert m["median_cm"] == pytest.approx(100 * median, abs=1e-12)
    for key, r in (("within_1cm", 0.01), ("within_2cm", 0.02), ("within_5cm", 0.05)):
        assert m[key] == pytest.approx(sum(x < r for x in finite) / k, abs=1e-15)
    assert error_metrics([np.nan, np.inf]) == {"n": 0, "median_cm": None, "within_1cm": None, "within_2cm": None, "within_5cm": None}


def test_part_accuracy_counts_only_labelled_queries_of_existing_parts():
    q = np.array([0, 1, 1, 2, 3, 3])
    m = np.array([1, 1, 0, 2, 2, 3])  # a match on background (0) is wrong
    assert part_accuracy(q, m) == (pytest.approx(3 / 5), 5)
    acc, n = part_accuracy(q, m, allowed=[1, 2])  # the target has no part 3
    assert n == 3 and acc == pytest.approx(2 / 3)
    assert part_accuracy([0, 0], [1, 1]) == (None, 0)


@pytest.mark.parametrize("allowed", [None, {1, 3, 4}])
def test_part_accuracy_equals_a_naive_loop(rng, allowed):
    q, m = rng.integers(0, 6, 200), rng.integers(0, 6, 200)
    counted = [(a, b) for a, b in zip(q.tolist(), m.tolist(), strict=True) if a > 0 and (allowed is None or a in allowed)]
    acc, n = part_accuracy(q, m, allowed)
    assert n == len(counted) > 0
    assert acc == pytest.approx(sum(a == b for a, b in counted) / len(counted), abs=1e-15)


def test_axis_errors_separate_rotation_about_the_axis_from_the_rest(rng):
    T = _yaw_pose(70.0, (0.03, -0.04, 0.0))
    r, theta, z = 0.07, rng.uniform(0, 2 * np.pi, 40), rng.uniform(0.0, 0.06, 40)
    local = np.stack([r * np.cos(theta), r * np.sin(theta), z], 1)
    turned = np.stack([r * np.cos(theta + 0.5), r * np.sin(theta + 0.5), z + 0.01], 1)
    world = lambda p: p @ T[:3, :3].T + T[:3, 3]  # noqa: E731
    angle, off = axis_errors(world(local), world(turned), T)
    np.testing.assert_allclose(angle, math.degrees(0.5), atol=1e-9)
    np.testing.assert_allclose(off, 0.01, atol=1e-12)
    angle, _ = axis_errors(world(local), world(-local * [1, 1, -1] + [0, 0, 0]), T)
    np.testing.assert_allclose(angle, 180.0, atol=1e-6)


def test_axis_errors_equal_per_point_cylindrical_coordinates(rng):
    T = _random_pose(rng)
    truth, matched = rng.uniform(-0.1, 0.1, (30, 3)), rng.uniform(-0.1, 0.1, (30, 3))
    angle, off = axis_errors(truth, matched, T)
    inv = np.linalg.inv(T)
    for i, (a, b) in enumerate(zip(truth, matched, strict=True)):
        la, lb = _apply(inv, a), _apply(inv, b)
        d = abs(math.degrees(math.atan2(lb[1], lb[0]) - math.atan2(la[1], la[0]))) % 360.0
        assert angle[i] == pytest.approx(min(d, 360.0 - d), abs=1e-9)
        dr = math.hypot(lb[0], lb[1]) - math.hypot(la[0], la[1])
        assert off[i] == pytest.approx(math.hypot(dr, lb[2] - la[2]), abs=1e-12)


def test_view_consistency_is_one_for_view_independent_features_and_low_for_shuffled(rng):
    grid = np.stack(np.meshgrid(np.arange(10), np.arange(10), [0]), -1).reshape(-1, 3) * 0.02
    points = np.concatenate([grid, grid + 0.001])
    view = np.repeat([0, 1], len(grid))
    feats = np.concatenate([grid, grid]).astype(np.float32) * 10
    assert view_consistency(points, view, feats) == 1.0
    shuffled = np.concatenate([feats[: len(grid)], rng.permutation(feats[len(grid):])])
    assert view_consistency(points, view, shuffled) < 0.2
    assert view_consistency(points[:100], view[:100], feats[:100]) is None  # one view only


def test_view_consistency_equals_a_brute_force_count(rng):
    points = rng.uniform(0.0, 0.05, (150, 3))
    view = rng.integers(0, 3, 150)
    feats = (points[:, :2] * 20 + rng.normal(0, 0.05, (150, 2))).astype(np.float32)
    radius = 0.01
    hits = total = 0
    for i in range(len(points)):
        other = np.flatnonzero(view != view[i])
        if np.linalg.norm(points[other] - points[i], axis=1).min() >= radius:
            continue  # no point of another view nearby: not counted
        j = other[np.argmin(np.linalg.norm(feats[other].astype(np.float64) - feats[i], axis=1))]
        hits += np.linalg.norm(points[j] - points[i]) < radius
        total += 1
    assert 0 < total < len(points) and 0 < hits < total
    assert view_consistency(points, view, feats, radius) == pytest.approx(hits / total, abs=1e-15)
