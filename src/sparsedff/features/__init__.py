"""2D image features per view and their lifting onto the fused point cloud (DESIGN §1, §2).

Public API: :class:`FeatureMap`, the :class:`Backbone` protocol, :func:`sample` (bilinear, with
the stride convention documented in :mod:`sparsedff.features.base`), :func:`lift`, and from
:mod:`sparsedff.features.registry` the registry :func:`make_backbone` (``lab-daisy``,
``fpfh-color``, ``combined``, ``rgb``, ``dinov2-small|base|large|giant`` or a local DINOv2
checkpoint directory) and :func:`backbone_options`, which gives the options that rebuild a
backbone. Code inside the package imports them from their modules.
"""

from sparsedff.features.base import Backbone, FeatureMap, lift, sample
from sparsedff.features.registry import (
    BACKBONE_NAMES,
    DINOV2_NAMES,
    OFFLINE_NAMES,
    backbone_options,
    make_backbone,
)

__all__ = [
    "BACKBONE_NAMES",
    "DINOV2_NAMES",
    "OFFLINE_NAMES",
    "Backbone",
    "FeatureMap",
    "backbone_options",
    "lift",
    "make_backbone",
    "sample",
]
