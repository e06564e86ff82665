"""Private Open3D helpers shared by :mod:`sparsedff.scene.clean` and :mod:`sparsedff.scene.align`.

Open3D is imported on first use (:func:`o3d_module`), so importing :mod:`sparsedff.scene` stays
fast.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from sparsedff.scene.types import FloatArray

if TYPE_CHECKING:
    import open3d


def o3d_module() -> ModuleType:
    """The ``open3d`` module, imported on first use."""
    return importlib.import_module("open3d")


def o3d_cloud(points: FloatArray) -> open3d.geometry.PointCloud:
    """An Open3D point cloud of (N, 3) points (float64, contiguous)."""
    o3d = o3d_module()
    return o3d.geometry.PointCloud(
        o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64))
    )
