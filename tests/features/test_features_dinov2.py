"""The DINOv2 backbone on tiny randomly initialised checkpoints saved in the test (no download)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from sparsedff.errors import InputError
from sparsedff.features.base import Backbone, lift, sample
from sparsedff.features.registry import backbone_options, make_backbone
from sparsedff.features.dinov2 import DinoV2Backbone, DinoV2Config, resized_size
from sparsedff.scene.geometry import fuse
from sparsedff.scene.types import RGBDView

transformers = pytest.importorskip("transformers")

TINY = dict(
    hidden_size=32,
    num_hidden_layers=2,
    num_attention_heads=2,
    intermediate_size=64,
    patch_size=14,
    image_size=56,
)


@pytest.fixture(autouse=True)
def offline(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Nothing may be fetched: offline mode, and an empty Hugging Face cache."""
    import huggingface_hub.constants

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("TRANSFORMERS_OFFLINE", "1")
    cache = tmp_path / "hf-cache"
    cache.mkdir()
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(cache))


def save_tiny(path: Path, layers: int = 2, registers: int = 0) -> Path:
    torch.manual_seed(0)
    if registers:
        config = transformers.Dinov2WithRegistersConfig(
            **{**TINY, "num_hidden_layers": layers}, num_register_tokens=registers
        )
        model = transformers.Dinov2WithRegistersModel(config)
    else:
        config = transformers.Dinov2Config(**{**TINY, "num_hidden_layers": layers})
        model = transformers.Dinov2Model(config)
    model.save_pretrained(path)
    return path


@pytest.fixture
def tiny_dir(tmp_path: Path) -> Path:
    return save_tiny(tmp_path / "tiny-dinov2")


def image_view(rng: np.random.Generator, height: int, width: int) -> RGBDView:
    K = np.array([[100.0, 0, (width - 1) / 2], [0, 100.0, (height - 1) / 2], [0, 0, 1]])
    return RGBDView(
        name="cam0",
        color=rng.integers(0, 256, (height, width, 3), dtype=np.uint8),
        depth_m=np.full((height, width), 0.5),
        K=K,
        cam_to_world=np.eye(4),
    )


def direct_tokens(backbone: DinoV2Backbone, color: np.ndarray, skip: int) -> np.ndarray:
    x = backbone.preprocess(color)
    with torch.no_grad():
        out = backbone.model(pixel_values=x).last_hidden_state[0, skip:]
    gh, gw = x.shape[2] // 14, x.shape[3] // 14
    return torch.nn.functional.normalize(out, dim=-1).reshape(gh, gw, -1).numpy()


def test_resized_size_keeps_aspect_and_patch_multiples() -> None:
    assert resized_size(480, 640, 448) == (448, 602)
    assert resized_size(640, 480, 448) == (602, 448)
    assert resized_size(70, 98, 56) == (56, 84)
    assert resized_size(56, 84, None) == (56, 84)
    assert resized_size(5, 7, None) == (14, 14)


def test_tiny_checkpoint_loads_through_the_registry(
    tiny_dir: Path, rng: np.random.Generator
) -> None:
    backbone = make_backbone(str(tiny_dir), short_side=56)
    assert isinstance(backbone, Backbone) and isinstance(backbone, DinoV2Backbone)
    assert backbone.name == str(tiny_dir) and backbone.dim == 32
    assert not backbone.model.training
    assert backbone_options(backbone) == {"short_side": 56, "normalize": True}
    view = image_view(rng, 70, 98)
    fmap = backbone.extract(view)
    assert fmap.shape == (4, 6, 32) and fmap.features.dtype == np.float32
    assert fmap.stride == pytest.approx((98 / 6, 70 / 4))
    assert fmap.offset == pytest.approx(((98 / 6 - 1) / 2, (70 / 4 - 1) / 2))
    np.testing.assert_allclose(np.linalg.norm(fmap.features, axis=-1), 1.0, atol=1e-5)
    again = make_backbone(str(tiny_dir), short_side=56).extract(view)
    np.testing.assert_array_equal(fmap.features, again.features)
    np.testing.assert_allclose(fmap.features, direct_tokens(backbone, view.color, 1), atol=1e-6)
    assert backbone.device == torch.device("cpu") and backbone.to("cpu") is backbone  # --device cpu: unchanged
    np.testing.assert_array_equal(backbone.extract(view).features, fmap.features)


def test_unnormalised_tokens_and_registers(tmp_path: Path, rng: np.random.Generator) -> None:
    view = image_view(rng, 56, 84)
    raw = make_backbone(str(save_tiny(tmp_path / "a")), short_side=None, normalize=False)
    assert raw.extract(view).shape == (4, 6, 32)
    assert not np.allclose(np.linalg.norm(raw.extract(view).features, axis=-1), 1.0)
    reg = make_backbone(str(save_tiny(tmp_path / "r", registers=4)), short_side=None)
    assert isinstance(reg, DinoV2Backbone) and reg.num_register_tokens == 4
    expected = direct_tokens(reg, view.color, 5)
    np.testing.assert_allclose(reg.extract(view).features, expected, atol=1e-6)


def test_patch_order_maps_to_image_location(tmp_path: Path, rng: np.random.Generator) -> None:
    # Without transformer layers a token depends on its own patch only: changing the pixels of
    # one image patch must change exactly the map cell whose centre lies in that patch.
    backbone = make_backbone(str(save_tiny(tmp_path / "l0", layers=0)), short_side=None)
    view = image_view(rng, 56, 84)
    base = backbone.extract(view)
    assert base.stride == (14.0, 14.0)
    for row, col in [(0, 0), (1, 4), (3, 5), (2, 1)]:
        color = view.color.copy()
        color[14 * row : 14 * row + 14, 14 * col : 14 * col + 14] = rng.integers(
            0, 256, (14, 14, 3)
        )
        moved = backbone.extract(replace(view, color=color)).features
        changed = np.abs(moved - base.features).sum(-1)
        assert np.argwhere(changed > 1e-6).tolist() == [[row, col]]
        centre = base.cell_centers()[row, col]
        assert 14 * col <= centre[0] < 14 * col + 14 and 14 * row <= centre[1] < 14 * row + 14
        at_centre = sample(base, centre[None])
        np.testing.assert_allclose(at_centre, base.features[row, col][None], atol=1e-6)


def test_lift_with_dinov2(tiny_dir: Path, make_scene) -> None:
    scene = make_scene(2)
    cloud = fuse(scene, use_mask=True)
    feats = lift(scene, cloud, make_backbone(str(tiny_dir), short_side=56))
    assert feats.shape == (len(cloud), 32) and np.all(np.isfinite(feats))


def test_missing_weights_give_input_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError) as err:
        make_backbone("dinov2-small")
    assert err.value.source == "dinov2-small"
    assert "huggingface-cli download facebook/dinov2-small" in err.value.problem
    assert "local directory" in err.value.problem
    with pytest.raises(InputError, match="no DINOv2 weights found locally"):
        DinoV2Backbone(DinoV2Config(model="facebook/dinov2-base"))
    config_only = tmp_path / "config-only"
    transformers.Dinov2Config(**TINY).save_pretrained(config_only)
    with pytest.raises(InputError, match="could not be loaded"):
        make_backbone(str(config_only))
    other = tmp_path / "bert"
    bert = transformers.BertConfig(hidden_size=32, num_hidden_layers=1, num_attention_heads=2)
    bert.save_pretrained(other)
    with pytest.raises(InputError, match="expected one of dinov2"):
        make_backbone(str(other))
    with pytest.raises(InputError, match="unknown backbone option"):
        make_backbone("dinov2-base", shortside=3)
