"""The paper's DINOv2 checkpoints: torch.hub state dicts (``dinov2_vitb14_pretrain.pth``, …)
loaded safely and mapped onto ``transformers``' ``Dinov2Model``.

The paper's code loads DINOv2 through ``torch.hub`` (facebookresearch/dinov2), whose released
weights are plain state dicts of its ``DinoVisionTransformer``. This module reads such a file
with ``torch.load(..., weights_only=True)`` (tensors only, never a full unpickle), checks it
against the architecture its backbone name promises (:data:`HUB_ARCHITECTURES`: width, depth,
heads, patch size 14, register tokens, the SwiGLU MLP of ViT-g), renames its keys to
``transformers``' (:func:`hub_to_transformers`; the fused ``qkv`` projection split into query,
key and value, the fused SwiGLU ``w12`` into gate and up) and loads them into a
``Dinov2Model``/``Dinov2WithRegistersModel`` built for that architecture, refusing any missing
or unexpected key or any wrong shape with one line naming it.

The mapped model computes the hub model's forward pass (``tests/features/test_dinov2_hub.py``
checks the patch tokens against a direct implementation of the hub's ViT on its state dict, to
1e-5, at the checkpoint's own grid). At other input sizes both interpolate the position
embeddings bicubically, with implementations that may differ slightly.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from sparsedff.errors import InputError


@dataclass(frozen=True)
class HubArchitecture:
    """A DINOv2 ViT as torch.hub builds it.

    Attributes:
        width: token dimension D.
        depth: transformer blocks.
        heads: attention heads.
        swiglu: the SwiGLU MLP (ViT-g/14) instead of the GELU one.
        registers: register tokens (the ``*_reg`` checkpoints: 4), else 0.
        patch: patch size in pixels.
        grid: patches per side of the position embedding (518 px / 14 = 37).
    """

    width: int
    depth: int
    heads: int
    swiglu: bool = False
    registers: int = 0
    patch: int = 14
    grid: int = 37

    def transformers_config(self) -> Any:
        """The ``transformers`` config of this architecture (LayerNorm ε 1e-6, MLP ratio 4,
        layer scale, bias in the query/key/value projections: as the hub builds it)."""
        from transformers import Dinov2Config, Dinov2WithRegistersConfig

        common = dict(hidden_size=self.width, num_hidden_layers=self.depth, num_attention_heads=self.heads,
                      mlp_ratio=4, patch_size=self.patch, image_size=self.patch * self.grid, layer_norm_eps=1e-6,
                      layerscale_value=1.0, use_swiglu_ffn=self.swiglu, qkv_bias=True)
        if self.registers:
            return Dinov2WithRegistersConfig(**common, num_register_tokens=self.registers)
        return Dinov2Config(**common)

    def describe(self) -> str:
        return f"{self.width} wide, {self.depth} blocks{', SwiGLU' if self.swiglu else ''}, {self.registers} registers"


_BASE = {"vits14": (384, 12, 6, False), "vitb14": (768, 12, 12, False), "vitl14": (1024, 24, 16, False),
         "vitg14": (1536, 40, 24, True)}

#: Backbone name → architecture: ``dinov2-vits14`` … ``dinov2-vitg14`` (torch.hub's
#: ``dinov2_vits14`` …) and their ``-reg`` variants with 4 register tokens (``dinov2_vits14_reg`` …).
HUB_ARCHITECTURES: dict[str, HubArchitecture] = {
    **{f"dinov2-{k}": HubArchitecture(w, d, h, s) for k, (w, d, h, s) in _BASE.items()},
    **{f"dinov2-{k}-reg": HubArchitecture(w, d, h, s, registers=4) for k, (w, d, h, s) in _BASE.items()},
}

_BLOCK = re.compile(r"^blocks\.(\d+)\.(.+)$")
_IN_BLOCK = {
    "norm1.weight": "norm1.weight", "norm1.bias": "norm1.bias", "norm2.weight": "norm2.weight", "norm2.bias": "norm2.bias",
    "attn.proj.weight": "attention.o_proj.weight", "attn.proj.bias": "attention.o_proj.bias",
    "ls1.gamma": "layer_scale1.lambda1", "ls2.gamma": "layer_scale2.lambda1",
    "mlp.fc1.weight": "mlp.fc1.weight", "mlp.fc1.bias": "mlp.fc1.bias",
    "mlp.fc2.weight": "mlp.fc2.weight", "mlp.fc2.bias": "mlp.fc2.bias",
    "mlp.w3.weight": "mlp.down_proj.weight", "mlp.w3.bias": "mlp.down_proj.bias",
}
_TOP = {
    "cls_token": "embeddings.cls_token", "mask_token": "embeddings.mask_token", "pos_embed": "embeddings.position_embeddings",
    "register_tokens": "embeddings.register_tokens", "patch_embed.proj.weight": "embeddings.patch_embeddings.projection.weight",
    "patch_embed.proj.bias": "embeddings.patch_embeddings.projection.bias", "norm.weight": "layernorm.weight",
    "norm.bias": "layernorm.bias",
}


def hub_to_transformers(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A torch.hub DINOv2 state dict with ``transformers``' key names (and the fused
    ``attn.qkv`` (3D, D) split into ``q_proj``/``k_proj``/``v_proj`` (D, D), the SwiGLU
    ``mlp.w12`` (2H, D) into ``gate_proj``/``up_proj`` (H, D)). Keys it does not know are kept
    under their own name, so that loading reports them as unexpected."""
    out: dict[str, torch.Tensor] = {}
    for key, value in state.items():
        if key in _TOP:
            out[_TOP[key]] = value
            continue
        block = _BLOCK.match(key)
        if block is None:
            out[key] = value
            continue
        prefix, rest = f"encoder.layer.{block.group(1)}.", block.group(2)
        if rest in ("attn.qkv.weight", "attn.qkv.bias") and value.shape[0] % 3 == 0:
            for name, part in zip(("q_proj", "k_proj", "v_proj"), value.chunk(3, dim=0), strict=True):
                out[f"{prefix}attention.{name}.{rest.rsplit('.', 1)[1]}"] = part
        elif rest in ("mlp.w12.weight", "mlp.w12.bias") and value.shape[0] % 2 == 0:
            for name, part in zip(("gate_proj", "up_proj"), value.chunk(2, dim=0), strict=True):
                out[f"{prefix}mlp.{name}.{rest.rsplit('.', 1)[1]}"] = part
        elif rest in _IN_BLOCK:
            out[prefix + _IN_BLOCK[rest]] = value
        else:
            out[key] = value
    return out


def read_hub_state(path: Path) -> dict[str, torch.Tensor]:
    """The tensors of a torch.hub checkpoint file, read with ``weights_only=True``.

    Raises:
        InputError: the file is missing, not a torch checkpoint, holds anything but tensors, or
            is not a flat state dict.
    """
    if not path.is_file():
        raise InputError(path, "no such DINOv2 weights file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - an unreadable or unsafe file is the user's input
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise InputError(path, f"not a torch state dict that loads with weights_only=True ({first[:200]})") from None
    if not isinstance(state, dict) or not state or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise InputError(path, "not a DINOv2 state dict (a flat mapping of parameter names to tensors, as torch.hub's "
                               "dinov2_*_pretrain.pth files are)")
    return {str(k): v for k, v in state.items()}


def _check_architecture(path: Path, state: dict[str, torch.Tensor], arch: HubArchitecture, name: str) -> None:
    """One line for a checkpoint of another architecture than ``name``'s."""
    patch = state.get("patch_embed.proj.weight")
    if patch is not None and patch.ndim == 4 and tuple(patch.shape[-2:]) != (arch.patch, arch.patch):
        raise InputError(path, f"patch size {patch.shape[-1]}, but {name} has patch size {arch.patch}")
    cls = state.get("cls_token")
    depth = 1 + max((int(m.group(1)) for k in state if (m := _BLOCK.match(k))), default=-1)
    registers = int(state["register_tokens"].shape[1]) if "register_tokens" in state else 0
    swiglu = any(".mlp.w12." in k for k in state)
    width = int(cls.shape[-1]) if cls is not None else None
    if (width, depth, registers, swiglu) != (arch.width, arch.depth, arch.registers, arch.swiglu):
        found = HubArchitecture(width or 0, depth, arch.heads, swiglu, registers).describe()
        fits = [n for n, a in HUB_ARCHITECTURES.items() if (a.width, a.depth, a.registers, a.swiglu) == (width, depth, registers, swiglu)]
        hint = f" (it looks like {fits[0]})" if fits else ""
        raise InputError(path, f"a checkpoint {found}, but {name} is {arch.describe()}{hint}")


def load_hub_model(path: str | Path, arch: HubArchitecture, name: str) -> torch.nn.Module:
    """A ``transformers`` DINOv2 model (float32, eval mode) holding the torch.hub checkpoint
    at ``path``, whose architecture must be ``arch`` (``name`` is the backbone's, for messages).

    Raises:
        InputError: what :func:`read_hub_state` raises; a checkpoint of another architecture or
            patch size; a missing or unexpected key or a wrong shape (one line naming it).
    """
    from transformers import Dinov2Model, Dinov2WithRegistersModel

    path = Path(path).expanduser()
    state = read_hub_state(path)
    _check_architecture(path, state, arch, name)
    mapped = hub_to_transformers(state)
    cls: Any = Dinov2WithRegistersModel if arch.registers else Dinov2Model
    net = cls(arch.transformers_config())
    expected = net.state_dict()
    back = {v: k for k, v in _TOP.items()}
    for kind, keys in (("missing", set(expected) - set(mapped)), ("unexpected", set(mapped) - set(expected))):
        if names := sorted({_hub_name(k, back) for k in keys}):
            more = f" and {len(names) - 1} more" if len(names) > 1 else ""
            raise InputError(path, f"{kind} key {names[0]}{more} for {name}")
    for key, value in mapped.items():
        if tuple(value.shape) != tuple(expected[key].shape):
            raise InputError(path, f"{_hub_name(key, back)} has shape {tuple(value.shape)}, {name} needs "
                                   f"{tuple(expected[key].shape)}")
    net.load_state_dict({k: v.float() for k, v in mapped.items()}, strict=True)
    return net.float().eval()


def _hub_name(key: str, back: dict[str, str]) -> str:
    """A key in the checkpoint's own spelling where it has one (``blocks.3.attn.qkv.weight``)."""
    if key in back:
        return back[key]
    block = re.match(r"^encoder\.layer\.(\d+)\.(.+)$", key)
    if block is None:
        return key
    rest = block.group(2)
    inverse = {v: k for k, v in _IN_BLOCK.items()}
    fused = re.sub(r"attention\.[qkv]_proj\.", "attn.qkv.", re.sub(r"mlp\.(gate|up)_proj\.", "mlp.w12.", rest))
    return f"blocks.{block.group(1)}.{inverse.get(rest, fused)}"
