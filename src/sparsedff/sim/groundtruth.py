"""Reading a simulated scene's ground truth (``gt.json`` and ``gt/``), for evaluation only.

No method code may import this module: the method reads only what a real robot would have.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import trimesh
from PIL import Image
from scipy.spatial import cKDTree

from sparsedff.errors import InputError
from sparsedff.sim.assets import ObjectAsset
from sparsedff.sim.tabletop import GT_FORMAT, SceneRequest, load_asset

GT_FILE = "gt.json"


@dataclass(frozen=True)
class GroundTruth:
    """A parsed ``gt.json`` with the asset that the scene was built from.

    Attributes:
        root: the scene directory.
        raw: the JSON content (DESIGN §3.4).
        asset: the object's asset, unscaled (``raw["object"]["scale"]`` applies, except for
            mesh files, whose loader already scaled them: see :attr:`asset_scale`).
        asset_scale: the factor between ``asset`` vertices and the simulated body frames.
    """

    root: Path
    raw: dict[str, Any]
    asset: ObjectAsset
    asset_scale: float

    @property
    def body_poses(self) -> dict[str, npt.NDArray[np.float64]]:
        """World-from-body (4, 4) of each object body after settling."""
        return {b["name"]: np.asarray(b["world_from_body"], dtype=np.float64) for b in self.raw["object"]["bodies"]}

    @property
    def world_from_object(self) -> npt.NDArray[np.float64]:
        """(4, 4) pose of the object frame (its root body) after settling."""
        return np.asarray(self.raw["object"]["world_from_object"], dtype=np.float64)

    def part_labels(self, view: str) -> npt.NDArray[np.uint8]:
        """(H, W) index into ``PART_VOCABULARY`` per pixel of one view (0 = background)."""
        return self._image(view, "part_labels")

    def body_labels(self, view: str) -> npt.NDArray[np.uint8]:
        """(H, W) ``1 + index`` of the object body seen at each pixel (0 = not the object)."""
        return self._image(view, "body_labels")

    def _image(self, view: str, key: str) -> npt.NDArray[np.uint8]:
        for entry in self.raw["views"]:
            if entry["name"] == view:
                path = self.root / entry[key]
                return np.asarray(Image.open(path), dtype=np.uint8)
        raise InputError(self.root / GT_FILE, f"no view {view!r}")


def load_ground_truth(scene_dir: Path) -> GroundTruth:
    """Parse ``scene_dir/gt.json`` and rebuild the object asset it names."""
    path = Path(scene_dir) / GT_FILE
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(path, "no ground truth (only simulated scenes have one)") from None
    except json.JSONDecodeError as exc:
        raise InputError(path, f"malformed JSON: {exc.msg} at line {exc.lineno}") from None
    if raw.get("format") != GT_FORMAT:
        raise InputError(path, f"unknown format {raw.get('format')!r}, expected {GT_FORMAT!r}")
    asset, scale = load_asset(SceneRequest.model_validate(raw["request"]))
    return GroundTruth(root=Path(scene_dir), raw=raw, asset=asset, asset_scale=scale)


def object_surface(gt: GroundTruth) -> trimesh.Trimesh:
    """The object's visual surface in world coordinates after settling, one mesh."""
    poses = gt.body_poses
    meshes = []
    for body in gt.asset.bodies:
        T = poses[body.name]
        for part in body.visuals:
            world = (gt.asset_scale * part.vertices) @ T[:3, :3].T + T[:3, 3]
            meshes.append(trimesh.Trimesh(world, part.faces, process=False))
    return trimesh.util.concatenate(meshes)


def distance_to_surface(mesh: trimesh.Trimesh, points: npt.NDArray[np.float64], spacing_m: float = 5e-4) -> npt.NDArray[np.float64]:
    """(N, 3) points → (N,) distance to the mesh surface, metres.

    The surface is sampled uniformly at about ``spacing_m`` and the nearest sample is taken,
    so the result overestimates the exact distance by at most about ``spacing_m / 2``.
    """
    count = int(np.clip(mesh.area / spacing_m**2, 1000, 2_000_000))
    samples, _ = trimesh.sample.sample_surface(mesh, count, seed=0)
    dist, _ = cKDTree(samples).query(points)
    return dist
