"""The registry of named backbones: :func:`make_backbone` builds one by name, and
:func:`backbone_options` gives the options that rebuild it.

The backends (:mod:`sparsedff.features.offline`, :mod:`sparsedff.features.dinov2`) import
:mod:`sparsedff.features.base` for :class:`~sparsedff.features.base.FeatureMap`; this module
imports the backends, so code that needs a backbone by name imports this module, and
:mod:`~sparsedff.features.base` imports no backend.
"""

from __future__ import annotations

from dataclasses import MISSING, asdict, fields, is_dataclass, replace
from pathlib import Path

from sparsedff.errors import InputError
from sparsedff.features import dinov2, offline
from sparsedff.features.base import Backbone
from sparsedff.features.dinov2_hub import HUB_ARCHITECTURES

#: Names of the weights-free backbones (see :mod:`sparsedff.features.offline`).
OFFLINE_NAMES: tuple[str, ...] = ("lab-daisy", "fpfh-color", "combined", "rgb")
#: Names of the DINOv2 backbones (hub ids ``facebook/<name>``, read from the local cache only).
DINOV2_NAMES: tuple[str, ...] = ("dinov2-small", "dinov2-base", "dinov2-large", "dinov2-giant")
#: Names of the torch.hub DINOv2 architectures, whose weights file is the ``weights`` option
#: (the paper's checkpoints: :mod:`sparsedff.features.dinov2_hub`).
DINOV2_HUB_NAMES: tuple[str, ...] = tuple(HUB_ARCHITECTURES)
#: Every name :func:`make_backbone` accepts, besides a local DINOv2 checkpoint directory.
BACKBONE_NAMES: tuple[str, ...] = OFFLINE_NAMES + DINOV2_NAMES + DINOV2_HUB_NAMES


def _coerce(cls: type, name: str, kw: dict[str, object], where: str = "") -> object:
    """``cls(**kw)`` from JSON-style values: lists become tuples, dicts nested dataclasses."""
    known = {f.name: f for f in fields(cls) if f.name != "model"}
    unknown = sorted(set(kw) - set(known))
    if unknown:
        raise InputError(
            name,
            f"unknown backbone option(s) {', '.join(where + u for u in unknown)}; valid: "
            f"{', '.join(where + k for k in sorted(known))}",
        )
    values: dict[str, object] = {}
    for key, value in kw.items():
        f = known[key]
        default = f.default_factory() if f.default_factory is not MISSING else f.default
        if isinstance(value, dict) and is_dataclass(default):
            value = _coerce(type(default), name, value, f"{where}{key}.")
        elif isinstance(value, list):
            value = tuple(value)
        values[key] = value
    try:
        return cls(**values)
    except (TypeError, ValueError) as err:
        raise InputError(name, f"invalid backbone options: {err}") from err


def _config_of(cls: type, name: str, kw: dict[str, object]) -> object:
    if "config" in kw:
        config = kw.pop("config")
        if kw:
            extra = ", ".join(sorted(kw))
            raise InputError(name, f"pass either config= or options, not both ({extra})")
        if not isinstance(config, cls):
            raise InputError(name, f"config must be a {cls.__name__}, got {type(config).__name__}")
        return config
    return _coerce(cls, name, kw)


def backbone_options(backbone: Backbone) -> dict[str, object]:
    """The backbone's options as plain JSON-serialisable values (its config dataclass, without
    a DINOv2 ``model``, and without ``weights`` unless it has a weights file), so that ``make_backbone(backbone.name, **backbone_options(backbone))``
    rebuilds it, also after a JSON round trip. ``{}`` for a backbone without a ``config``."""
    config = getattr(backbone, "config", None)
    if config is None or not is_dataclass(config) or isinstance(config, type):
        return {}
    options = asdict(config)
    options.pop("model", None)
    if options.get("weights", "") is None:  # only a torch.hub DINOv2 has a weights file
        options.pop("weights")
    return options


def make_backbone(name: str, **kw: object) -> Backbone:
    """Build a backbone by name.

    Args:
        name: one of :data:`BACKBONE_NAMES` — ``lab-daisy``, ``fpfh-color``, ``combined``, ``rgb``
            (weights-free), ``dinov2-small|base|large|giant`` (hub id ``facebook/<name>``, which
            must already be in the local Hugging Face cache; hub ids ``facebook/dinov2-*`` are
            accepted too), ``dinov2-vits14|vitb14|vitl14|vitg14[-reg]`` (a torch.hub checkpoint
            given as ``weights=FILE.pth``) — or a local directory holding a ``transformers``
            DINOv2 checkpoint.
        **kw: fields of the backbone's config dataclass (``LabDaisyConfig``, ``FpfhColorConfig``,
            ``CombinedConfig``, ``RGBConfig`` or ``DinoV2Config`` without ``model``), as values
            or JSON-style (lists for tuples, dicts for nested configs, as
            :func:`backbone_options` gives them), or ``config=`` a whole config instance.

    Returns:
        The backbone; its ``name`` is ``name`` as given.

    Raises:
        InputError: for an unknown name (the message lists the valid ones), unknown options, or
            DINOv2 weights that are not available locally (nothing is ever downloaded).
    """
    offline_classes: dict[str, tuple[type, type]] = {
        "lab-daisy": (offline.LabDaisyBackbone, offline.LabDaisyConfig),
        "fpfh-color": (offline.FpfhColorBackbone, offline.FpfhColorConfig),
        "combined": (offline.CombinedBackbone, offline.CombinedConfig),
        "rgb": (offline.RGBBackbone, offline.RGBConfig),
    }
    if name in offline_classes:
        backbone_cls, config_cls = offline_classes[name]
        backbone: Backbone = backbone_cls(_config_of(config_cls, name, dict(kw)), name=name)
        return backbone

    hub: str | None = None
    if name in HUB_ARCHITECTURES:
        hub = name
    elif name in dinov2.HUB_IDS:
        hub = dinov2.HUB_IDS[name]
    elif name in dinov2.HUB_IDS.values():
        hub = name
    elif name and Path(name).expanduser().is_dir():
        hub = str(Path(name).expanduser())
    if hub is None:
        looks_like_path = any(sep in name for sep in ("/", "\\")) or name.startswith((".", "~"))
        problem = (
            "is neither a backbone name nor an existing checkpoint directory"
            if looks_like_path
            else "unknown backbone"
        )
        raise InputError(
            name or "backbone",
            f"{problem}; valid names: {', '.join(BACKBONE_NAMES)}, or a local directory with a "
            "transformers DINOv2 checkpoint",
        )
    opts = dict(kw)
    config = _config_of(dinov2.DinoV2Config, name, opts)
    assert isinstance(config, dinov2.DinoV2Config)
    return dinov2.DinoV2Backbone(replace(config, model=hub), name=name)
