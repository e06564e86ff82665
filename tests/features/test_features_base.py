"""FeatureMap, bilinear sampling, lifting onto view points, and the backbone registry."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from sparsedff.errors import InputError
from sparsedff.features.base import Backbone, FeatureMap, lift, sample
from sparsedff.features.registry import BACKBONE_NAMES, make_backbone
from sparsedff.scene.geometry import PointCloud, fuse
from sparsedff.scene.types import RGBDView, Scene


def random_map(rng: np.random.Generator) -> FeatureMap:
    h, w, c = (int(x) for x in rng.integers(2, 9, size=3))
    stride = (float(rng.uniform(1.0, 16.0)), float(rng.uniform(1.0, 16.0)))
    offset = (float(rng.uniform(-3.0, 8.0)), float(rng.uniform(-3.0, 8.0)))
    return FeatureMap(rng.standard_normal((h, w, c)).astype(np.float32), stride, offset)


def test_featuremap_normalises_stride_and_default_offset(rng: np.random.Generator) -> None:
    feats = rng.standard_normal((3, 4, 5))
    fmap = FeatureMap(feats, stride=14.0)
    assert fmap.features.dtype == np.float32 and fmap.features.flags.c_contiguous
    assert fmap.stride == (14.0, 14.0)
    assert fmap.offset == (6.5, 6.5)
    assert fmap.shape == (3, 4, 5) and fmap.dim == 5
    assert FeatureMap(feats).offset == (0.0, 0.0)
    anis = FeatureMap(feats, stride=(14.88, 15.0))
    assert anis.offset == pytest.approx(((14.88 - 1) / 2, 7.0))
    centers = anis.cell_centers()
    assert centers.shape == (3, 4, 2)
    assert centers[2, 3] == pytest.approx((6.94 + 3 * 14.88, 7.0 + 2 * 15.0))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"features": np.zeros((3, 4))},
        {"features": np.zeros((0, 4, 2))},
        {"features": np.zeros((3, 4, 2)), "stride": 0.0},
        {"features": np.zeros((3, 4, 2)), "stride": (1.0, 2.0, 3.0)},
    ],
)
def test_featuremap_rejects_bad_inputs(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        FeatureMap(**kwargs)


def test_sample_at_cell_centres_returns_cell_values(rng: np.random.Generator) -> None:
    for _ in range(5):
        fmap = random_map(rng)
        centers = fmap.cell_centers().reshape(-1, 2)
        got = sample(fmap, centers)
        np.testing.assert_allclose(got, fmap.features.reshape(-1, fmap.dim), rtol=0, atol=1e-5)


def test_sample_midpoints_are_averages(rng: np.random.Generator) -> None:
    fmap = random_map(rng)
    f = fmap.features.astype(np.float64)
    c = fmap.cell_centers()
    c_dim = fmap.dim

    def check(points: np.ndarray, expected: np.ndarray) -> None:
        got = sample(fmap, points.reshape(-1, 2))
        np.testing.assert_allclose(got, expected.reshape(-1, c_dim), atol=1e-5)

    check((c[:, :-1] + c[:, 1:]) / 2, (f[:, :-1] + f[:, 1:]) / 2)
    check((c[:-1] + c[1:]) / 2, (f[:-1] + f[1:]) / 2)
    check((c[:-1, :-1] + c[1:, 1:]) / 2, (f[:-1, :-1] + f[:-1, 1:] + f[1:, :-1] + f[1:, 1:]) / 4)


def test_sample_matches_reference_bilinear_with_clamping(rng: np.random.Generator) -> None:
    fmap = random_map(rng)
    h, w, _ = fmap.shape
    su, sv = fmap.stride
    ou, ov = fmap.offset
    u = rng.uniform(ou - 3 * su, ou + (w + 2) * su, 500)
    v = rng.uniform(ov - 3 * sv, ov + (h + 2) * sv, 500)
    uv = np.stack([u, v], axis=1)
    got = sample(fmap, uv)
    coords = np.stack([(uv[:, 1] - ov) / sv, (uv[:, 0] - ou) / su])
    coords = np.clip(coords, 0, np.array([[h - 1], [w - 1]]))
    planes = fmap.features.astype(np.float64)
    ref = np.stack(
        [ndimage.map_coordinates(planes[..., k], coords, order=1) for k in range(fmap.dim)], axis=1
    )
    assert got.dtype == np.float32 and got.shape == (500, fmap.dim)
    np.testing.assert_allclose(got, ref, atol=1e-5)


def test_sample_edge_cases(rng: np.random.Generator) -> None:
    fmap = FeatureMap(rng.standard_normal((1, 1, 4)), stride=8.0)
    out = sample(fmap, np.array([[0, 0], [100, -50]]))
    np.testing.assert_array_equal(out, np.repeat(fmap.features.reshape(1, 4), 2, axis=0))
    assert sample(fmap, np.zeros((0, 2))).shape == (0, 4)
    ints = sample(FeatureMap(rng.standard_normal((5, 6, 2))), np.array([[3, 2]], dtype=np.int64))
    assert ints.shape == (1, 2)
    with pytest.raises(ValueError):
        sample(fmap, np.array([[np.nan, 0.0]]))


class CoordinateBackbone:
    """Test backbone: a stride-3 map whose value is an affine function of (view, u, v).

    Bilinear interpolation reproduces affine functions exactly, so a point's lifted feature
    must be ``(k, u, v)`` for view ``k`` at pixel ``(u, v)``, wherever it lies between centres.
    """

    name = "coords"
    dim = 3

    def __init__(self, scene: Scene) -> None:
        self.index = {id(v): k for k, v in enumerate(scene.views)}
        self.calls: list[int] = []

    def extract(self, view: RGBDView) -> FeatureMap:
        k = self.index[id(view)]
        self.calls.append(k)
        stride, offset = 3.0, (-1.0, -1.0)
        hh = int(np.ceil(view.height / stride)) + 1
        ww = int(np.ceil(view.width / stride)) + 1
        jj, ii = np.meshgrid(np.arange(ww), np.arange(hh))
        u, v = offset[0] + stride * jj, offset[1] + stride * ii
        feats = np.stack([np.full(jj.shape, k), u, v], -1)
        return FeatureMap(feats.astype(np.float32), stride, offset)


def test_lift_uses_each_points_own_view_and_pixel(make_scene, rng: np.random.Generator) -> None:
    scene = make_scene(3)
    cloud = fuse(scene)
    order = rng.permutation(len(cloud))
    cloud = cloud.select(order)
    backbone = CoordinateBackbone(scene)
    feats = lift(scene, cloud, backbone)
    assert feats.shape == (len(cloud), 3) and feats.dtype == np.float32
    np.testing.assert_allclose(feats[:, 0], cloud.view_id, atol=1e-5)
    np.testing.assert_allclose(feats[:, 1:], cloud.pixel, atol=1e-3)
    assert sorted(backbone.calls) == [0, 1, 2]


def test_lift_rgb_equals_point_colours(make_scene) -> None:
    scene = make_scene(3)
    cloud = fuse(scene)
    feats = lift(scene, cloud, make_backbone("rgb"))
    np.testing.assert_allclose(feats, cloud.colors / 255.0, atol=1e-6)


def test_lift_skips_views_without_points_and_handles_empty(make_scene) -> None:
    scene = make_scene(3)
    cloud = fuse(scene)
    only_two = cloud.select(cloud.view_id == 2)
    backbone = CoordinateBackbone(scene)
    feats = lift(scene, only_two, backbone)
    assert backbone.calls == [2]
    np.testing.assert_allclose(feats[:, 0], 2, atol=1e-5)
    assert lift(scene, PointCloud.empty(), backbone).shape == (0, 3)


def test_lift_rejects_out_of_range_view_ids(make_scene) -> None:
    scene = make_scene(2)
    cloud = fuse(scene)
    bad = PointCloud(cloud.points, cloud.colors, np.where(cloud.view_id == 1, 5, 0), cloud.pixel)
    with pytest.raises(ValueError, match="view ids"):
        lift(scene, bad, make_backbone("rgb"))


class WrongDim(CoordinateBackbone):
    dim = 4


def test_lift_checks_the_declared_dimension(make_scene) -> None:
    scene = make_scene(1)
    with pytest.raises(ValueError, match="declares dim 4"):
        lift(scene, fuse(scene), WrongDim(scene))


@pytest.mark.parametrize("name", ["lab-daisy", "fpfh-color", "combined", "rgb"])
def test_registry_builds_offline_backbones(name: str) -> None:
    backbone = make_backbone(name)
    assert isinstance(backbone, Backbone)
    assert backbone.name == name and backbone.dim > 0


def test_registry_errors() -> None:
    with pytest.raises(InputError) as err:
        make_backbone("dino-v7")
    assert err.value.source == "dino-v7"
    for valid in BACKBONE_NAMES:
        assert valid in err.value.problem
    with pytest.raises(InputError, match="neither a backbone name nor an existing checkpoint"):
        make_backbone("/nonexistent/dinov2-checkpoint")
    with pytest.raises(InputError, match="unknown backbone option"):
        make_backbone("lab-daisy", stepp=3)
    with pytest.raises(InputError, match="invalid backbone options"):
        make_backbone("lab-daisy", step=0)


def test_registry_passes_options_and_configs() -> None:
    from sparsedff.features.offline import LabDaisyConfig

    backbone = make_backbone("lab-daisy", step=8, daisy_radii_px=(15,))
    assert backbone.config.step == 8  # type: ignore[attr-defined]
    assert backbone.dim == 12 + 104
    cfg = LabDaisyConfig(lab_sigmas_px=(4.0,), daisy_radii_px=())
    assert make_backbone("lab-daisy", config=cfg).dim == 3
    with pytest.raises(InputError):
        make_backbone("rgb", config=cfg)


@pytest.mark.parametrize("name", ["lab-daisy", "fpfh-color", "combined", "rgb"])
def test_backbone_options_round_trip_through_json(name: str) -> None:
    import json

    from sparsedff.features.registry import backbone_options

    custom = {
        "lab-daisy": {"step": 8, "lab_sigmas_px": [3.0]},
        "fpfh-color": {"radii_m": [0.04], "height_weight": 0.5},
        "combined": {"fpfh_weight": 2.0, "lab_daisy": {"step": 6, "daisy_radii_px": [20]}},
        "rgb": {"blur_sigma_px": 1.5},
    }[name]
    backbone = make_backbone(name, **custom)
    options = json.loads(json.dumps(backbone_options(backbone)))
    rebuilt = make_backbone(backbone.name, **options)
    assert rebuilt.config == backbone.config  # type: ignore[attr-defined]
    assert rebuilt.dim == backbone.dim
    with pytest.raises(InputError, match="unknown backbone option"):
        make_backbone(name, **{**options, "bogus": 1})


def test_nested_unknown_options_are_named() -> None:
    with pytest.raises(InputError, match=r"lab_daisy\.stepp"):
        make_backbone("combined", lab_daisy={"stepp": 2})
