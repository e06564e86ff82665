"""A scene written in the paper's reference capture layout (for ``scene import-reference``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sparsedff.scene.types import Scene


def write_capture(scene: Scene, root: Path) -> tuple[Path, Path, Path]:
    """Write ``scene``'s views as ``root/capture/<serial>/*.npy`` with a multical calibration and
    a table pose; returns (capture directory, calibration JSON, table YAML)."""
    import yaml
    from scipy.spatial.transform import Rotation

    world_to = [np.linalg.inv(v.cam_to_world) for v in scene.views]
    poses = {"cam0": {"R": np.eye(3).tolist(), "T": [0.0, 0.0, 0.0]}}
    for i, view in enumerate(scene.views):
        folder = root / "capture" / f"00059{i}412"
        folder.mkdir(parents=True)
        np.save(folder / "colors.npy", np.ascontiguousarray(view.color[:, :, ::-1]))
        np.save(folder / "depth.npy", np.rint(view.depth_m * 1000).astype(np.uint16))
        np.save(folder / "intrinsic.npy", view.K)
        np.save(folder / "distortion.npy", np.zeros(8))
        if i:
            rel = world_to[i] @ np.linalg.inv(world_to[0])
            poses[f"cam{i}_to_cam0"] = {"R": rel[:3, :3].tolist(), "T": rel[:3, 3].tolist()}
    (root / "calib.json").write_text(json.dumps({"camera_poses": poses}))
    x, y, z, w = Rotation.from_matrix(world_to[0][:3, :3]).as_quat()
    t = world_to[0][:3, 3]
    table = {"pose": {"position": dict(zip("xyz", map(float, t), strict=True)),
                      "orientation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}}}
    (root / "table.yaml").write_text(yaml.safe_dump(table))
    return root / "capture", root / "calib.json", root / "table.yaml"
