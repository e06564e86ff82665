"""Typed RGBD views and scenes (DESIGN §3.2).

Camera convention: OpenCV pinhole, x right, y down, z forward; pixel (u, v) = (column, row)
with integer coordinates at pixel centres. World: metres, z up; ``cam_to_world`` maps camera
coordinates to world coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from sparsedff.transforms import inverse_transform_np

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Workspace:
    """An axis-aligned box in world coordinates, metres."""

    min: tuple[float, float, float]
    max: tuple[float, float, float]

    def contains(self, points: FloatArray) -> npt.NDArray[np.bool_]:
        """(N, 3) world points → (N,) inside the closed box."""
        lo = np.asarray(self.min)
        hi = np.asarray(self.max)
        return np.all((points >= lo) & (points <= hi), axis=-1)


@dataclass(frozen=True)
class RGBDView:
    """One calibrated RGBD image.

    Attributes:
        name: view name, unique in the scene (``cam0`` …).
        color: (H, W, 3) uint8 RGB.
        depth_m: (H, W) float64 metric depth along the optical axis; 0 where there is no reading.
        K: (3, 3) intrinsics, OpenCV convention.
        cam_to_world: (4, 4) rigid transform, camera (OpenCV) → world.
        mask: (H, W) bool object-of-interest mask, or ``None``.
    """

    name: str
    color: npt.NDArray[np.uint8]
    depth_m: FloatArray
    K: FloatArray
    cam_to_world: FloatArray
    mask: npt.NDArray[np.bool_] | None = None

    @property
    def height(self) -> int:
        return int(self.depth_m.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth_m.shape[1])

    @property
    def camera_center(self) -> FloatArray:
        """(3,) the camera's optical centre in world coordinates, metres."""
        return np.asarray(self.cam_to_world, dtype=np.float64)[:3, 3].copy()

    @property
    def world_to_cam(self) -> FloatArray:
        """(4, 4) the rigid inverse of ``cam_to_world``: world → camera (OpenCV)."""
        return inverse_transform_np(self.cam_to_world)


@dataclass(frozen=True)
class Scene:
    """A set of calibrated views of one tabletop, with an optional workspace box.

    Attributes:
        views: the K views, in file order; a point's view id indexes this tuple.
        workspace: optional crop box in world coordinates.
        depth_unit_m: metres per depth-PNG unit, kept so a scene can be written back unchanged.
        path: the scene directory this scene was read from (or written to), for messages;
            ``None`` for a scene built in memory.
    """

    views: tuple[RGBDView, ...]
    workspace: Workspace | None = None
    depth_unit_m: float = 0.001
    path: Path | None = None

    @property
    def view_names(self) -> tuple[str, ...]:
        """The views' names, in view-id order."""
        return tuple(view.name for view in self.views)

    def view(self, name: str) -> RGBDView:
        """The view called ``name``; ``KeyError`` if there is none."""
        for view in self.views:
            if view.name == name:
                return view
        raise KeyError(name)

    @property
    def label(self) -> str:
        """How messages name this scene: its directory, or ``"scene"`` when built in memory."""
        return str(self.path) if self.path is not None else "scene"
