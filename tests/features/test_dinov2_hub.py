"""The paper's torch.hub DINOv2 checkpoints (``sparsedff.features.dinov2_hub``): random models in
the hub's own layout, written by the tests, give through the mapped ``transformers`` model the
patch tokens of a direct implementation of the hub's ViT (to 1e-5); wrong files are one line."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from sparsedff.errors import InputError
from sparsedff.features.dinov2_hub import HUB_ARCHITECTURES, HubArchitecture, load_hub_model, read_hub_state
from sparsedff.features.registry import make_backbone

TINY = HubArchitecture(width=32, depth=2, heads=2, grid=4)


def hub_state(arch: HubArchitecture, seed: int = 0) -> dict[str, torch.Tensor]:
    """A random state dict with the key names and shapes of torch.hub's DinoVisionTransformer."""
    g = torch.Generator().manual_seed(seed)

    def rnd(*shape: int, scale: float = 0.2) -> torch.Tensor:
        return scale * torch.randn(*shape, generator=g)

    d, p = arch.width, arch.patch
    state = {"cls_token": rnd(1, 1, d), "mask_token": rnd(1, d), "pos_embed": rnd(1, 1 + arch.grid**2, d),
             "patch_embed.proj.weight": rnd(d, 3, p, p, scale=0.05), "patch_embed.proj.bias": rnd(d),
             "norm.weight": 1 + rnd(d), "norm.bias": rnd(d)}
    if arch.registers:
        state["register_tokens"] = rnd(1, arch.registers, d)
    hidden = 4 * d
    if arch.swiglu:
        hidden = (int(hidden * 2 / 3) + 7) // 8 * 8
    for i in range(arch.depth):
        b = f"blocks.{i}."
        state.update({b + "norm1.weight": 1 + rnd(d), b + "norm1.bias": rnd(d), b + "attn.qkv.weight": rnd(3 * d, d),
                      b + "attn.qkv.bias": rnd(3 * d), b + "attn.proj.weight": rnd(d, d), b + "attn.proj.bias": rnd(d),
                      b + "ls1.gamma": 1 + rnd(d), b + "norm2.weight": 1 + rnd(d), b + "norm2.bias": rnd(d),
                      b + "ls2.gamma": 1 + rnd(d)})
        if arch.swiglu:
            state.update({b + "mlp.w12.weight": rnd(2 * hidden, d), b + "mlp.w12.bias": rnd(2 * hidden),
                          b + "mlp.w3.weight": rnd(d, hidden), b + "mlp.w3.bias": rnd(d)})
        else:
            state.update({b + "mlp.fc1.weight": rnd(hidden, d), b + "mlp.fc1.bias": rnd(hidden),
                          b + "mlp.fc2.weight": rnd(d, hidden), b + "mlp.fc2.bias": rnd(d)})
    return state


def hub_forward_naive(state: dict[str, torch.Tensor], arch: HubArchitecture, x: torch.Tensor) -> torch.Tensor:
    """The hub ViT's ``forward_features`` written out on its state dict, at the native grid:
    (B, 3, 14g, 14g) → (B, 1 + registers + g², D) normalised tokens."""
    d, h = arch.width, arch.heads
    t = F.conv2d(x, state["patch_embed.proj.weight"], state["patch_embed.proj.bias"], stride=arch.patch)
    t = t.flatten(2).transpose(1, 2)
    t = torch.cat([state["cls_token"].expand(len(x), -1, -1), t], dim=1) + state["pos_embed"]
    if arch.registers:
        t = torch.cat([t[:, :1], state["register_tokens"].expand(len(x), -1, -1), t[:, 1:]], dim=1)
    for i in range(arch.depth):
        b = f"blocks.{i}."
        y = F.layer_norm(t, (d,), state[b + "norm1.weight"], state[b + "norm1.bias"], eps=1e-6)
        qkv = (y @ state[b + "attn.qkv.weight"].T + state[b + "attn.qkv.bias"]).reshape(len(x), -1, 3, h, d // h)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)
        att = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(d // h), dim=-1) @ v
        y = att.transpose(1, 2).reshape(len(x), -1, d) @ state[b + "attn.proj.weight"].T + state[b + "attn.proj.bias"]
        t = t + state[b + "ls1.gamma"] * y
        y = F.layer_norm(t, (d,), state[b + "norm2.weight"], state[b + "norm2.bias"], eps=1e-6)
        if arch.swiglu:
            x1, x2 = (y @ state[b + "mlp.w12.weight"].T + state[b + "mlp.w12.bias"]).chunk(2, dim=-1)
            y = (F.silu(x1) * x2) @ state[b + "mlp.w3.weight"].T + state[b + "mlp.w3.bias"]
        else:
            y = F.gelu(y @ state[b + "mlp.fc1.weight"].T + state[b + "mlp.fc1.bias"])
            y = y @ state[b + "mlp.fc2.weight"].T + state[b + "mlp.fc2.bias"]
        t = t + state[b + "ls2.gamma"] * y
    return F.layer_norm(t, (d,), state["norm.weight"], state["norm.bias"], eps=1e-6)


@pytest.mark.parametrize("arch", [TINY, HubArchitecture(32, 2, 2, swiglu=True, grid=4), HubArchitecture(32, 2, 4, registers=4, grid=4)],
                         ids=["gelu", "swiglu", "registers"])
def test_the_mapped_model_computes_the_hub_vits_tokens(tmp_path, arch):
    state = hub_state(arch, seed=1)
    path = tmp_path / "tiny_pretrain.pth"
    torch.save(state, path)
    net = load_hub_model(path, arch, "tiny")
    x = torch.randn(2, 3, arch.patch * arch.grid, arch.patch * arch.grid, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        mapped = net(pixel_values=x).last_hidden_state
        naive = hub_forward_naive(state, arch, x)
    assert mapped.shape == naive.shape == (2, 1 + arch.registers + arch.grid**2, arch.width)
    assert torch.allclose(mapped, naive, atol=1e-5, rtol=0), float((mapped - naive).abs().max())


def _error(path, arch=TINY, name="tiny") -> str:
    with pytest.raises(InputError) as info:
        load_hub_model(path, arch, name)
    assert str(path) in str(info.value.source)
    return info.value.problem


def test_wrong_checkpoints_are_one_line_naming_the_key(tmp_path):
    good = hub_state(TINY)
    cases = {
        "missing key norm.weight": {k: v for k, v in good.items() if k != "norm.weight"},
        "unexpected key head.weight": {**good, "head.weight": torch.zeros(3, 32)},
        "blocks.1.ls1.gamma has shape (31,)": {**good, "blocks.1.ls1.gamma": torch.ones(31)},
        "patch size 16, but tiny has patch size 14": {**good, "patch_embed.proj.weight": torch.zeros(32, 3, 16, 16)},
        "missing key blocks.1.attn.qkv.bias and 1 more for tiny": {k: v for k, v in good.items() if "blocks.1.attn.qkv" not in k},
    }
    for expected, state in cases.items():
        path = tmp_path / "x.pth"
        torch.save(state, path)
        problem = _error(path)
        assert expected in problem and "\n" not in problem, (expected, problem)
    swiglu = HubArchitecture(32, 2, 2, swiglu=True, grid=4)
    torch.save({k: v for k, v in hub_state(swiglu).items() if k != "blocks.1.mlp.w12.weight"}, path)
    assert _error(path, swiglu) == "missing key blocks.1.mlp.w12.weight for tiny"


def test_a_checkpoint_of_another_size_says_which_it_looks_like(tmp_path):
    path = tmp_path / "small.pth"
    torch.save(hub_state(HUB_ARCHITECTURES["dinov2-vits14"]), path)
    problem = _error(path, HUB_ARCHITECTURES["dinov2-vitb14"], "dinov2-vitb14")
    assert "384 wide, 12 blocks, 0 registers, but dinov2-vitb14 is 768 wide" in problem and "looks like dinov2-vits14" in problem


class _Payload:
    """An object whose unpickling would run code (it must never be unpickled)."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_files_that_are_not_plain_state_dicts_are_refused_without_unpickling(tmp_path):
    marker = tmp_path / "executed"
    unsafe = tmp_path / "unsafe.pth"
    torch.save({"cls_token": torch.zeros(1), "x": _Payload(str(marker))}, unsafe)
    assert "weights_only=True" in _error(unsafe)
    assert not marker.exists(), "the checkpoint was unpickled"
    wrapped = tmp_path / "wrapped.pth"
    torch.save({"model": hub_state(TINY)}, wrapped)
    assert "not a DINOv2 state dict" in _error(wrapped)
    text = tmp_path / "text.pth"
    text.write_text("not a checkpoint")
    assert "weights_only=True" in _error(text)
    assert "no such" in _error(tmp_path / "missing.pth")
    with pytest.raises(InputError):
        read_hub_state(tmp_path / "missing.pth")


def test_the_named_backbones_load_a_hub_checkpoint_and_extract_features(tmp_path):
    from sparsedff.features.registry import backbone_options
    from sparsedff.scene.types import RGBDView

    path = tmp_path / "dinov2_vits14_pretrain.pth"
    torch.save(hub_state(HUB_ARCHITECTURES["dinov2-vits14"], seed=3), path)
    backbone = make_backbone("dinov2-vits14", weights=str(path), short_side=56)
    assert backbone.dim == 384 and backbone.patch_size == 14 and backbone.num_register_tokens == 0
    rng = np.random.default_rng(0)
    view = RGBDView(name="cam0", color=rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), depth_m=np.ones((48, 64)),
                    K=np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]]), cam_to_world=np.eye(4))
    fmap = backbone.extract(view)
    assert fmap.features.shape == (4, 5, 384) and np.allclose(np.linalg.norm(fmap.features, axis=-1), 1, atol=1e-5)
    again = make_backbone("dinov2-vits14", **backbone_options(backbone))  # what a model directory rebuilds
    assert np.array_equal(again.extract(view).features, fmap.features)
    with pytest.raises(InputError, match="needs its torch.hub weights file: --weights FILE.pth .*dinov2_vits14_pretrain.pth"):
        make_backbone("dinov2-vits14")
    with pytest.raises(InputError, match="dinov2_vitb14_reg4_pretrain.pth"):
        make_backbone("dinov2-vitb14-reg")
    with pytest.raises(InputError, match="--weights is for the torch.hub names"):
        make_backbone("dinov2-small", weights=str(path))


def test_fit_records_the_weights_file_by_its_absolute_path(tmp_path, monkeypatch):
    from sparsedff.cli.settings import FitSettings

    monkeypatch.chdir(tmp_path)
    config = FitSettings(backbone="dinov2-vitb14", weights="w.pth").fit_config()
    assert config.backbone == "dinov2-vitb14" and config.backbone_options == {"weights": str(tmp_path / "w.pth")}
