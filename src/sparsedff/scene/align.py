"""Refining the views' calibration by multi-view ICP (beyond the paper; issue 8's calibration
faults).

A calibration error of a few millimetres and a degree moves each view's surface by up to a
centimetre at the table (1° at 0.7 m is 1.2 cm), so the fused cloud holds up to four offset
copies of every surface. :func:`align_views` moves every view onto the others: each view's
workspace points (no object mask, so the table, which every camera sees, constrains height and
tilt and the objects constrain the rest), down-sampled on a voxel grid, are registered to the
union of the other views by point-to-plane ICP (Open3D), view after view, for a few rounds. The
corrections are then re-centred so that their mean is the identity: the errors of independent
views average out instead of all views following one of them.

Frames: a correction ``C_k`` is a world-frame rigid motion, applied as
``cam_to_world_k ← C_k · cam_to_world_k``. The method only uses the scene (never ground truth).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from sparsedff.scene._o3d import o3d_cloud, o3d_module
from sparsedff.scene.geometry import backproject
from sparsedff.scene.types import FloatArray, Scene


class AlignConfig(BaseModel):
    """Parameters of :func:`align_views` (measured defaults, docs/benchmark.md)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    voxel_m: float = Field(0.008, gt=0, description="Voxel grid of the registered points, metres.")
    max_correspondence_m: float = Field(
        0.02, gt=0, description="ICP correspondence distance, metres (above the errors it corrects)."
    )
    normals_radius_m: float = Field(0.015, gt=0, description="Radius of the normals for point-to-plane ICP.")
    rounds: int = Field(2, ge=1, description="Passes over the views.")
    iterations: int = Field(30, ge=1, description="ICP iterations per registration.")
    min_fitness: float = Field(
        0.3, ge=0, le=1, description="A registration matching fewer of the view's points is not applied."
    )


@dataclass(frozen=True)
class AlignReport:
    """What :func:`align_views` did.

    Attributes:
        corrections: (K, 4, 4) world-frame corrections, ``cam_to_world ← C · cam_to_world``.
        fitness: (K,) fraction of each view's points matched in its last registration.
        rmse_m: (K,) inlier RMSE of each view's last registration, metres.
    """

    corrections: FloatArray
    fitness: FloatArray
    rmse_m: FloatArray

    @property
    def translation_m(self) -> FloatArray:
        """(K,) size of each correction's translation at the camera centre, metres."""
        return np.linalg.norm(self.corrections[:, :3, 3], axis=1)

    @property
    def rotation_deg(self) -> FloatArray:
        """(K,) angle of each correction's rotation, degrees."""
        cos = (np.trace(self.corrections[:, :3, :3], axis1=1, axis2=2) - 1.0) / 2.0
        return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _view_points(scene: Scene, index: int, voxel_m: float) -> FloatArray:
    """(M, 3) the view's valid points inside the workspace, one per occupied voxel."""
    points = backproject(scene.views[index]).points
    if scene.workspace is not None:
        points = points[scene.workspace.contains(points)]
    if points.shape[0] == 0:
        return points
    keys = np.floor(points / voxel_m).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


def _mean_rigid(transforms: FloatArray) -> FloatArray:
    """The rigid motion closest to the mean of (K, 4, 4) rigid motions (rotation by SVD)."""
    mean = transforms.mean(axis=0)
    U, _, Vt = np.linalg.svd(mean[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = mean[:3, 3]
    return out


def align_views(scene: Scene, config: AlignConfig | None = None) -> tuple[Scene, AlignReport]:
    """The scene with every view's ``cam_to_world`` refined by ICP against the other views.

    Args:
        scene: the scene (at least two views with overlapping workspace points).
        config: parameters.

    Returns:
        The corrected scene (images, depth and intrinsics unchanged) and an :class:`AlignReport`.
        A scene with fewer than two views is returned unchanged.
    """
    cfg = config or AlignConfig()
    K = len(scene.views)
    corrections = np.repeat(np.eye(4)[None], K, axis=0)
    fitness, rmse = np.zeros(K), np.zeros(K)
    if K < 2:
        return scene, AlignReport(corrections, fitness, rmse)
    o3d = o3d_module()
    base = [_view_points(scene, k, cfg.voxel_m) for k in range(K)]
    clouds = []
    for points in base:
        cloud = o3d_cloud(points)
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normals_radius_m, max_nn=30))
        clouds.append(cloud)
    method = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    criteria = o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=cfg.iterations)

    def moved(k: int) -> FloatArray:
        return base[k] @ corrections[k][:3, :3].T + corrections[k][:3, 3]

    for _ in range(cfg.rounds):
        for k in range(K):
            others = [j for j in range(K) if j != k and base[j].shape[0]]
            if base[k].shape[0] == 0 or not others:
                continue
            target = o3d_cloud(np.concatenate([moved(j) for j in others]))
            target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normals_radius_m, max_nn=30))
            source = o3d_cloud(moved(k))
            result = o3d.pipelines.registration.registration_icp(
                source, target, cfg.max_correspondence_m, np.eye(4), method, criteria
            )
            fitness[k], rmse[k] = float(result.fitness), float(result.inlier_rmse)
            if result.fitness >= cfg.min_fitness:
                corrections[k] = np.asarray(result.transformation) @ corrections[k]
    centre = np.linalg.inv(_mean_rigid(corrections))
    corrections = np.einsum("ij,kjl->kil", centre, corrections)
    views = tuple(
        replace(v, cam_to_world=corrections[k] @ np.asarray(v.cam_to_world, dtype=np.float64))
        for k, v in enumerate(scene.views)
    )
    return replace(scene, views=views), AlignReport(corrections, fitness, rmse)
