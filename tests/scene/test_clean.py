"""Table removal, outlier removal, voxel down-sampling and normals keep real, traceable points."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from pykdtree.kdtree import KDTree

from scene_synth import expected_points

from sparsedff.errors import InputError
from sparsedff.scene import (
    CloudConfig,
    PointCloud,
    camera_centers,
    estimate_normals,
    fit_table_plane,
    fuse,
    prepare_cloud,
    remove_outliers,
    remove_table_plane,
    voxel_downsample,
)


def sphere_distance(points: np.ndarray, synth_scene) -> np.ndarray:
    return np.abs(np.linalg.norm(points - synth_scene.center, axis=1) - synth_scene.radius)


def fake_cloud(points: np.ndarray) -> PointCloud:
    n = len(points)
    return PointCloud(
        points=points,
        colors=np.zeros((n, 3), np.uint8),
        view_id=np.zeros(n, np.int64),
        pixel=np.stack([np.arange(n), np.zeros(n, np.int64)], axis=1),
    )


def assert_traceable(cloud: PointCloud, scene) -> None:
    """Every point is the back-projection of its (view_id, pixel), with that pixel's colour."""
    np.testing.assert_allclose(cloud.points, expected_points(cloud, scene), atol=1e-12)
    for i, view in enumerate(scene.views):
        sel = cloud.view_id == i
        np.testing.assert_array_equal(
            cloud.colors[sel], view.color[cloud.pixel[sel, 1], cloud.pixel[sel, 0]]
        )


@pytest.mark.parametrize("up", [(0.0, 0.0, 1.0), None])
def test_table_removal_removes_the_plane_and_keeps_the_sphere(synth, up):
    s = synth(width=120, height=90)
    cloud = fuse(s.scene)
    on_sphere = sphere_distance(cloud.points, s) < 1e-9
    assert on_sphere.sum() > 500 and (~on_sphere).sum() > 5000
    plane = fit_table_plane(cloud, up=up)
    assert plane is not None
    assert plane.normal[2] > 0.9999 and abs(plane.offset) < 1e-9
    kept = remove_table_plane(cloud, up=up)
    assert len(kept) == on_sphere.sum()
    assert sphere_distance(kept.points, s).max() < 1e-9
    assert_traceable(kept, s.scene)


def test_table_removal_drops_points_below_the_table(synth, rng):
    s = synth()
    cloud = fuse(s.scene)
    below = fake_cloud(np.column_stack([rng.uniform(-0.1, 0.1, (200, 2)), rng.uniform(
        -0.1, -0.01, 200)]))
    both = PointCloud.concatenate([cloud, below])
    kept = remove_table_plane(both, up=(0, 0, 1))
    assert kept.points[:, 2].min() > 0.005
    kept_both_sides = remove_table_plane(both, up=(0, 0, 1), remove_below=False)
    assert (kept_both_sides.points[:, 2] < 0).sum() == 200


def test_up_hint_rejects_a_larger_tilted_plane(rng):
    n_wall, n_table, n_obj = 6000, 3000, 800
    wall = np.column_stack([rng.uniform(-0.3, 0.3, n_wall), np.full(n_wall, 0.3),
                            rng.uniform(0.0, 0.5, n_wall)])
    table = np.column_stack([rng.uniform(-0.3, 0.3, (n_table, 2)), np.zeros(n_table)])
    obj = rng.normal([0, 0, 0.1], 0.02, (n_obj, 3))
    cloud = fake_cloud(np.concatenate([wall, table, obj]))
    no_hint = fit_table_plane(cloud)
    assert abs(no_hint.normal[1]) > 0.999
    hinted = fit_table_plane(cloud, up=(0, 0, 1))
    assert hinted.normal[2] > 0.999 and abs(hinted.offset) < 1e-6
    near = np.abs(np.concatenate([wall, table, obj])[:, 2]) <= 0.005
    assert hinted.inliers == int(near.sum())


def test_up_hint_rejects_a_plane_with_most_points_below(rng):
    """The top face of a box is horizontal but everything else is below it."""
    top = np.column_stack([rng.uniform(-0.2, 0.2, (5000, 2)), np.full(5000, 0.2)])
    below = rng.uniform([-0.2, -0.2, 0.0], [0.2, 0.2, 0.15], (3000, 3))
    cloud = fake_cloud(np.concatenate([top, below]))
    assert fit_table_plane(cloud, up=(0, 0, 1)) is None
    assert len(remove_table_plane(cloud, up=(0, 0, 1))) == len(cloud)


def test_outlier_removal_drops_injected_outliers(synth, rng):
    s = synth(width=120, height=90)
    cloud = fuse(s.scene)
    outliers = rng.uniform([-0.15, -0.15, 0.12], [0.15, 0.15, 0.25], (40, 3))
    both = PointCloud.concatenate([cloud, fake_cloud(outliers)])
    kept = remove_outliers(both, nb_neighbors=20, std_ratio=2.0)
    kept_set = {tuple(p) for p in kept.points}
    assert not any(tuple(p) in kept_set for p in outliers)
    assert len(kept) >= 0.95 * len(cloud)
    assert_traceable(kept, s.scene)


@pytest.mark.parametrize("voxel_m", [0.004, 0.011])
def test_voxel_downsample_keeps_correspondence_and_bounds_spacing(synth, voxel_m):
    s = synth(width=120, height=90)
    cloud = fuse(s.scene)
    down = voxel_downsample(cloud, voxel_m)
    assert 0 < len(down) < len(cloud)
    assert_traceable(down, s.scene)
    keys = np.floor(down.points / voxel_m).astype(np.int64)
    assert len(np.unique(keys, axis=0)) == len(down)
    all_keys = np.floor(cloud.points / voxel_m).astype(np.int64)
    assert len(np.unique(all_keys, axis=0)) == len(down)
    dist, _ = KDTree(down.points).query(cloud.points, k=1)
    assert dist.max() <= np.sqrt(3) * voxel_m + 1e-12
    assert set(np.unique(down.view_id)) <= set(range(len(s.scene.views)))


def test_voxel_downsample_picks_the_point_nearest_the_centroid(rng):
    points = rng.uniform(0, 0.05, (400, 3))
    cloud = fake_cloud(points)
    voxel = 0.01
    down = voxel_downsample(cloud, voxel)
    keys = np.floor(points / voxel).astype(np.int64)
    expected = []
    for key in np.unique(keys, axis=0):
        members = np.flatnonzero(np.all(keys == key, axis=1))
        centroid = points[members].mean(axis=0)
        expected.append(members[np.argmin(np.linalg.norm(points[members] - centroid, axis=1))])
    np.testing.assert_array_equal(down.pixel[:, 0], np.sort(expected))
    with pytest.raises(ValueError):
        voxel_downsample(cloud, 0.0)


def test_normals_face_their_cameras(synth):
    s = synth(width=120, height=90)
    cloud = fuse(s.scene)
    with_n = estimate_normals(cloud, radius=0.01, camera_centers=camera_centers(s.scene))
    n = with_n.normals
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    to_cam = camera_centers(s.scene)[cloud.view_id] - cloud.points
    assert np.all(np.sum(n * to_cam, axis=1) >= 0)
    on_sphere = sphere_distance(cloud.points, s) < 1e-9
    table = ~on_sphere & (np.linalg.norm(cloud.points[:, :2] - s.center[:2], axis=1) > 0.08)
    assert np.median(n[table, 2]) > 0.999
    radial = (cloud.points[on_sphere] - s.center) / s.radius
    assert np.median(np.sum(n[on_sphere] * radial, axis=1)) > 0.99
    np.testing.assert_array_equal(with_n.pixel, cloud.pixel)


def test_prepare_cloud_pipeline(synth):
    s = synth(width=120, height=90)
    config = CloudConfig(voxel_m=0.003, normals_radius_m=0.01)
    cloud = prepare_cloud(s.scene, config)
    assert len(cloud) > 100
    assert sphere_distance(cloud.points, s).max() < 1e-9
    assert cloud.normals is not None
    assert_traceable(cloud, s.scene)
    assert CloudConfig.model_validate(json.loads(config.model_dump_json())) == config
    default = prepare_cloud(s.scene)
    assert default.normals is None and len(default) > 50


def test_prepare_cloud_with_mask_and_no_table_step(synth):
    s = synth()
    cloud = prepare_cloud(
        s.scene, CloudConfig(use_mask=True, remove_table=False, voxel_m=None,
                             remove_outliers=False)
    )
    assert len(cloud) == sum(int(v.mask.sum()) for v in s.scene.views)
    zero_voxel = CloudConfig(use_mask=True, remove_table=False, voxel_m=0.0, remove_outliers=False)
    assert len(prepare_cloud(s.scene, zero_voxel)) == len(cloud)


def test_prepare_cloud_reports_an_empty_stage(synth, tmp_path):
    s = synth()
    flat = tuple(
        replace(v, mask=(v.depth_m > 0) & ~v.mask) for v in s.scene.views
    )
    scene = replace(s.scene, views=flat, path=tmp_path / "flat")
    with pytest.raises(InputError) as info:
        prepare_cloud(scene, CloudConfig(use_mask=True))
    assert info.value.source == str(tmp_path / "flat")
    assert "no points left after table removal" in info.value.problem


def test_config_rejects_bad_values():
    with pytest.raises(ValueError):
        CloudConfig(voxel_m=-1.0)
    with pytest.raises(ValueError):
        CloudConfig(unknown=1)
