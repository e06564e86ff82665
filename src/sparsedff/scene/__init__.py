"""Scenes: calibrated RGBD views, their file format, back-projection, fusion and cleaning."""

from sparsedff.scene.types import RGBDView, Scene, Workspace

__all__ = ["RGBDView", "Scene", "Workspace"]
