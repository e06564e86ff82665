"""Cleaning a fused cloud: table-plane removal, outlier removal, voxel down-sampling, normals.

Every operation returns a *subset of the real points* (never averaged points), so each kept
point still has its ``view_id`` and ``pixel`` and per-pixel features can be lifted onto it.
The geometric work is done by Open3D (RANSAC plane fit, statistical outliers, normals) or by
vectorised numpy (voxel keys). Open3D is imported on first use, so importing
:mod:`sparsedff.scene` stays fast.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from sparsedff.errors import InputError
from sparsedff.scene._o3d import o3d_cloud, o3d_module
from sparsedff.scene.align import align_views
from sparsedff.scene.geometry import PointCloud, camera_centers, fuse
from sparsedff.scene.types import FloatArray, Scene

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlaneFit:
    """A plane ``normal · x + offset = 0`` in world coordinates.

    Attributes:
        normal: (3,) unit normal, pointing to the side called "above" (towards ``up`` when a
            hint was given, else towards the side with more off-plane points).
        offset: signed offset, metres.
        inliers: number of cloud points within the distance threshold.
    """

    normal: FloatArray
    offset: float
    inliers: int

    def signed_distance(self, points: FloatArray) -> FloatArray:
        """(N, 3) points → (N,) signed distances, metres, positive above the plane."""
        return np.asarray(points, dtype=np.float64) @ self.normal + self.offset


def fit_table_plane(
    cloud: PointCloud,
    distance_m: float = 0.005,
    *,
    up: npt.ArrayLike | None = None,
    max_tilt_deg: float = 10.0,
    max_below_fraction: float = 0.5,
    min_inlier_fraction: float = 0.05,
    max_attempts: int = 3,
    ransac_n: int = 3,
    num_iterations: int = 1000,
    seed: int = 0,
) -> PlaneFit | None:
    """Find the supporting plane with Open3D's RANSAC ``segment_plane``, refined by least squares.

    Without ``up`` the largest plane is accepted. With ``up`` (a world direction, e.g.
    ``(0, 0, 1)``) a candidate is accepted only if its normal is within ``max_tilt_deg`` of ``up``
    and at most ``max_below_fraction`` of the off-plane points lie below it (so the top face
    of a box is not mistaken for the table); a rejected candidate's inliers are set aside and
    RANSAC runs again, up to ``max_attempts`` times. In every case a plane holding fewer than
    ``min_inlier_fraction`` of the cloud's points is not a table (RANSAC finds such chance
    planes in any clutter), and the search stops.

    Args:
        cloud: the cloud.
        distance_m: RANSAC inlier threshold, metres.
        up: optional world "up" direction, (3,).
        max_tilt_deg: largest angle between the plane normal and ``up``.
        max_below_fraction: largest fraction of off-plane points allowed below the plane.
        min_inlier_fraction: smallest fraction of all points that the plane must hold.
        max_attempts: RANSAC runs before giving up.
        ransac_n: points per RANSAC hypothesis.
        num_iterations: RANSAC iterations per run.
        seed: Open3D's random seed (the fit is deterministic for a given seed).

    Returns:
        The plane, or ``None`` when no acceptable plane was found.
    """
    up_unit = None
    if up is not None:
        up_arr = np.asarray(up, dtype=np.float64).reshape(3)
        up_unit = up_arr / np.linalg.norm(up_arr)
    candidates = np.arange(len(cloud))
    o3d_module().utility.random.seed(int(seed))
    for _ in range(max_attempts):
        if candidates.size < max(ransac_n, 3):
            break
        pcd = o3d_cloud(cloud.points[candidates])
        _, inlier_list = pcd.segment_plane(
            distance_threshold=float(distance_m),
            ransac_n=int(ransac_n),
            num_iterations=int(num_iterations),
        )
        inliers = candidates[np.asarray(inlier_list, dtype=np.int64)]
        if inliers.size < 3:
            break
        pts = cloud.points[inliers]
        centroid = pts.mean(axis=0)
        normal = np.linalg.svd(pts - centroid, full_matrices=False)[2][2]
        if up_unit is not None and normal @ up_unit < 0:
            normal = -normal
        offset = -float(normal @ centroid)
        dist = cloud.points @ normal + offset
        inlier_count = int(np.count_nonzero(np.abs(dist) <= distance_m))
        if inlier_count < min_inlier_fraction * len(cloud):
            break
        above = int(np.count_nonzero(dist > distance_m))
        below = int(np.count_nonzero(dist < -distance_m))
        if up_unit is None:
            if below > above:
                normal, offset, above, below = -normal, -offset, below, above
        else:
            tilt = float(np.degrees(np.arccos(np.clip(normal @ up_unit, -1.0, 1.0))))
            off_plane = above + below
            if tilt > max_tilt_deg or (off_plane and below > max_below_fraction * off_plane):
                candidates = np.setdiff1d(candidates, inliers, assume_unique=True)
                continue
        return PlaneFit(normal=normal, offset=offset, inliers=inlier_count)
    return None


def remove_table_plane(
    cloud: PointCloud,
    distance_m: float = 0.005,
    *,
    up: npt.ArrayLike | None = None,
    remove_below: bool = True,
    max_tilt_deg: float = 10.0,
    max_below_fraction: float = 0.5,
    min_inlier_fraction: float = 0.05,
    num_iterations: int = 1000,
    seed: int = 0,
) -> PointCloud:
    """Remove the table plane (points within ``distance_m``) and, optionally, all points below.

    The plane comes from :func:`fit_table_plane` (same arguments). "Below" is the side opposite
    ``up``; without ``up`` it is the side with fewer off-plane points. When no acceptable plane
    is found the cloud is returned unchanged and a warning is logged.

    Returns:
        The points strictly more than ``distance_m`` above the plane (``remove_below``) or
        farther than ``distance_m`` from it on either side.
    """
    plane = fit_table_plane(
        cloud,
        distance_m,
        up=up,
        max_tilt_deg=max_tilt_deg,
        max_below_fraction=max_below_fraction,
        min_inlier_fraction=min_inlier_fraction,
        num_iterations=num_iterations,
        seed=seed,
    )
    if plane is None:
        _log.warning("no table plane found among %d points; nothing removed", len(cloud))
        return cloud
    dist = plane.signed_distance(cloud.points)
    keep = dist > distance_m if remove_below else np.abs(dist) > distance_m
    return cloud.select(keep)


def remove_outliers(
    cloud: PointCloud, nb_neighbors: int = 20, std_ratio: float = 2.0
) -> PointCloud:
    """Statistical outlier removal (Open3D ``remove_statistical_outlier``).

    A point is dropped when its mean distance to its ``nb_neighbors`` nearest neighbours is
    more than ``std_ratio`` standard deviations above the cloud's average. Clouds with no more
    than ``nb_neighbors`` points are returned unchanged.
    """
    if len(cloud) <= nb_neighbors:
        return cloud
    _, kept = o3d_cloud(cloud.points).remove_statistical_outlier(
        nb_neighbors=int(nb_neighbors), std_ratio=float(std_ratio)
    )
    return cloud.select(np.sort(np.asarray(kept, dtype=np.int64)))


def voxel_downsample(cloud: PointCloud, voxel_m: float) -> PointCloud:
    """Keep one real point per occupied voxel: the one nearest the voxel's centroid.

    Voxels are the world-aligned grid ``floor(x / voxel_m)``. Points are never averaged, so
    every kept point keeps its colour, ``view_id`` and ``pixel``. Ties go to the earlier point;
    the kept points stay in their original order. Every input point is within
    ``√3 · voxel_m`` of a kept point (they share a voxel).
    """
    if not voxel_m > 0.0:
        raise ValueError(f"voxel_m must be positive, got {voxel_m}")
    if len(cloud) == 0:
        return cloud
    keys = np.floor(cloud.points / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    extent = keys.max(axis=0) + 1
    if float(np.prod(extent.astype(np.float64))) < 2.0**62:
        linear = (keys[:, 0] * extent[1] + keys[:, 1]) * extent[2] + keys[:, 2]
        _, inverse, counts = np.unique(linear, return_inverse=True, return_counts=True)
    else:
        _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    n_voxels = counts.size
    centroid = np.stack(
        [np.bincount(inverse, weights=cloud.points[:, k], minlength=n_voxels) for k in range(3)],
        axis=1,
    ) / counts[:, None]
    dist2 = np.sum((cloud.points - centroid[inverse]) ** 2, axis=1)
    order = np.lexsort((np.arange(len(cloud)), dist2, inverse))
    sorted_voxels = inverse[order]
    first = np.concatenate([[0], np.flatnonzero(np.diff(sorted_voxels)) + 1])
    return cloud.select(np.sort(order[first]))


def estimate_normals(
    cloud: PointCloud,
    radius: float,
    *,
    max_nn: int = 30,
    camera_centers: npt.ArrayLike | None = None,
) -> PointCloud:
    """Estimate unit normals with Open3D (hybrid radius / max-nn neighbourhood PCA).

    Args:
        cloud: the cloud.
        radius: neighbourhood radius, metres.
        max_nn: most neighbours used per point.
        camera_centers: optional (V, 3) world camera centres indexed by ``view_id``; when
            given, each normal is flipped to face the camera that saw its point. Otherwise the
            sign is Open3D's (arbitrary).

    Returns:
        The same points with ``normals`` (N, 3) set.
    """
    if len(cloud) == 0:
        return cloud.with_normals(np.zeros((0, 3)))
    pcd = o3d_cloud(cloud.points)
    pcd.estimate_normals(
        o3d_module().geometry.KDTreeSearchParamHybrid(radius=float(radius), max_nn=int(max_nn))
    )
    normals = np.asarray(pcd.normals, dtype=np.float64).copy()
    if camera_centers is not None:
        centers = np.asarray(camera_centers, dtype=np.float64).reshape(-1, 3)
        to_camera = centers[cloud.view_id] - cloud.points
        flip = np.sum(normals * to_camera, axis=1) < 0.0
        normals[flip] *= -1.0
    return cloud.with_normals(normals)


class CloudConfig(BaseModel):
    """Parameters of :func:`prepare_cloud`; the defaults are the ones documented here."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    crop: bool = Field(True, description="Crop to the scene's workspace box (if it has one).")
    use_mask: bool = Field(False, description="Keep only pixels inside the views' object masks.")
    remove_table: bool = Field(True, description="Remove the table plane by RANSAC.")
    table_distance_m: float = Field(
        0.005, gt=0, description="Table inlier threshold, metres (points this close are table)."
    )
    table_up: tuple[float, float, float] | None = Field(
        (0.0, 0.0, 1.0),
        description="World up direction for the table fit (DESIGN: z up); None for no hint.",
    )
    table_max_tilt_deg: float = Field(
        10.0, ge=0, le=90, description="Largest angle between the table normal and table_up."
    )
    remove_below_table: bool = Field(True, description="Also remove everything below the table.")
    remove_outliers: bool = Field(True, description="Statistical outlier removal.")
    outlier_nb_neighbors: int = Field(20, ge=1, description="Neighbours for outlier statistics.")
    outlier_std_ratio: float = Field(2.0, gt=0, description="Outlier threshold in std devs.")
    align_views: bool = Field(
        False,
        description="First refine the views' calibration by multi-view ICP (sparsedff.scene.align, "
        "for calibration errors of millimetres and a degree; off by default: it adds about 2 s "
        "and 1–2 mm of error on exactly calibrated scenes).",
    )
    voxel_m: float | None = Field(
        0.004,
        ge=0,
        description="Voxel size for down-sampling, metres (0 or None: keep every point). 4 mm "
        "keeps roughly 2 000 points on the visible surface of a 10 cm object.",
    )
    normals_radius_m: float | None = Field(
        None, gt=0, description="If set, estimate camera-facing normals with this radius."
    )
    seed: int = Field(0, description="Random seed of the RANSAC table fit.")


def prepare_cloud(scene: Scene, config: CloudConfig | None = None) -> PointCloud:
    """The standard cleaning pipeline: optional view alignment → fuse (workspace crop, optional
    mask) → table removal → outlier removal → voxel down-sampling → optional normals.

    Raises:
        InputError: naming the scene when no point is left after a stage.
    """
    cfg = config or CloudConfig()
    if cfg.align_views:
        scene = align_views(scene)[0]
    cloud = fuse(scene, use_mask=cfg.use_mask, crop=cfg.crop)

    def nonempty(stage: str, result: PointCloud, before: int) -> PointCloud:
        if len(result) == 0:
            raise InputError(
                scene.label, f"no points left after {stage} ({before} points before it)"
            )
        return result

    if cfg.remove_table:
        cloud = nonempty(
            "table removal",
            remove_table_plane(
                cloud,
                cfg.table_distance_m,
                up=cfg.table_up,
                remove_below=cfg.remove_below_table,
                max_tilt_deg=cfg.table_max_tilt_deg,
                seed=cfg.seed,
            ),
            len(cloud),
        )
    if cfg.remove_outliers:
        cloud = nonempty(
            "outlier removal",
            remove_outliers(cloud, cfg.outlier_nb_neighbors, cfg.outlier_std_ratio),
            len(cloud),
        )
    if cfg.voxel_m:
        cloud = voxel_downsample(cloud, cfg.voxel_m)
    if cfg.normals_radius_m is not None:
        cloud = estimate_normals(
            cloud, cfg.normals_radius_m, camera_centers=camera_centers(scene)
        )
    return cloud
