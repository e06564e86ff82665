"""The weights-free descriptor candidates: shapes, determinism, references and invariances."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from skimage.feature import daisy

from sparsedff.features.base import FeatureMap, lift, sample
from sparsedff.features.registry import make_backbone
from sparsedff.features.offline import (
    CombinedBackbone,
    CombinedConfig,
    FpfhColorBackbone,
    FpfhColorConfig,
    LabDaisyBackbone,
    LabDaisyConfig,
    dense_daisy,
    grid_positions,
    lab_image,
    masked_blur,
)
from sparsedff.scene.geometry import backproject, fuse
from sparsedff.scene.types import RGBDView

from feature_synth import BALL_CENTER, CAMERA_EYES, look_at, render_view


def random_rigid(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    T = np.eye(4)
    T[:3, :3] = q
    T[:3, 3] = rng.uniform(-1, 1, 3)
    return T


@pytest.fixture(scope="module")
def view() -> RGBDView:
    return render_view("cam0", look_at(CAMERA_EYES[0], BALL_CENTER), 96, 128)


EXPECTED_DIMS = {"rgb": 3, "lab-daisy": 220, "fpfh-color": 70, "combined": 290}


@pytest.mark.parametrize("name", sorted(EXPECTED_DIMS))
def test_shapes_and_determinism(name: str, view: RGBDView) -> None:
    backbone = make_backbone(name)
    assert backbone.dim == EXPECTED_DIMS[name]
    a = backbone.extract(view)
    b = make_backbone(name).extract(view)
    assert isinstance(a, FeatureMap) and a.dim == backbone.dim
    assert a.features.dtype == np.float32 and np.all(np.isfinite(a.features))
    if name in ("rgb", "fpfh-color"):
        assert a.shape[:2] == (96, 128) and a.stride == (1.0, 1.0) and a.offset == (0.0, 0.0)
    else:
        assert a.shape[:2] == (len(grid_positions(96, 4)), len(grid_positions(128, 4)))
        assert a.stride == (4.0, 4.0) and a.offset == (0.0, 0.0)
    np.testing.assert_array_equal(a.features, b.features)


def test_grid_covers_the_image() -> None:
    for size in (1, 2, 5, 8, 9, 480, 640):
        g = grid_positions(size, 4)
        assert g[0] == 0 and g[-1] >= size - 1 and (len(g) == 1 or g[-2] < size - 1)


def test_dense_daisy_matches_skimage(rng: np.random.Generator) -> None:
    gray = rng.random((90, 100)).astype(np.float32)
    radius, step = 9, 3
    ref = daisy(
        gray, step=step, radius=radius, rings=2, histograms=6, orientations=8, normalization="off"
    )
    rows = radius + step * np.arange(ref.shape[0])
    cols = radius + step * np.arange(ref.shape[1])
    got = dense_daisy(gray, rows, cols, radius, rings=2, histograms=6, orientations=8)
    assert got.shape == ref.shape == (len(rows), len(cols), 104)
    # Away from the borders (where the two extend the image differently) they are the same:
    # a descriptor reads pixels up to radius + 4 σ_max = 3 radius away from its centre.
    reach = 3 * radius + 1
    ri = (rows >= reach) & (rows <= 89 - reach)
    ci = (cols >= reach) & (cols <= 99 - reach)
    assert ri.sum() >= 5 and ci.sum() >= 5
    np.testing.assert_allclose(got[np.ix_(ri, ci)], ref[np.ix_(ri, ci)], rtol=1e-4, atol=1e-6)


def test_masked_blur_ignores_outside_pixels(rng: np.random.Generator) -> None:
    img = rng.random((30, 40, 3)).astype(np.float32)
    support = np.zeros((30, 40), dtype=bool)
    support[5:20, 8:30] = True
    img[support] = [0.2, 0.5, 0.7]
    out = masked_blur(img, support, 4.0)
    inside = np.broadcast_to([0.2, 0.5, 0.7], (int(support.sum()), 3))
    np.testing.assert_allclose(out[support], inside, atol=1e-5)
    other = img.copy()
    other[~support] = rng.random((int((~support).sum()), 3))
    np.testing.assert_allclose(masked_blur(other, support, 4.0), out, atol=1e-6)


def with_background(view: RGBDView, rng: np.random.Generator) -> RGBDView:
    color = view.color.copy()
    outside = ~view.mask
    color[outside] = rng.integers(0, 256, size=(int(outside.sum()), 3), dtype=np.uint8)
    return replace(view, color=color)


def test_lab_daisy_ignores_the_background_outside_the_mask(
    view: RGBDView, rng: np.random.Generator
) -> None:
    backbone = make_backbone("lab-daisy")
    a = backbone.extract(view).features
    b = backbone.extract(with_background(view, rng)).features
    np.testing.assert_allclose(a, b, atol=1e-5)
    unmasked = make_backbone("lab-daisy", use_mask=False)
    other = unmasked.extract(with_background(view, rng)).features
    assert not np.allclose(unmasked.extract(view).features, other, atol=1e-3)


def test_lab_daisy_group_scaling(view: RGBDView) -> None:
    cfg = LabDaisyConfig()
    f = LabDaisyBackbone(cfg).extract(view).features
    daisy_part = f[..., 12:].reshape(f.shape[0], f.shape[1], 2, 104)
    norms = np.linalg.norm(daisy_part, axis=-1)
    assert norms.max() <= 1 / np.sqrt(2) + 1e-5
    textured = norms > 0.5 / np.sqrt(2)
    assert textured.mean() > 0.2
    coarse = f[..., 9:12] * np.sqrt(4)
    rr = np.minimum(grid_positions(96, 4), 95)[:, None]
    cc = np.minimum(grid_positions(128, 4), 127)[None, :]
    lab = lab_image(view.color)
    inside = view.mask[rr, cc]
    np.testing.assert_allclose(
        coarse[inside].mean(axis=0), lab[view.mask].mean(axis=0), atol=0.05
    )
    heavy = LabDaisyBackbone(replace(cfg, color_weight=3.0)).extract(view).features
    np.testing.assert_allclose(heavy[..., :12], 3 * f[..., :12], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(heavy[..., 12:], f[..., 12:], atol=1e-6)


def test_fpfh_is_invariant_to_the_camera_pose_except_height(
    view: RGBDView, rng: np.random.Generator
) -> None:
    backbone = FpfhColorBackbone()
    a, described = backbone.pixel_features(view)
    moved = replace(view, cam_to_world=random_rigid(rng) @ view.cam_to_world)
    b, described_b = backbone.pixel_features(moved)
    np.testing.assert_array_equal(described, described_b)
    assert described.sum() == view.mask.sum()
    np.testing.assert_allclose(a[..., :66], b[..., :66], atol=1e-5)
    np.testing.assert_allclose(a[..., 67:], b[..., 67:], atol=1e-6)
    assert not np.allclose(a[described, 66], b[described, 66], atol=1e-3)
    z = backproject(view)
    zmap = np.zeros(view.depth_m.shape)
    zmap[z.pixels[:, 1], z.pixels[:, 0]] = z.points[:, 2]
    np.testing.assert_allclose(a[described, 66], zmap[described] / 0.1, atol=1e-5)
    assert np.all(a[~described] == 0)


def test_fpfh_zero_without_depth_and_distinguishes_shapes(view: RGBDView) -> None:
    depth = view.depth_m.copy()
    holes = view.mask.copy()
    holes[:, : view.width // 2] = False
    depth[holes] = 0.0
    f, described = FpfhColorBackbone().pixel_features(replace(view, depth_m=depth))
    assert not described[holes].any() and np.all(f[holes] == 0)

    whole = FpfhColorBackbone(FpfhColorConfig(use_mask=False)).extract(view).features
    table = (view.depth_m > 0) & ~view.mask
    # Table pixels far from the ball: flat, so nearly the same FPFH everywhere.
    ball_px = np.argwhere(view.mask).mean(axis=0)
    rows, cols = np.nonzero(table)
    far = np.hypot(rows - ball_px[0], cols - ball_px[1]) > 40
    flat = whole[rows[far], cols[far], :33]
    ball = whole[view.mask, :33]
    spread_flat = np.linalg.norm(flat - np.median(flat, axis=0), axis=1).mean()
    gap = np.linalg.norm(np.median(ball, axis=0) - np.median(flat, axis=0))
    assert gap > 3 * spread_flat


def test_combined_concatenates_both_parts(view: RGBDView) -> None:
    cfg = CombinedConfig(lab_daisy_weight=2.0, fpfh_weight=0.5)
    comb = CombinedBackbone(cfg).extract(view)
    ld = LabDaisyBackbone(cfg.lab_daisy).extract(view)
    full, described = FpfhColorBackbone(cfg.fpfh).pixel_features(view)
    np.testing.assert_allclose(comb.features[..., :220], 2.0 * ld.features, rtol=1e-6)
    rr = np.minimum(grid_positions(96, 4), 95)
    cc = np.minimum(grid_positions(128, 4), 127)
    cells = described[np.ix_(rr, cc)]
    np.testing.assert_allclose(
        comb.features[..., 220:][cells], 0.5 * full[np.ix_(rr, cc)][cells], rtol=1e-6, atol=1e-7
    )
    # Cells without depth take their nearest described pixel's values, never zeros.
    assert np.all(np.abs(comb.features[..., 220:][~cells]).sum(axis=-1) > 0)


def test_lift_of_offline_features_on_a_fused_cloud(make_scene) -> None:
    scene = make_scene(2)
    cloud = fuse(scene, use_mask=True)
    feats = lift(scene, cloud, make_backbone("fpfh-color"))
    assert feats.shape == (len(cloud), 70)
    assert np.all(np.abs(feats).sum(axis=1) > 0)
    first = cloud.view_id == 0
    fmap = make_backbone("fpfh-color").extract(scene.views[0])
    np.testing.assert_allclose(feats[first], sample(fmap, cloud.pixel[first]), atol=0)
