"""The paper's sensor layout: RGBD cameras at the table corners aimed at the workspace centre.

Frames: ``cam_to_world`` is OpenCV (x right, y down, z forward). MuJoCo cameras look along their
−z axis with +y up, so ``R_mujoco = R_opencv · diag(1, −1, −1)``. Intrinsics are square-pixel
pinhole with the principal point at the image centre; in OpenCV pixel coordinates (integer
coordinates at pixel centres) that is ``((W − 1)/2, (H − 1)/2)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

#: OpenCV camera axes expressed in MuJoCo camera axes (and back): flip y and z.
CV_FROM_MJ = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class CameraRig:
    """Where the sensors are.

    Defaults: four cameras on the diagonals of a 0.78 m square around the workspace centre
    (0.55 m from it horizontally, at the corners of the region the objects stand in), 0.45 m
    above the table, aimed at a point 6 cm above the table centre: about 0.68 m from the
    target, looking down at about 35°. 640×480 with a 45° vertical field of view (Azure Kinect NFOV
    depth is 65° × 75°; a narrower view keeps small objects at a useful pixel size).
    """

    count: int = 4
    horizontal_distance_m: float = 0.55
    height_m: float = 0.45
    target: tuple[float, float, float] = (0.0, 0.0, 0.06)
    fovy_deg: float = 45.0
    width: int = 640
    height: int = 480
    first_azimuth_deg: float = 45.0


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: ``K`` (3, 3) and ``cam_to_world`` (4, 4), OpenCV convention."""

    name: str
    K: np.ndarray
    cam_to_world: np.ndarray
    width: int
    height: int


def look_at(eye: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) OpenCV cam_to_world for a camera at ``eye`` looking at ``target`` (world frame),
    with image rows running down along ``−up``."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def intrinsics(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """(3, 3) K of a MuJoCo camera with vertical field of view ``fovy_deg``."""
    f = (height / 2.0) / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def rig_cameras(rig: CameraRig) -> list[Camera]:
    """The rig's cameras, ``cam0`` … in order of azimuth (counter-clockwise seen from above)."""
    target = np.asarray(rig.target, dtype=float)
    K = intrinsics(rig.fovy_deg, rig.width, rig.height)
    cams = []
    for i in range(rig.count):
        az = np.deg2rad(rig.first_azimuth_deg + 360.0 * i / rig.count)
        eye = np.array(
            [
                target[0] + rig.horizontal_distance_m * np.cos(az),
                target[1] + rig.horizontal_distance_m * np.sin(az),
                rig.height_m,
            ]
        )
        cams.append(Camera(f"cam{i}", K.copy(), look_at(eye, target), rig.width, rig.height))
    return cams


def add_cameras(spec: mujoco.MjSpec, cameras: list[Camera], fovy_deg: float) -> None:
    """Add fixed world cameras to a spec, named as the :class:`Camera` s."""
    for cam in cameras:
        R_mj = cam.cam_to_world[:3, :3] @ CV_FROM_MJ
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, R_mj.ravel())
        spec.worldbody.add_camera(name=cam.name, pos=list(cam.cam_to_world[:3, 3]), quat=list(quat), fovy=fovy_deg)
