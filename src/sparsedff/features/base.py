"""Feature maps, the backbone protocol, bilinear sampling and lifting onto view points.

A :class:`Backbone` turns one RGBD view into a dense 2D :class:`FeatureMap`; :func:`lift` runs it
once per view and samples each point's feature at the point's own pixel in its own view, through
the pixel ↔ point correspondence that :class:`~sparsedff.scene.geometry.PointCloud` keeps
(paper §3.1: per-view features are back-projected onto the per-view 2.5-D clouds and united).

Stride convention (image pixel coordinates have integer values at pixel centres, ``u`` = column,
``v`` = row, as in :mod:`sparsedff.scene.types`): the centre of feature cell ``(i, j)``
(``i`` = row, ``j`` = column of the map) sits at the image pixel coordinate ::

    u = offset_u + stride_u · j        v = offset_v + stride_v · i

When the offset is not given it defaults to ``(stride − 1) / 2`` per axis: the centre of a cell that
covers ``stride`` consecutive pixels starting at the image's left/top edge. So a stride-1 map
is the image grid itself (offset 0), and a ViT patch grid over an image resized with
half-pixel-centre interpolation (PyTorch ``align_corners=False``) has centres at
``(j + 0.5) · stride − 0.5``. A map computed at every ``step``-th pixel starting at pixel 0 has
stride ``step`` and offset 0 (pass it explicitly).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from sparsedff.scene.geometry import PointCloud
from sparsedff.scene.types import RGBDView, Scene

Float32Array = npt.NDArray[np.float32]
#: Rows per block in :func:`sample` (keeps the temporaries cache-sized).
_CHUNK = 2048


def _pair(value: float | tuple[float, float] | None, name: str) -> tuple[float, float] | None:
    if value is None:
        return None
    if isinstance(value, (tuple, list, np.ndarray)):
        if len(value) != 2:
            raise ValueError(f"FeatureMap {name} must be a number or a (u, v) pair, got {value!r}")
        return float(value[0]), float(value[1])
    return float(value), float(value)


@dataclass(frozen=True, eq=False)
class FeatureMap:
    """A dense 2D feature map over one image.

    Attributes:
        features: (H', W', C) float32, row-major like the image (``features[i, j]`` is cell row
            ``i``, column ``j``).
        stride: image pixels per feature cell along ``(u, v)``; a single number means the same
            stride on both axes. Normalised to a ``(stride_u, stride_v)`` tuple.
        offset: image pixel coordinate ``(u, v)`` of the centre of cell ``(0, 0)``; ``None``
            means ``((stride_u − 1) / 2, (stride_v − 1) / 2)`` (see the module docstring).
            Normalised to a tuple.
    """

    features: Float32Array
    stride: tuple[float, float] = (1.0, 1.0)
    offset: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        feats = np.asarray(self.features)
        if feats.ndim != 3 or feats.shape[0] < 1 or feats.shape[1] < 1:
            raise ValueError(
                f"FeatureMap features must be (H', W', C) with H', W' ≥ 1, got {feats.shape}"
            )
        object.__setattr__(self, "features", np.ascontiguousarray(feats, dtype=np.float32))
        stride = _pair(self.stride, "stride")
        assert stride is not None
        if not (stride[0] > 0 and stride[1] > 0):
            raise ValueError(f"FeatureMap stride must be positive, got {stride}")
        object.__setattr__(self, "stride", stride)
        offset = _pair(self.offset, "offset")
        if offset is None:
            offset = ((stride[0] - 1.0) / 2.0, (stride[1] - 1.0) / 2.0)
        object.__setattr__(self, "offset", offset)

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(H', W', C)``."""
        h, w, c = self.features.shape
        return int(h), int(w), int(c)

    @property
    def dim(self) -> int:
        """The feature dimension C."""
        return int(self.features.shape[2])

    def cell_centers(self) -> npt.NDArray[np.float64]:
        """(H', W', 2) image pixel coordinates ``(u, v)`` of every cell centre."""
        h, w, _ = self.shape
        su, sv = self.stride
        ou, ov = self.offset  # type: ignore[misc]
        jj, ii = np.meshgrid(np.arange(w), np.arange(h))
        return np.stack([ou + su * jj, ov + sv * ii], axis=-1).astype(np.float64)


@runtime_checkable
class Backbone(Protocol):
    """Something that computes a dense 2D feature map for one RGBD view.

    Attributes:
        name: the registry name (or checkpoint path) that
            :func:`~sparsedff.features.registry.make_backbone` accepts to build the same backbone
            again.
        dim: the feature dimension C of every map it returns.

    ``extract`` reads the view's RGB image (2.5-D descriptors may also read its depth, K, mask
    and pose) of ONE view only, so features are per view, not multi-view consistent, and
    returns an (H', W', C) map with its stride. It must be deterministic.
    """

    name: str
    dim: int

    def extract(self, view: RGBDView) -> FeatureMap:
        """The view's (H', W', ``dim``) feature map."""
        ...


def sample(fmap: FeatureMap, pixels: npt.ArrayLike) -> Float32Array:
    """Bilinear interpolation of a feature map at image pixel coordinates.

    Args:
        fmap: the map.
        pixels: (N, 2) float or int image coordinates ``(u, v)`` (column, row), integer values
            at pixel centres.

    Returns:
        (N, C) float32. Coordinates map to fractional cell coordinates with the stride convention
        of the module docstring; beyond the outermost cell centres the map is clamped (the
        border cell's value), so any finite coordinate is valid.
    """
    uv = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    feats = fmap.features
    h, w, c = feats.shape
    if uv.shape[0] == 0:
        return np.zeros((0, c), dtype=np.float32)
    if not np.all(np.isfinite(uv)):
        raise ValueError("sample: pixel coordinates must be finite")
    su, sv = fmap.stride
    ou, ov = fmap.offset  # type: ignore[misc]
    x = np.clip((uv[:, 0] - ou) / su, 0.0, w - 1.0)
    y = np.clip((uv[:, 1] - ov) / sv, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(h - 2, 0))
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx = (x - x0).astype(np.float32)
    fy = (y - y0).astype(np.float32)
    flat = feats.reshape(h * w, c)
    if not fx.any() and not fy.any():
        return np.take(flat, y0 * w + x0, axis=0)
    corners = (
        (y0 * w + x0, (1.0 - fx) * (1.0 - fy)),
        (y0 * w + x1, fx * (1.0 - fy)),
        (y1 * w + x0, (1.0 - fx) * fy),
        (y1 * w + x1, fx * fy),
    )
    n = uv.shape[0]
    out = np.empty((n, c), dtype=np.float32)
    tmp = np.empty((min(n, _CHUNK), c), dtype=np.float32)
    for start in range(0, n, _CHUNK):
        stop = min(n, start + _CHUNK)
        block = out[start:stop]
        part = tmp[: stop - start]
        for k, (index, weight) in enumerate(corners):
            target = block if k == 0 else part
            np.take(flat, index[start:stop], axis=0, out=target)
            target *= weight[start:stop, None]
            if k > 0:
                block += part
    return out


def lift(scene: Scene, cloud: PointCloud, backbone: Backbone) -> Float32Array:
    """Per-point features: each point's feature sampled at its own pixel in its own view.

    The backbone runs once for every view that has at least one point in ``cloud`` (views with
    no points are skipped); point ``n`` gets ``sample(backbone.extract(views[view_id[n]]),
    pixel[n])``. Points keep their order.

    Args:
        scene: the scene whose views ``cloud.view_id`` indexes.
        cloud: the points, with ``view_id`` (N,) and ``pixel`` (N, 2) ``(u, v)``.
        backbone: the 2D feature extractor.

    Returns:
        (N, ``backbone.dim``) float32.

    Raises:
        ValueError: if a view id is out of range for ``scene.views`` or a map has the wrong
            dimension.
    """
    view_id = np.asarray(cloud.view_id, dtype=np.int64).reshape(-1)
    pixel = np.asarray(cloud.pixel).reshape(-1, 2)
    out = np.zeros((view_id.shape[0], backbone.dim), dtype=np.float32)
    if view_id.size == 0:
        return out
    if view_id.min() < 0 or view_id.max() >= len(scene.views):
        raise ValueError(
            f"lift: point view ids span {view_id.min()}..{view_id.max()} but the scene has "
            f"{len(scene.views)} views"
        )
    for k in np.unique(view_id):
        rows = np.flatnonzero(view_id == k)
        fmap = backbone.extract(scene.views[int(k)])
        if fmap.dim != backbone.dim:
            raise ValueError(
                f"lift: backbone {backbone.name!r} declares dim {backbone.dim} but returned a "
                f"map with {fmap.dim} channels for view {scene.views[int(k)].name!r}"
            )
        out[rows] = sample(fmap, pixel[rows])
    return out
