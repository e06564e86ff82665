"""Scenes: calibrated RGBD views, their file format, back-projection, fusion and cleaning."""

from sparsedff.scene.clean import (
    CloudConfig,
    PlaneFit,
    estimate_normals,
    fit_table_plane,
    prepare_cloud,
    remove_outliers,
    remove_table_plane,
    voxel_downsample,
)
from sparsedff.scene.geometry import (
    PointCloud,
    ViewPoints,
    backproject,
    camera_centers,
    fuse,
    project,
)
from sparsedff.scene.io import SCENE_FORMAT, quantize_depth, read_scene, write_scene
from sparsedff.scene.reference import import_reference
from sparsedff.scene.types import RGBDView, Scene, Workspace

__all__ = [
    "SCENE_FORMAT",
    "CloudConfig",
    "PlaneFit",
    "PointCloud",
    "RGBDView",
    "Scene",
    "ViewPoints",
    "Workspace",
    "backproject",
    "camera_centers",
    "estimate_normals",
    "fit_table_plane",
    "fuse",
    "import_reference",
    "prepare_cloud",
    "project",
    "quantize_depth",
    "read_scene",
    "remove_outliers",
    "remove_table_plane",
    "voxel_downsample",
    "write_scene",
]
