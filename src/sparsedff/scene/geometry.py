"""Back-projection, projection and multi-view fusion, keeping the pixel ↔ point correspondence.

Conventions (see :mod:`sparsedff.scene.types`): OpenCV pinhole camera (x right, y down,
z forward), pixel ``(u, v) = (column, row)`` with integer coordinates at pixel centres, depth
along the optical axis, world in metres with z up, ``cam_to_world`` mapping camera to world.

A pixel ``(u, v)`` with depth ``z`` back-projects to the camera point
``z · K⁻¹ [u, v, 1]ᵀ`` and then to world with ``cam_to_world``; :func:`project` is the exact
inverse. Every point of a :class:`PointCloud` remembers the view it came from and its pixel
there, so per-pixel quantities (colours, 2D features) can be looked up as
``image[view_id][pixel[:, 1], pixel[:, 0]]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from sparsedff.errors import InputError
from sparsedff.scene.types import FloatArray, RGBDView, Scene

IntArray = npt.NDArray[np.int64]
Index = npt.NDArray[np.bool_] | npt.NDArray[np.integer] | Sequence[int]


@dataclass(frozen=True, eq=False)
class ViewPoints:
    """The valid pixels of one view, back-projected.

    Attributes:
        points: (N, 3) float64 world points, metres.
        colors: (N, 3) uint8 RGB of each point's pixel.
        pixels: (N, 2) int64 ``(u, v) = (column, row)`` of each point in the view, in row-major
            pixel order.
    """

    points: FloatArray
    colors: npt.NDArray[np.uint8]
    pixels: IntArray

    def __len__(self) -> int:
        return int(self.points.shape[0])


@dataclass(frozen=True, eq=False)
class PointCloud:
    """A fused point cloud whose points keep their source view and pixel.

    Attributes:
        points: (N, 3) float64 world points, metres.
        colors: (N, 3) uint8 RGB.
        view_id: (N,) int64 index into ``Scene.views`` of the view each point came from.
        pixel: (N, 2) int64 ``(u, v) = (column, row)`` of each point in its view.
        normals: (N, 3) float64 unit normals in world coordinates, or ``None``.
    """

    points: FloatArray
    colors: npt.NDArray[np.uint8]
    view_id: IntArray
    pixel: IntArray
    normals: FloatArray | None = None

    def __post_init__(self) -> None:
        n = self.points.shape[0] if self.points.ndim == 2 else -1
        checks = {
            "points": self.points.shape == (n, 3),
            "colors": self.colors.shape == (n, 3) and self.colors.dtype == np.uint8,
            "view_id": self.view_id.shape == (n,),
            "pixel": self.pixel.shape == (n, 2),
            "normals": self.normals is None or self.normals.shape == (n, 3),
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"PointCloud arrays are not aligned (N = {n}): {', '.join(bad)}")

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @classmethod
    def empty(cls) -> PointCloud:
        """A cloud with no points."""
        return cls(
            points=np.zeros((0, 3)),
            colors=np.zeros((0, 3), dtype=np.uint8),
            view_id=np.zeros((0,), dtype=np.int64),
            pixel=np.zeros((0, 2), dtype=np.int64),
        )

    def select(self, index: Index) -> PointCloud:
        """The subset given by an (N,) boolean mask or by integer indices (in that order).

        All arrays, normals included, stay aligned.
        """
        idx = np.asarray(index)
        if idx.dtype == np.bool_:
            if idx.shape != (len(self),):
                raise ValueError(f"boolean mask of shape {idx.shape} for a cloud of {len(self)}")
        elif idx.size == 0:
            idx = np.zeros((0,), dtype=np.int64)
        elif not np.issubdtype(idx.dtype, np.integer):
            raise TypeError(f"index must be boolean or integer, got {idx.dtype}")
        return PointCloud(
            points=self.points[idx],
            colors=self.colors[idx],
            view_id=self.view_id[idx],
            pixel=self.pixel[idx],
            normals=None if self.normals is None else self.normals[idx],
        )

    def with_normals(self, normals: FloatArray | None) -> PointCloud:
        """The same cloud with (N, 3) ``normals`` (or none)."""
        return replace(self, normals=None if normals is None else np.asarray(normals, np.float64))

    def of_view(self, view_id: int) -> PointCloud:
        """The points that came from view ``view_id``."""
        return self.select(self.view_id == view_id)

    @staticmethod
    def concatenate(clouds: Sequence[PointCloud]) -> PointCloud:
        """Concatenate clouds (normals are kept only if every cloud has them)."""
        if not clouds:
            return PointCloud.empty()
        normals = (
            np.concatenate([c.normals for c in clouds if c.normals is not None])
            if all(c.normals is not None for c in clouds)
            else None
        )
        return PointCloud(
            points=np.concatenate([c.points for c in clouds]),
            colors=np.concatenate([c.colors for c in clouds]),
            view_id=np.concatenate([c.view_id for c in clouds]),
            pixel=np.concatenate([c.pixel for c in clouds]),
            normals=normals,
        )


def _intrinsics(K: FloatArray) -> tuple[float, float, float, float, float]:
    K = np.asarray(K, dtype=np.float64)
    return float(K[0, 0]), float(K[1, 1]), float(K[0, 1]), float(K[0, 2]), float(K[1, 2])


def backproject(view: RGBDView) -> ViewPoints:
    """Back-project every valid pixel (finite depth > 0) of ``view`` to world coordinates.

    Pixel ``(u, v)`` with depth ``z`` goes to the camera point ``(x z, y z, z)`` with
    ``y = (v − cy) / fy`` and ``x = (u − cx − s y) / fx`` (``s`` = K[0, 1], normally 0), i.e.
    ``z K⁻¹ [u, v, 1]ᵀ``, then to world with ``cam_to_world``.

    Returns:
        :class:`ViewPoints` in row-major pixel order.
    """
    depth = np.asarray(view.depth_m, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > 0.0)
    rows, cols = np.nonzero(valid)
    z = depth[rows, cols]
    fx, fy, skew, cx, cy = _intrinsics(view.K)
    y = (rows - cy) / fy
    x = (cols - cx - skew * y) / fx
    cam = np.stack([x * z, y * z, z], axis=1)
    T = np.asarray(view.cam_to_world, dtype=np.float64)
    world = cam @ T[:3, :3].T + T[:3, 3]
    pixels = np.stack([cols, rows], axis=1).astype(np.int64)
    colors = np.asarray(view.color)[rows, cols]
    return ViewPoints(points=world, colors=colors.astype(np.uint8, copy=False), pixels=pixels)


def project(
    points: npt.ArrayLike, K: npt.ArrayLike, cam_to_world: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Project world points into a camera; the inverse of :func:`backproject`.

    Args:
        points: (N, 3) world points, metres.
        K: (3, 3) intrinsics.
        cam_to_world: (4, 4) rigid camera → world transform.

    Returns:
        ``(uv, depth)``: (N, 2) float64 pixel coordinates ``(u, v)`` (pixel centres at integers)
        and (N,) float64 depth along the optical axis. ``uv`` is NaN where ``depth ≤ 0``
        (behind or on the camera plane).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    T = np.asarray(cam_to_world, dtype=np.float64)
    cam = (pts - T[:3, 3]) @ T[:3, :3]
    z = cam[:, 2]
    front = z > 0.0
    safe_z = np.where(front, z, 1.0)
    x = cam[:, 0] / safe_z
    y = cam[:, 1] / safe_z
    fx, fy, skew, cx, cy = _intrinsics(np.asarray(K, dtype=np.float64))
    uv = np.stack([fx * x + skew * y + cx, fy * y + cy], axis=1)
    uv[~front] = np.nan
    return uv, z


def camera_centers(scene: Scene) -> FloatArray:
    """(V, 3) world positions of the scene's camera centres, in view-id order."""
    return np.stack([np.asarray(v.cam_to_world, dtype=np.float64)[:3, 3] for v in scene.views])


def fuse(scene: Scene, *, use_mask: bool = False, crop: bool = True) -> PointCloud:
    """Fuse all views of ``scene`` into one cloud, keeping each point's view id and pixel.

    Args:
        scene: the scene.
        use_mask: keep only pixels inside each view's object mask (every view must have one).
        crop: keep only points inside ``scene.workspace`` (ignored when it has none).

    Returns:
        The concatenation of the views' back-projections in view order (row-major pixel order
        within a view), after the mask and crop.

    Raises:
        InputError: naming the scene if a mask is requested but missing, or if no point is left.
    """
    clouds = []
    for i, view in enumerate(scene.views):
        vp = backproject(view)
        keep = np.ones(len(vp), dtype=bool)
        if use_mask:
            if view.mask is None:
                raise InputError(
                    scene.label, f"view {view.name!r} has no mask but the object mask was requested"
                )
            keep = np.asarray(view.mask, dtype=bool)[vp.pixels[:, 1], vp.pixels[:, 0]]
        clouds.append(
            PointCloud(
                points=vp.points[keep],
                colors=vp.colors[keep],
                view_id=np.full(int(keep.sum()), i, dtype=np.int64),
                pixel=vp.pixels[keep],
            )
        )
    cloud = PointCloud.concatenate(clouds)
    if len(cloud) == 0:
        what = "inside the object masks" if use_mask else "with valid depth"
        raise InputError(scene.label, f"the fused point cloud is empty (no pixels {what})")
    if crop and scene.workspace is not None:
        before = len(cloud)
        cloud = cloud.select(scene.workspace.contains(cloud.points))
        if len(cloud) == 0:
            raise InputError(
                scene.label,
                f"the fused point cloud is empty after the workspace crop ({before} points "
                "before it, none inside the workspace box)",
            )
    return cloud
