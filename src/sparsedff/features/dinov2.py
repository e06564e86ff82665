"""DINOv2 patch features through ``transformers`` (paper §3.1), CPU, float32, never downloading.

Weights come only from the local Hugging Face cache (a hub id such as ``facebook/dinov2-base``)
or from a local directory holding a ``transformers`` DINOv2 checkpoint (``config.json`` plus
weights), always with ``local_files_only=True``. Checkpoints with register tokens
(``dinov2_with_registers``) load too; their register tokens are dropped like the CLS token.
The torch.hub checkpoints of the paper's code (``dinov2_vitb14_pretrain.pth``) load by their
architecture's name and a weights file (:mod:`sparsedff.features.dinov2_hub`).

Pre-processing of one view (:meth:`DinoV2Backbone.extract`):

1. RGB uint8 → float in [0, 1] → resized keeping the aspect ratio so that the SHORTER side is
   ``short_side`` pixels (448 by default), then each side rounded to the nearest multiple of the
   patch size (14) — so the aspect ratio is kept only up to that rounding. Resizing is bilinear
   with half-pixel centres (``align_corners=False``) and antialiasing when shrinking.
2. ImageNet normalisation: mean (0.485, 0.456, 0.406), std (0.229, 0.224, 0.225).
3. The model's last hidden state (after its final layer norm): the CLS token and any register
   tokens are dropped; the patch tokens, in row-major patch order, become an (h, w, C) map,
   optionally L2-normalised per token (on by default, as the paper's code does).

The map's stride is the number of ORIGINAL image pixels per patch along u and v,
``(W / w, H / h)``; the two may differ slightly because of the rounding (640×480 at
``short_side=448`` → a 43×32 grid, stride (14.88, 15.0)). Cell centres follow the default
convention of :mod:`sparsedff.features.base` (``(j + 0.5)·stride − 0.5``), which is where a patch
of the resized image lands in the original one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from sparsedff.errors import InputError
from sparsedff.features.base import FeatureMap
from sparsedff.scene.types import RGBDView

#: Short registry names → Hugging Face hub ids.
HUB_IDS: dict[str, str] = {
    "dinov2-small": "facebook/dinov2-small",
    "dinov2-base": "facebook/dinov2-base",
    "dinov2-large": "facebook/dinov2-large",
    "dinov2-giant": "facebook/dinov2-giant",
}
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
_MODEL_TYPES = ("dinov2", "dinov2_with_registers")


@dataclass(frozen=True)
class DinoV2Config:
    """Options of the DINOv2 backbone.

    Attributes:
        model: a hub id in the local Hugging Face cache (``facebook/dinov2-base``), a local
            checkpoint directory, or a torch.hub architecture name
            (:data:`~sparsedff.features.dinov2_hub.HUB_ARCHITECTURES`, ``dinov2-vitb14`` …) whose
            weights file is ``weights``.
        weights: a torch.hub DINOv2 state dict (``dinov2_vitb14_pretrain.pth``) for a torch.hub
            architecture name, read with ``weights_only=True``
            (:mod:`~sparsedff.features.dinov2_hub`); ``None`` otherwise.
        short_side: the resized image's shorter side before rounding to multiples of the patch
            size; ``None`` keeps the original size (rounded). 448 by default (32 patches).
        normalize: L2-normalise every patch token (default ``True``).
    """

    model: str = "facebook/dinov2-base"
    short_side: int | None = 448
    normalize: bool = True
    weights: str | None = None

    def __post_init__(self) -> None:
        if self.short_side is not None and self.short_side < 1:
            raise ValueError(f"short_side must be ≥ 1 or None, got {self.short_side}")


def _how_to_provide(model: str) -> str:
    hub = model if not Path(model).expanduser().is_dir() else "facebook/dinov2-base"
    return (
        f"download them on a networked machine with `huggingface-cli download {hub}` (or "
        f"`hf download {hub}`) into the Hugging Face cache (HF_HOME), or pass a local directory "
        "holding a transformers DINOv2 checkpoint (config.json and model.safetensors)"
    )


def _first_line(err: BaseException) -> str:
    lines = str(err).strip().splitlines()
    return lines[0].rstrip(".") if lines else type(err).__name__


def _load(model: str, label: str) -> torch.nn.Module:
    """Load a DINOv2 model from the local cache or a directory, never downloading.

    ``label`` names the model in error messages (the name the user gave).
    """
    from transformers import AutoConfig, Dinov2Model, Dinov2WithRegistersModel

    source: str = model
    local = Path(model).expanduser()
    if local.is_dir():
        source = str(local)
    try:
        config = AutoConfig.from_pretrained(source, local_files_only=True)
    except (OSError, ValueError) as err:
        raise InputError(
            label,
            f"no DINOv2 weights found locally (nothing is downloaded): {_how_to_provide(model)}",
        ) from err
    model_type = getattr(config, "model_type", None)
    if model_type not in _MODEL_TYPES:
        raise InputError(
            label,
            f"checkpoint is a {model_type!r} model, expected one of {', '.join(_MODEL_TYPES)}",
        )
    cls: Any = Dinov2WithRegistersModel if model_type == "dinov2_with_registers" else Dinov2Model
    try:
        net = cls.from_pretrained(source, local_files_only=True, dtype=torch.float32)
    except (OSError, ValueError) as err:
        raise InputError(
            label,
            f"the DINOv2 weights could not be loaded locally ({_first_line(err)}); "
            f"{_how_to_provide(model)}",
        ) from err
    return net.float().eval()


def _load_any(config: DinoV2Config, label: str) -> torch.nn.Module:
    """The model of ``config``: a torch.hub checkpoint for a torch.hub architecture name (which
    needs ``weights``), else a ``transformers`` checkpoint (:func:`_load`)."""
    from sparsedff.features.dinov2_hub import HUB_ARCHITECTURES, load_hub_model

    if config.model in HUB_ARCHITECTURES:
        if config.weights is None:
            stem = config.model.replace("-reg", "_reg4").replace("-", "_")
            raise InputError(label, f"needs its torch.hub weights file: --weights FILE.pth (for instance {stem}_pretrain.pth)")
        return load_hub_model(config.weights, HUB_ARCHITECTURES[config.model], label)
    if config.weights is not None:
        raise InputError(label, f"--weights is for the torch.hub names ({', '.join(HUB_ARCHITECTURES)}); "
                                "a transformers checkpoint is a hub id or a directory")
    return _load(config.model, label)


def resized_size(
    height: int, width: int, short_side: int | None, patch: int = 14
) -> tuple[int, int]:
    """``(H', W')``: the network input size for an ``height × width`` image.

    The shorter side is scaled to ``short_side`` (aspect kept), then each side is rounded to the
    nearest multiple of ``patch`` (at least one patch).
    """
    scale = 1.0 if short_side is None else float(short_side) / float(min(height, width))
    h = max(patch, int(round(height * scale / patch)) * patch)
    w = max(patch, int(round(width * scale / patch)) * patch)
    return h, w


class DinoV2Backbone:
    """DINOv2 last-layer patch tokens as an (h, w, C) map (see the module docstring).

    Attributes:
        name: the name it was built from (registry name, hub id or directory).
        dim: the hidden size C (384 small, 768 base, 1024 large, 1536 giant).
        config: the options.
        patch_size: the ViT patch size (14).
        num_register_tokens: register tokens after the CLS token (0 for plain DINOv2).
        device: where the network runs (the CPU until :meth:`to`).
    """

    def __init__(self, config: DinoV2Config, name: str | None = None) -> None:
        self.config = config
        self.name = name if name is not None else config.model
        self.model = _load_any(config, self.name)
        mcfg = self.model.config
        patch = mcfg.patch_size
        self.patch_size = int(patch if isinstance(patch, int) else patch[0])
        self.dim = int(mcfg.hidden_size)
        self.num_register_tokens = int(getattr(mcfg, "num_register_tokens", 0) or 0)
        self.device = torch.device("cpu")

    def to(self, device: str | torch.device) -> DinoV2Backbone:
        """Run the network on ``device`` from now on (:mod:`sparsedff.device`); returns ``self``.
        Images go there and the patch tokens come back as CPU arrays."""
        self.device = torch.device(device)
        self.model.to(self.device)
        return self

    def preprocess(self, color: np.ndarray) -> torch.Tensor:
        """(H, W, 3) uint8 RGB → (1, 3, H', W') float32 normalised network input."""
        img = np.asarray(color)
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"DINOv2 expects an (H, W, 3) RGB image, got {img.shape}")
        h, w = img.shape[:2]
        size = resized_size(h, w, self.config.short_side, self.patch_size)
        x = torch.from_numpy(np.ascontiguousarray(img, dtype=np.float32) / 255.0)
        x = x.permute(2, 0, 1).unsqueeze(0)
        if size != (h, w):
            x = F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=True)
        mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD, dtype=torch.float32).view(1, 3, 1, 1)
        return (x - mean) / std

    def extract(self, view: RGBDView) -> FeatureMap:
        """The view's (h, w, ``dim``) patch-token map, stride ``(W / w, H / h)`` image pixels."""
        h, w = view.color.shape[:2]
        x = self.preprocess(view.color)
        gh, gw = x.shape[2] // self.patch_size, x.shape[3] // self.patch_size
        with torch.no_grad():
            tokens = self.model(pixel_values=x.to(self.device)).last_hidden_state[0]
        patches = tokens[1 + self.num_register_tokens :]
        if patches.shape[0] != gh * gw:
            raise RuntimeError(
                f"DINOv2 returned {patches.shape[0]} patch tokens for a {gh}×{gw} grid"
            )
        if self.config.normalize:
            patches = F.normalize(patches, dim=-1)
        feats = patches.reshape(gh, gw, self.dim).cpu().numpy().astype(np.float32)
        return FeatureMap(features=feats, stride=(w / gw, h / gh))
