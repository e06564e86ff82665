"""Sensor faults for robustness runs (issue 8): the method gets a damaged copy of the target
scene, the execution the true simulation.

* ``drop_views``: that many views removed (chosen at random per scene);
* ``extrinsic_m`` / ``extrinsic_deg``: every view's ``cam_to_world`` composed with a random
  rigid error, a translation of exactly ``extrinsic_m`` in a random direction and a rotation of
  exactly ``extrinsic_deg`` about a random axis through the camera centre (a calibration error);
* ``missing_depth``: that fraction of every view's valid depth pixels set to 0 (no reading), in
  blobs about 16 pixels across, as a sensor loses depth on dark, shiny or grazing surfaces:
  the pixels under a smooth random field's ``missing_depth`` quantile;
* depth noise is the scene request's own ``depth_noise_m`` (``bench run --depth-noise-m``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field
from scipy import ndimage

from sparsedff.scene.types import Scene
from sparsedff.transforms import axis_angle_to_matrix_np


class SensorPerturbation(BaseModel):
    """Faults applied to the method's copy of a target scene."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    drop_views: int = Field(0, ge=0)
    extrinsic_m: float = Field(0.0, ge=0)
    extrinsic_deg: float = Field(0.0, ge=0)
    missing_depth: float = Field(0.0, ge=0, lt=1)

    @property
    def active(self) -> bool:
        return bool(self.drop_views or self.extrinsic_m or self.extrinsic_deg or self.missing_depth)


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


#: Blob size of the missing depth, pixels (the random field's grid spacing).
MISSING_BLOB_PX = 16


def missing_depth_mask(valid: npt.NDArray[np.bool_], fraction: float, rng: np.random.Generator) -> npt.NDArray[np.bool_]:
    """(H, W) bool: ``round(fraction · valid.sum())`` of the ``valid`` pixels, in blobs: those
    where a bilinearly upsampled random field (grid spacing :data:`MISSING_BLOB_PX`) is lowest."""
    h, w = valid.shape
    count = int(round(fraction * int(valid.sum())))
    if count == 0:
        return np.zeros_like(valid)
    grid = rng.random((h // MISSING_BLOB_PX + 2, w // MISSING_BLOB_PX + 2))
    field = ndimage.zoom(grid, (h / (grid.shape[0] - 1), w / (grid.shape[1] - 1)), order=1)[:h, :w]
    field = np.where(valid, field, np.inf)
    order = np.argsort(field, axis=None, kind="stable")[:count]
    mask = np.zeros(h * w, dtype=bool)
    mask[order] = True
    return mask.reshape(h, w)


def perturb_scene(scene: Scene, perturbation: SensorPerturbation, seed: int) -> Scene:
    """The scene with the faults applied, deterministic in ``seed``.

    Raises:
        ValueError: when dropping would leave fewer than one view.
    """
    rng = np.random.default_rng([seed, 7])
    views = list(scene.views)
    if perturbation.drop_views:
        if perturbation.drop_views >= len(views):
            raise ValueError(f"cannot drop {perturbation.drop_views} of {len(views)} views")
        drop = set(rng.choice(len(views), perturbation.drop_views, replace=False).tolist())
        views = [v for i, v in enumerate(views) if i not in drop]
    if perturbation.extrinsic_m or perturbation.extrinsic_deg:
        moved = []
        for v in views:
            error = np.eye(4)
            error[:3, :3] = axis_angle_to_matrix_np(
                _unit(rng), np.radians(perturbation.extrinsic_deg), normalize=False, scale_first=True
            )
            error[:3, 3] = perturbation.extrinsic_m * _unit(rng)
            T = np.asarray(v.cam_to_world, dtype=np.float64)
            perturbed = T.copy()
            perturbed[:3, :3] = error[:3, :3] @ T[:3, :3]
            perturbed[:3, 3] = T[:3, 3] + error[:3, 3]
            moved.append(replace(v, cam_to_world=perturbed))
        views = moved
    if perturbation.missing_depth:
        holed = []
        for v in views:
            depth = np.array(v.depth_m, dtype=np.float64)
            depth[missing_depth_mask(depth > 0, perturbation.missing_depth, rng)] = 0.0
            holed.append(replace(v, depth_m=depth))
        views = holed
    return replace(scene, views=tuple(views))
