"""Back-projection, projection and fusion against analytic geometry."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from scene_synth import expected_points, random_K, random_rigid
from sparsedff.errors import InputError
from sparsedff.scene import (
    PointCloud,
    RGBDView,
    Workspace,
    backproject,
    fuse,
    project,
)


def test_backprojected_points_lie_on_the_analytic_surfaces(synth):
    s = synth(width=96, height=72)
    for view in s.scene.views:
        vp = backproject(view)
        on_sphere = view.mask[vp.pixels[:, 1], vp.pixels[:, 0]]
        assert on_sphere.any() and (~on_sphere).any()
        sphere_err = np.abs(np.linalg.norm(vp.points[on_sphere] - s.center, axis=1) - s.radius)
        assert sphere_err.max() < 1e-9
        assert np.abs(vp.points[~on_sphere, 2]).max() < 1e-9


def test_backproject_keeps_exactly_the_valid_pixels(rng):
    h, w = 30, 40
    depth = rng.uniform(0.2, 2.0, (h, w))
    depth[rng.random((h, w)) < 0.2] = 0.0
    depth[0, 0], depth[1, 1], depth[2, 2] = np.nan, np.inf, -1.0
    color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    view = RGBDView("v", color, depth, random_K(rng, w, h), random_rigid(rng))
    vp = backproject(view)
    valid = np.isfinite(depth) & (depth > 0)
    assert len(vp) == valid.sum()
    rows, cols = np.nonzero(valid)
    np.testing.assert_array_equal(vp.pixels, np.stack([cols, rows], axis=1))
    np.testing.assert_array_equal(vp.colors, color[rows, cols])
    assert vp.pixels.dtype == np.int64 and vp.colors.dtype == np.uint8
    assert vp.points.dtype == np.float64


@pytest.mark.parametrize("skew", [0.0, 1.5])
def test_project_inverts_backproject(rng, skew):
    h, w = 48, 64
    K = random_K(rng, w, h)
    K[0, 1] = skew
    T = random_rigid(rng)
    depth = rng.uniform(0.1, 3.0, (h, w))
    view = RGBDView("v", np.zeros((h, w, 3), np.uint8), depth, K, T)
    vp = backproject(view)
    uv, z = project(vp.points, K, T)
    np.testing.assert_allclose(uv, vp.pixels, rtol=0, atol=1e-9)
    np.testing.assert_allclose(z, depth[vp.pixels[:, 1], vp.pixels[:, 0]], rtol=1e-12)


def test_project_marks_points_behind_the_camera(rng):
    T = random_rigid(rng)
    K = random_K(rng, 64, 48)
    behind = T[:3, 3] - T[:3, 2] * 0.5
    front = T[:3, 3] + T[:3, 2] * 0.5
    uv, z = project(np.stack([behind, front]), K, T)
    assert z[0] < 0 < z[1]
    assert np.all(np.isnan(uv[0])) and np.all(np.isfinite(uv[1]))
    np.testing.assert_allclose(uv[1], K[:2, 2], atol=1e-9)


def test_fuse_keeps_view_ids_and_pixels(synth):
    s = synth()
    cloud = fuse(s.scene, crop=False)
    counts = [int((v.depth_m > 0).sum()) for v in s.scene.views]
    assert np.bincount(cloud.view_id).tolist() == counts
    for i, view in enumerate(s.scene.views):
        sel = cloud.view_id == i
        np.testing.assert_array_equal(
            cloud.colors[sel], view.color[cloud.pixel[sel, 1], cloud.pixel[sel, 0]]
        )
        uv, _ = project(cloud.points[sel], view.K, view.cam_to_world)
        np.testing.assert_allclose(uv, cloud.pixel[sel], atol=1e-9)
    np.testing.assert_allclose(cloud.points, expected_points(cloud, s.scene), atol=1e-12)
    assert cloud.normals is None


def test_fuse_crops_to_the_workspace(synth):
    s = synth()
    full = fuse(s.scene, crop=False)
    cropped = fuse(s.scene)
    inside = s.scene.workspace.contains(full.points)
    assert 0 < len(cropped) == inside.sum() < len(full)
    assert s.scene.workspace.contains(cropped.points).all()
    np.testing.assert_array_equal(cropped.pixel, full.pixel[inside])
    np.testing.assert_array_equal(cropped.view_id, full.view_id[inside])
    no_ws = replace(s.scene, workspace=None)
    assert len(fuse(no_ws)) == len(full)


def test_fuse_with_mask_keeps_only_the_object(synth):
    s = synth()
    cloud = fuse(s.scene, use_mask=True, crop=False)
    assert len(cloud) == sum(int(v.mask.sum()) for v in s.scene.views)
    err = np.abs(np.linalg.norm(cloud.points - s.center, axis=1) - s.radius)
    assert err.max() < 1e-9


def test_fuse_mask_requested_but_missing(synth):
    s = synth(masks=False)
    with pytest.raises(InputError) as info:
        fuse(s.scene, use_mask=True)
    assert info.value.source == "scene"
    assert "'cam0' has no mask" in info.value.problem


def test_fuse_empty_after_crop_names_the_scene(synth, tmp_path):
    s = synth()
    far = Workspace(min=(5.0, 5.0, 5.0), max=(6.0, 6.0, 6.0))
    scene = replace(s.scene, workspace=far, path=tmp_path / "sc")
    with pytest.raises(InputError) as info:
        fuse(scene)
    assert info.value.source == str(tmp_path / "sc")
    assert "empty after the workspace crop" in info.value.problem


def test_fuse_empty_mask(synth):
    s = synth()
    views = tuple(replace(v, mask=np.zeros_like(v.mask)) for v in s.scene.views)
    with pytest.raises(InputError, match="fused point cloud is empty"):
        fuse(replace(s.scene, views=views), use_mask=True)


def test_point_cloud_select_keeps_arrays_aligned(rng):
    n = 50
    cloud = PointCloud(
        points=rng.normal(size=(n, 3)),
        colors=rng.integers(0, 256, (n, 3), dtype=np.uint8),
        view_id=rng.integers(0, 4, n),
        pixel=rng.integers(0, 100, (n, 2)),
        normals=rng.normal(size=(n, 3)),
    )
    mask = rng.random(n) < 0.5
    idx = rng.permutation(n)[:10]
    for sel, ref in ((cloud.select(mask), np.flatnonzero(mask)), (cloud.select(idx), idx)):
        np.testing.assert_array_equal(sel.points, cloud.points[ref])
        np.testing.assert_array_equal(sel.colors, cloud.colors[ref])
        np.testing.assert_array_equal(sel.view_id, cloud.view_id[ref])
        np.testing.assert_array_equal(sel.pixel, cloud.pixel[ref])
        np.testing.assert_array_equal(sel.normals, cloud.normals[ref])
    assert len(cloud.select([])) == 0
    assert len(cloud.of_view(2)) == int((cloud.view_id == 2).sum())
    both = PointCloud.concatenate([cloud.select(mask), cloud.select(~mask)])
    assert len(both) == n
    with pytest.raises(ValueError):
        cloud.select(mask[:-1])
    with pytest.raises(ValueError, match="not aligned"):
        PointCloud(cloud.points, cloud.colors[:-1], cloud.view_id, cloud.pixel)
