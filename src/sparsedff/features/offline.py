"""Weights-free per-view 2D / 2.5-D descriptors, candidates for the offline default backbone.

Every candidate reads ONE view (its image, and for the 2.5-D ones its depth, K, mask and pose),
never the other views, so its features are per view and not multi-view consistent, like DINOv2's;
making them consistent is the refinement network's job. All are deterministic.

* ``rgb`` (:class:`RGBBackbone`): the raw colour in [0, 1], stride 1, C = 3.
* ``lab-daisy`` (:class:`LabDaisyBackbone`): multi-scale CIELab colour blurred inside the object's
  support plus dense DAISY gradient descriptors at two radii, at every ``step``-th pixel.
* ``fpfh-color`` (:class:`FpfhColorBackbone`): FPFH of the view's own 2.5-D cloud at two radii,
  height above the table and colour, stride 1, zeros where the view has no depth (or lies outside
  its mask).
* ``combined`` (:class:`CombinedBackbone`): the concatenation of ``lab-daisy`` and ``fpfh-color``
  on the ``lab-daisy`` grid, with one weight per backbone.

Support: the pixels a descriptor describes. It is the view's object mask when the view has one
and the config's ``use_mask`` is on, otherwise the pixels with valid depth (finite, > 0); an
empty support falls back to the whole image for the 2D descriptors (and gives an all-zero map
for ``fpfh-color``).

Group scaling (so that no channel group dominates whatever its size): colour groups are CIELab
divided by 100 (L in [0, 1], a and b roughly in [−1, 1]; colour is NOT L2-normalised per pixel,
which would throw lightness away); each descriptor group (a DAISY radius, an FPFH radius) is
L2-normalised per pixel. Each group is then multiplied by ``weight / sqrt(number of groups of
its kind)``, so a kind's squared norm is about ``weight²`` however many scales it has.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt
from scipy import ndimage
from skimage.color import rgb2lab

from sparsedff.features.base import FeatureMap
from sparsedff.scene.types import RGBDView

Float32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]


# --------------------------------------------------------------------------- shared helpers


def valid_depth(view: RGBDView) -> BoolArray:
    """(H, W) pixels with finite depth > 0."""
    depth = np.asarray(view.depth_m, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth) & (depth > 0.0)


def support_mask(view: RGBDView, use_mask: bool) -> BoolArray:
    """(H, W) the pixels a descriptor describes: the mask (if present and wanted), else valid
    depth."""
    if use_mask and view.mask is not None:
        return np.asarray(view.mask, dtype=bool)
    return valid_depth(view)


def gaussian_blur(
    image: Float32Array, sigma: float, border: int = cv2.BORDER_REFLECT
) -> Float32Array:
    """Gaussian blur of an (H, W) or (H, W, C) float32 image, plane by plane.

    The kernel is truncated at ``int(4 σ + 0.5)`` pixels like ``scipy.ndimage.gaussian_filter``;
    ``border`` is an OpenCV border mode (``BORDER_REFLECT`` = scipy's ``reflect``).
    """
    if sigma <= 0:
        return np.asarray(image, dtype=np.float32).copy()
    half = int(4.0 * sigma + 0.5)
    kernel = cv2.getGaussianKernel(2 * half + 1, sigma, cv2.CV_32F)
    img = np.asarray(image, dtype=np.float32)
    if img.ndim == 2:
        return cv2.sepFilter2D(img, -1, kernel, kernel, borderType=border)
    planes = [
        cv2.sepFilter2D(np.ascontiguousarray(img[..., c]), -1, kernel, kernel, borderType=border)
        for c in range(img.shape[2])
    ]
    return np.stack(planes, axis=-1)


def masked_blur(image: Float32Array, support: BoolArray, sigma: float) -> Float32Array:
    """Mask-normalised Gaussian blur: ``G_σ * (I·M) / G_σ * M``.

    Only pixels inside ``support`` contribute, so the background does not bleed into the object;
    pixels outside the support get the blurred support values around them (0 where no support
    pixel lies within the kernel). Borders are zero-padded on both terms, which the
    normalisation cancels.

    Args:
        image: (H, W, C) float32.
        support: (H, W) bool.
        sigma: pixels; ``≤ 0`` returns the image with zeros outside the support.

    Returns:
        (H, W, C) float32.
    """
    m = support.astype(np.float32)
    img = np.asarray(image, dtype=np.float32)
    if sigma <= 0:
        return img * m[..., None]
    num = gaussian_blur(img * m[..., None], sigma, cv2.BORDER_CONSTANT)
    den = gaussian_blur(m, sigma, cv2.BORDER_CONSTANT)
    out = num / np.maximum(den, 1e-12)[..., None]
    out[den < 1e-6] = 0.0
    return out.astype(np.float32, copy=False)


def lab_image(color: npt.NDArray[np.uint8]) -> Float32Array:
    """(H, W, 3) uint8 RGB → (H, W, 3) float32 CIELab / 100 (L in [0, 1], a, b ≈ [−1, 1])."""
    img = np.asarray(color)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) RGB image, got {img.shape}")
    return (rgb2lab(img) / 100.0).astype(np.float32)


def soft_l2_normalize(x: Float32Array, eps: float) -> Float32Array:
    """``x / sqrt(‖x‖² + eps²)`` along the last axis: unit norm for strong descriptors, → 0 for
    descriptors much weaker than ``eps`` (flat, textureless regions)."""
    norm = np.sqrt(np.sum(x.astype(np.float64) ** 2, axis=-1, keepdims=True) + eps * eps)
    return (x / norm).astype(np.float32)


# --------------------------------------------------------------------------- DAISY


def daisy_dim(rings: int, histograms: int, orientations: int) -> int:
    """The length of one DAISY descriptor: ``(rings · histograms + 1) · orientations``."""
    return (rings * histograms + 1) * orientations


def dense_daisy(
    gray: Float32Array,
    rows: npt.ArrayLike,
    cols: npt.ArrayLike,
    radius: int,
    rings: int = 2,
    histograms: int = 6,
    orientations: int = 8,
) -> Float32Array:
    """Unnormalised DAISY descriptors (Tola et al., 2010) on a grid of pixel centres.

    The same descriptor as ``skimage.feature.daisy(..., normalization='off')`` with its default
    ring radii and sigmas, but evaluated only at the requested centres instead of at every pixel
    (skimage builds a (D, H, W) array, ~0.3 GB at 640×480, and then subsamples), with OpenCV
    blurs. Centres and rings may lie outside the image: it is extended by symmetric reflection
    (scipy's ``reflect``) first. A test checks equality with skimage.

    Args:
        gray: (H, W) float32 intensity in [0, 1].
        rows: (n,) integer row (v) of each grid row's centres.
        cols: (m,) integer column (u) of each grid column's centres.
        radius: outer ring radius, pixels.
        rings, histograms, orientations: DAISY layout (skimage's meaning).

    Returns:
        (n, m, D) float32 with ``D = daisy_dim(rings, histograms, orientations)``, laid out like
        skimage's: the centre histogram, then ring by ring, histogram by histogram.
    """
    img = np.asarray(gray, dtype=np.float32)
    r = np.asarray(rows, dtype=np.int64).reshape(-1)
    c = np.asarray(cols, dtype=np.int64).reshape(-1)
    h, w = img.shape
    over = max(0, -int(r.min()), int(r.max()) - (h - 1), -int(c.min()), int(c.max()) - (w - 1))
    pad = int(radius) + over + 1
    img = np.pad(img, pad, mode="symmetric")
    r = r + pad
    c = c + pad

    dx = np.zeros_like(img)
    dy = np.zeros_like(img)
    dx[:, :-1] = np.diff(img, axis=1)
    dy[:-1, :] = np.diff(img, axis=0)
    mag = np.sqrt(dx * dx + dy * dy)
    ori = np.arctan2(dy, dx)
    kappa = orientations / math.pi
    angles = [2.0 * o * math.pi / orientations - math.pi for o in range(orientations)]
    hist = [np.exp(kappa * np.cos(ori - a)).astype(np.float32) * mag for a in angles]

    sigmas = [radius * (i + 1) / float(2 * rings) for i in range(rings)]
    ring_radii = [radius * (i + 1) / float(rings) for i in range(rings)]
    theta = [2.0 * math.pi * j / histograms for j in range(histograms)]
    rr, cc = np.meshgrid(r, c, indexing="ij")
    out = np.empty((r.size, c.size, daisy_dim(rings, histograms, orientations)), dtype=np.float32)

    def smoothed(sigma: float) -> Float32Array:
        return np.stack([gaussian_blur(hb, sigma) for hb in hist], axis=-1)

    level = smoothed(sigmas[0])
    out[:, :, :orientations] = level[rr, cc]
    idx = orientations
    for i in range(rings):
        if i > 0:
            level = smoothed(sigmas[i])
        for t in theta:
            oy = int(round(ring_radii[i] * math.sin(t)))
            ox = int(round(ring_radii[i] * math.cos(t)))
            out[:, :, idx : idx + orientations] = level[rr + oy, cc + ox]
            idx += orientations
    return out


# --------------------------------------------------------------------------- rgb


@dataclass(frozen=True)
class RGBConfig:
    """Options of the ``rgb`` baseline.

    Attributes:
        blur_sigma_px: mask-normalised Gaussian blur of the colour, pixels; 0 (default) = raw.
        use_mask: blur inside the object mask when the view has one (else inside valid depth).
    """

    blur_sigma_px: float = 0.0
    use_mask: bool = True


class RGBBackbone:
    """Raw colour: (H, W, 3) RGB in [0, 1], stride 1. ``dim`` = 3."""

    def __init__(self, config: RGBConfig | None = None, name: str = "rgb") -> None:
        self.config = config if config is not None else RGBConfig()
        self.name = name
        self.dim = 3

    def extract(self, view: RGBDView) -> FeatureMap:
        """(H, W, 3) colour in [0, 1] at every pixel."""
        rgb = np.asarray(view.color, dtype=np.float32) / 255.0
        if self.config.blur_sigma_px > 0:
            support = support_mask(view, self.config.use_mask)
            if not support.any():
                support = np.ones_like(support)
            rgb = masked_blur(rgb, support, self.config.blur_sigma_px)
        return FeatureMap(features=rgb, stride=1.0)


# --------------------------------------------------------------------------- lab-daisy


@dataclass(frozen=True)
class LabDaisyConfig:
    """Options of ``lab-daisy`` (multi-scale colour + DAISY).

    Attributes:
        step: grid spacing in pixels; the map has stride ``step`` and offset 0, i.e. cells at
            pixels ``0, step, 2·step, …`` up to the first one at or beyond the last pixel.
        lab_sigmas_px: Gaussian scales of the mask-normalised CIELab blur, pixels
            (default 2, 6, 15, 30): 3 channels per scale.
        daisy_radii_px: DAISY outer radii, pixels (default 15 and 45).
        daisy_rings, daisy_histograms, daisy_orientations: DAISY layout (default 2, 6, 8: 104
            values per radius).
        color_weight, daisy_weight: group weights (see the module docstring).
        daisy_eps: soft-normalisation floor of a DAISY group (see :func:`soft_l2_normalize`),
            in the unnormalised descriptor's units (intensity in [0, 1] per pixel).
        use_mask: describe the object mask when the view has one: colour is blurred inside it,
            and for DAISY the pixels outside it are set to the mask's mean intensity, so only the
            object's texture and silhouette count, not the background. Without a mask (or with
            ``use_mask`` off) colour is blurred inside the valid-depth pixels and DAISY sees the
            whole image.
    """

    step: int = 4
    lab_sigmas_px: tuple[float, ...] = (2.0, 6.0, 15.0, 30.0)
    daisy_radii_px: tuple[int, ...] = (15, 45)
    daisy_rings: int = 2
    daisy_histograms: int = 6
    daisy_orientations: int = 8
    color_weight: float = 1.0
    daisy_weight: float = 1.0
    daisy_eps: float = 1e-2
    use_mask: bool = True

    def __post_init__(self) -> None:
        if self.step < 1:
            raise ValueError(f"step must be ≥ 1, got {self.step}")
        if not self.lab_sigmas_px and not self.daisy_radii_px:
            raise ValueError("lab-daisy needs at least one colour scale or one DAISY radius")

    @property
    def dim(self) -> int:
        """``3 · len(lab_sigmas_px)
        + len(daisy_radii_px) · (rings · histograms + 1) · orientations`` (220 by default)."""
        per = daisy_dim(self.daisy_rings, self.daisy_histograms, self.daisy_orientations)
        return 3 * len(self.lab_sigmas_px) + per * len(self.daisy_radii_px)


def grid_positions(size: int, step: int) -> npt.NDArray[np.int64]:
    """``0, step, 2·step, …`` up to the first position ≥ ``size − 1``: the grid covers the axis."""
    n = int(math.ceil((size - 1) / step)) + 1 if size > 1 else 1
    return np.arange(n, dtype=np.int64) * step


class LabDaisyBackbone:
    """Multi-scale CIELab colour + DAISY, on a ``step``-pixel grid (see :class:`LabDaisyConfig`).

    Channels, in order: for each ``σ`` in ``lab_sigmas_px`` the mask-normalised blurred
    (L, a, b) / 100 times ``color_weight / sqrt(#σ)``; then for each DAISY radius the
    soft-L2-normalised descriptor times ``daisy_weight / sqrt(#radii)``.
    """

    def __init__(self, config: LabDaisyConfig | None = None, name: str = "lab-daisy") -> None:
        self.config = config if config is not None else LabDaisyConfig()
        self.name = name
        self.dim = self.config.dim

    def extract(self, view: RGBDView) -> FeatureMap:
        """(ceil((H−1)/step)+1, ceil((W−1)/step)+1, ``dim``) map, stride ``step``, offset 0."""
        cfg = self.config
        lab = lab_image(view.color)
        h, w = lab.shape[:2]
        support = support_mask(view, cfg.use_mask)
        if not support.any():
            support = np.ones((h, w), dtype=bool)
        rows = grid_positions(h, cfg.step)
        cols = grid_positions(w, cfg.step)
        rr = np.minimum(rows, h - 1)[:, None]
        cc = np.minimum(cols, w - 1)[None, :]
        groups: list[Float32Array] = []
        color_scale = cfg.color_weight / math.sqrt(max(len(cfg.lab_sigmas_px), 1))
        for sigma in cfg.lab_sigmas_px:
            groups.append(masked_blur(lab, support, sigma)[rr, cc] * color_scale)
        if cfg.daisy_radii_px:
            gray = lab[..., 0].copy()
            if cfg.use_mask and view.mask is not None:
                gray[~support] = float(gray[support].mean())
            daisy_scale = cfg.daisy_weight / math.sqrt(len(cfg.daisy_radii_px))
            for radius in cfg.daisy_radii_px:
                desc = dense_daisy(
                    gray,
                    rows,
                    cols,
                    int(radius),
                    cfg.daisy_rings,
                    cfg.daisy_histograms,
                    cfg.daisy_orientations,
                )
                groups.append(soft_l2_normalize(desc, cfg.daisy_eps) * daisy_scale)
        feats = np.concatenate(groups, axis=-1).astype(np.float32)
        return FeatureMap(features=feats, stride=float(cfg.step), offset=(0.0, 0.0))


# --------------------------------------------------------------------------- fpfh-color


@dataclass(frozen=True)
class FpfhColorConfig:
    """Options of ``fpfh-color`` (2.5-D geometry of the view's own cloud + height + colour).

    Attributes:
        radii_m: FPFH feature radii, metres (default 3 and 6 cm): 33 values each.
        voxel_per_radius: FPFH at radius ``r`` is computed on the view's cloud voxel-downsampled
            to ``r / voxel_per_radius`` (default 5: 6 mm and 12 mm voxels), and every pixel takes
            the FPFH of its nearest voxel point in 3-D. This keeps a large radius cheap.
        normal_voxel_m: voxel size of the cloud on which normals are estimated (default 3 mm).
        normal_radius_m, normal_max_nn: normal estimation (open3d hybrid KD-tree search),
            defaults 1.2 cm and 30 neighbours; normals point toward the camera.
        fpfh_max_nn: neighbour cap of the FPFH hybrid search (default 100).
        height_scale_m: the height channel is world z divided by this (default 0.1 m, so
            10 cm above the table → 1).
        color_sigma_px: mask-normalised blur of the colour channels, pixels (default 2).
        fpfh_weight, height_weight, color_weight: group weights (module docstring).
        fpfh_eps: soft-normalisation floor of an FPFH group (its histograms sum to 100 each).
        use_mask: describe only the object mask's pixels when the view has one (the cloud is
            the masked 2.5-D cloud); otherwise every pixel with valid depth.
    """

    radii_m: tuple[float, ...] = (0.03, 0.06)
    voxel_per_radius: float = 5.0
    normal_voxel_m: float = 0.003
    normal_radius_m: float = 0.012
    normal_max_nn: int = 30
    fpfh_max_nn: int = 100
    height_scale_m: float = 0.1
    color_sigma_px: float = 2.0
    fpfh_weight: float = 1.0
    height_weight: float = 1.0
    color_weight: float = 1.0
    fpfh_eps: float = 1e-3
    use_mask: bool = True

    @property
    def dim(self) -> int:
        """``33 · len(radii_m) + 1 + 3`` (70 with the defaults)."""
        return 33 * len(self.radii_m) + 4


def camera_points(
    view: RGBDView, support: BoolArray
) -> tuple[npt.NDArray[np.float64], tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]]:
    """Back-project the ``support`` pixels that have valid depth into the CAMERA frame.

    Returns:
        ``(points, (rows, cols))``: (M, 3) float64 camera-frame points (OpenCV axes, metres)
        and the pixel indices they came from, row-major.
    """
    keep = support & valid_depth(view)
    rows, cols = np.nonzero(keep)
    z = np.asarray(view.depth_m, dtype=np.float64)[rows, cols]
    K = np.asarray(view.K, dtype=np.float64)
    fx, fy, skew, cx, cy = K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]
    y = (rows - cy) / fy
    x = (cols - cx - skew * y) / fx
    return np.stack([x * z, y * z, z], axis=1), (rows, cols)


class FpfhColorBackbone:
    """FPFH at several radii + height + colour, per pixel (see :class:`FpfhColorConfig`).

    Geometry is computed in the view's camera frame from that view's depth only, so the FPFH
    channels do not depend on ``cam_to_world``; only the height channel (world z) does.
    Channels, in order: for each radius the soft-L2-normalised FPFH (33) times
    ``fpfh_weight / sqrt(#radii)``; height ``z / height_scale_m · height_weight``; CIELab / 100
    times ``color_weight``. Stride 1, zeros outside the support or without depth.
    """

    def __init__(self, config: FpfhColorConfig | None = None, name: str = "fpfh-color") -> None:
        self.config = config if config is not None else FpfhColorConfig()
        self.name = name
        self.dim = self.config.dim

    def extract(self, view: RGBDView) -> FeatureMap:
        """(H, W, ``dim``) map, stride 1."""
        feats, _ = self.pixel_features(view)
        return FeatureMap(features=feats, stride=1.0)

    def pixel_features(self, view: RGBDView) -> tuple[Float32Array, BoolArray]:
        """``(features, described)``: the (H, W, ``dim``) stride-1 map and the (H, W) bool
        pixels it describes (support with valid depth; features are zero elsewhere)."""
        import open3d as o3d
        from pykdtree.kdtree import KDTree

        cfg = self.config
        h, w = view.depth_m.shape[:2]
        out = np.zeros((h, w, self.dim), dtype=np.float32)
        support = support_mask(view, cfg.use_mask)
        pts, (rows, cols) = camera_points(view, support)
        described = np.zeros((h, w), dtype=bool)
        if pts.shape[0] == 0:
            return out, described
        described[rows, cols] = True

        base = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        base = base.voxel_down_sample(cfg.normal_voxel_m)
        base.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(
                radius=cfg.normal_radius_m, max_nn=cfg.normal_max_nn
            )
        )
        base.orient_normals_towards_camera_location(np.zeros(3))

        values: list[Float32Array] = []
        fpfh_scale = cfg.fpfh_weight / math.sqrt(max(len(cfg.radii_m), 1))
        for radius in cfg.radii_m:
            cloud = base.voxel_down_sample(radius / cfg.voxel_per_radius)
            normals = np.asarray(cloud.normals)
            norm = np.linalg.norm(normals, axis=1, keepdims=True)
            cloud.normals = o3d.utility.Vector3dVector(normals / np.maximum(norm, 1e-12))
            fpfh = o3d.pipelines.registration.compute_fpfh_feature(
                cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=cfg.fpfh_max_nn)
            )
            desc = np.asarray(fpfh.data, dtype=np.float32).T
            tree = KDTree(np.asarray(cloud.points, dtype=np.float64))
            _, nearest = tree.query(pts, k=1)
            values.append(soft_l2_normalize(desc, cfg.fpfh_eps)[nearest] * fpfh_scale)

        T = np.asarray(view.cam_to_world, dtype=np.float64)
        z_world = pts @ T[2, :3] + T[2, 3]
        height = z_world / cfg.height_scale_m * cfg.height_weight
        values.append(height.astype(np.float32)[:, None])
        lab = masked_blur(lab_image(view.color), described, cfg.color_sigma_px)
        values.append(lab[rows, cols] * cfg.color_weight)
        out[rows, cols] = np.concatenate(values, axis=1)
        return out, described


# --------------------------------------------------------------------------- combined


@dataclass(frozen=True)
class CombinedConfig:
    """Options of ``combined`` (``lab-daisy`` ⊕ ``fpfh-color``).

    Attributes:
        lab_daisy: the ``lab-daisy`` part; its ``step`` sets the map's grid.
        fpfh: the ``fpfh-color`` part.
        lab_daisy_weight, fpfh_weight: multiply each part's channels (default 1 each).
    """

    lab_daisy: LabDaisyConfig = field(default_factory=LabDaisyConfig)
    fpfh: FpfhColorConfig = field(default_factory=FpfhColorConfig)
    lab_daisy_weight: float = 1.0
    fpfh_weight: float = 1.0

    @property
    def dim(self) -> int:
        """``lab_daisy.dim + fpfh.dim`` (290 with the defaults)."""
        return self.lab_daisy.dim + self.fpfh.dim


class CombinedBackbone:
    """``lab-daisy`` channels then ``fpfh-color`` channels, on the ``lab-daisy`` grid.

    A grid cell takes the ``fpfh-color`` features of the nearest described pixel in the image
    plane (itself when it is described), so bilinear sampling at an object pixel near the
    silhouette mixes object values only, never the zeros of pixels without depth.
    """

    def __init__(self, config: CombinedConfig | None = None, name: str = "combined") -> None:
        self.config = config if config is not None else CombinedConfig()
        self.name = name
        self.dim = self.config.dim
        self._lab_daisy = LabDaisyBackbone(self.config.lab_daisy)
        self._fpfh = FpfhColorBackbone(self.config.fpfh)

    def extract(self, view: RGBDView) -> FeatureMap:
        """(ceil((H−1)/step)+1, ceil((W−1)/step)+1, ``dim``) map, stride ``step``, offset 0."""
        cfg = self.config
        ld = self._lab_daisy.extract(view)
        full, described = self._fpfh.pixel_features(view)
        h, w = described.shape
        step = cfg.lab_daisy.step
        rr = np.minimum(grid_positions(h, step), h - 1)[:, None]
        cc = np.minimum(grid_positions(w, step), w - 1)[None, :]
        if described.any() and not described.all():
            near_r, near_c = ndimage.distance_transform_edt(
                ~described, return_distances=False, return_indices=True
            )
            geo = full[near_r[rr, cc], near_c[rr, cc]]
        else:
            geo = full[rr, cc]
        feats = np.concatenate(
            [ld.features * cfg.lab_daisy_weight, geo * cfg.fpfh_weight], axis=-1
        ).astype(np.float32)
        return FeatureMap(features=feats, stride=ld.stride, offset=ld.offset)
