"""Export fused clouds for viewing in other tools."""

from __future__ import annotations

from pathlib import Path

import trimesh

from sparsedff.atomic import atomic_file
from sparsedff.errors import InputError
from sparsedff.scene.geometry import PointCloud


def write_cloud_ply(cloud: PointCloud, path: Path) -> None:
    """Write (N, 3) world points with their RGB colours as a binary PLY, atomically."""
    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise InputError(path, "point clouds are written as .ply")
    ply = trimesh.PointCloud(cloud.points, colors=cloud.colors).export(file_type="ply")
    with atomic_file(path) as tmp:
        tmp.write_bytes(ply)
