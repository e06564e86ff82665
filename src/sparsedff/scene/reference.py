"""Importer for the capture layout of the paper's reference code.

Input layout::

    SRC/<serial>/colors.npy       (H, W, 3) uint8, BGR
    SRC/<serial>/depth.npy        (H, W) uint16, millimetres, registered to the colour image
    SRC/<serial>/intrinsic.npy    (3, 3) colour intrinsics K
    SRC/<serial>/distortion.npy   OpenCV coefficients (8: k1, k2, p1, p2, k3, k4, k5, k6)
    CALIBRATION.json              multical output; uses "camera_poses"
    TABLE.yaml                    pose: {position: {x, y, z}, orientation: {x, y, z, w}}

A camera folder is a sub-directory of SRC holding at least one of the four files (a missing one
is then an error); other entries are ignored.

Poses. ``camera_poses`` has one *base* entry (a key without ``_to_``, normally ``cam0``) and one
``<name>_to_<base>`` entry per other camera, each ``{"R": 3×3, "T": [x, y, z]}`` in metres,
mapping base-camera coordinates to that camera's: ``world_to_camK = [R|T] · world_to_base``.
The base entry must be the identity (within 1e-6; multical writes it so): the table pose YAML
*is* ``world_to_base``, and a non-identity base entry would make that ambiguous, so it is
refused rather than guessed. The table pose (the table frame, z up, is the world) has a
position in metres and a unit quaternion ``(x, y, z, w)``, normalised on reading (norms off 1
by more than 1e-3 are refused). The result is ``cam_to_world = (world_to_camK)⁻¹``.

Camera names ↔ serial folders, in order of precedence:

1. an explicit ``"serials": {"cam0": "000123", ...}`` object in the calibration JSON;
2. otherwise, if the calibration's camera names are exactly the folder names, the identity;
3. otherwise the folders, sorted by name, are paired with the camera names sorted by name
   (``cam0, cam1, …, cam10``: digit runs compare as numbers); the counts must agree.

In every case each camera folder must be paired with exactly one calibrated camera. Views are
named after the calibration's camera names and ordered by them (same sort).

Images are undistorted with OpenCV using the folder's K as the new camera matrix: colour with
``cv2.undistort`` (bilinear), depth with ``cv2.initUndistortRectifyMap`` + ``cv2.remap`` with
nearest-neighbour sampling (depth values are never interpolated); pixels that map outside the
image get depth 0. All-zero coefficients skip undistortion (images are copied exactly). The
intrinsics of ``calibration["cameras"]`` are not used: the folders' factory K and distortion
are, because the depth is registered with them.
"""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from sparsedff.errors import InputError
from sparsedff.outputs import claim_directory
from sparsedff.scene.checks import check_intrinsics, check_rotation
from sparsedff.scene.io import SCENE_OUTPUT, write_scene
from sparsedff.validation import file_error
from sparsedff.scene.types import FloatArray, RGBDView, Scene, Workspace
from sparsedff.transforms import inverse_transform_np, quat_to_matrix_np

DEPTH_UNIT_M = 0.001
"""The reference layout's depth unit: millimetres."""

CAMERA_FILES = ("colors.npy", "depth.npy", "intrinsic.npy", "distortion.npy")

BASE_IDENTITY_TOLERANCE = 1e-6
"""Largest entry of ``|T_base − I|`` accepted for the base camera's calibration entry."""

_DISTORTION_SIZES = (4, 5, 8, 12, 14)


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="ignore")


class _PoseModel(_Strict):
    R: list[list[float]]
    T: list[float]


class _CalibrationModel(_Strict):
    camera_poses: dict[str, _PoseModel]
    cameras: dict[str, Any] | None = None
    serials: dict[str, str] | None = None


class _Vec3(_Strict):
    x: float
    y: float
    z: float


class _Quat(_Strict):
    x: float
    y: float
    z: float
    w: float


class _Pose(_Strict):
    position: _Vec3
    orientation: _Quat


class _TableModel(_Strict):
    pose: _Pose


def _natural_key(name: str) -> list[tuple[int, int | str]]:
    return [(0, int(p)) if p.isdigit() else (1, p) for p in re.split(r"(\d+)", name) if p]


def _load_npy(path: Path) -> npt.NDArray[Any]:
    """``np.load(path, allow_pickle=False)`` with every failure as an InputError."""
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        with open(path, "rb") as handle:
            magic = handle.read(6)
    except OSError as exc:
        raise InputError(path, f"cannot read file: {exc.strerror or exc}") from None
    if magic != b"\x93NUMPY":
        raise InputError(path, "not a .npy file (bad magic bytes)")
    try:
        array = np.load(path, allow_pickle=False)
    except ValueError as exc:
        if "pickle" in str(exc).lower():
            raise InputError(path, "contains pickled objects; refusing to load them") from None
        raise InputError(path, f"not a valid .npy file: {exc}") from None
    except (OSError, EOFError) as exc:
        raise InputError(path, f"cannot read .npy file: {exc}") from None
    if not isinstance(array, np.ndarray):
        raise InputError(path, "not a single .npy array (an .npz archive?)")
    return array


def _load_camera(folder: Path) -> tuple[
    npt.NDArray[np.uint8], npt.NDArray[np.uint16], FloatArray, FloatArray
]:
    """(BGR colour, depth mm, K, distortion) of one camera folder, validated."""
    color_path = folder / "colors.npy"
    color = _load_npy(color_path)
    if color.dtype != np.uint8 or color.ndim != 3 or color.shape[2] != 3:
        raise InputError(
            color_path, f"expected (H, W, 3) uint8 BGR, got {color.dtype} {color.shape}"
        )
    depth_path = folder / "depth.npy"
    depth = _load_npy(depth_path)
    if depth.dtype != np.uint16 or depth.ndim != 2:
        raise InputError(
            depth_path, f"expected (H, W) uint16 millimetres, got {depth.dtype} {depth.shape}"
        )
    if depth.shape != color.shape[:2]:
        raise InputError(
            depth_path,
            f"depth is {depth.shape[1]}×{depth.shape[0]} but colors.npy is "
            f"{color.shape[1]}×{color.shape[0]} (width×height); depth must be registered to "
            "the colour image",
        )
    if not np.any(depth):
        raise InputError(depth_path, "no valid depth (all zero)")
    k_path = folder / "intrinsic.npy"
    k_raw = _load_npy(k_path)
    if not np.issubdtype(k_raw.dtype, np.number):
        raise InputError(k_path, f"expected a numeric 3×3 array, got {k_raw.dtype}")
    K = check_intrinsics(k_raw, k_path, "K")
    d_path = folder / "distortion.npy"
    d_raw = _load_npy(d_path)
    if not np.issubdtype(d_raw.dtype, np.number) or d_raw.size not in _DISTORTION_SIZES:
        raise InputError(
            d_path,
            f"expected 8 OpenCV distortion coefficients (k1, k2, p1, p2, k3, k4, k5, k6), got "
            f"{d_raw.dtype} {d_raw.shape}",
        )
    if d_raw.ndim > 1 and max(d_raw.shape) != d_raw.size:
        raise InputError(d_path, f"expected a vector of coefficients, got shape {d_raw.shape}")
    dist = d_raw.astype(np.float64).reshape(-1)
    if not np.all(np.isfinite(dist)):
        raise InputError(d_path, "contains NaN or infinity")
    return color, depth, K, dist


def undistort_images(
    color: npt.NDArray[np.uint8],
    depth: npt.NDArray[np.uint16],
    K: FloatArray,
    dist: FloatArray,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint16]]:
    """Undistort a colour image (bilinear) and its registered depth (nearest), keeping K.

    Args:
        color: (H, W, 3) uint8 (any channel order).
        depth: (H, W) uint16.
        K: (3, 3) intrinsics, used as both the distorted and the new camera matrix.
        dist: OpenCV distortion coefficients.

    Returns:
        The undistorted images, same shapes and dtypes; depth outside the source image is 0.
    """
    if not np.any(dist):
        return color.copy(), depth.copy()
    h, w = depth.shape
    undistorted = cv2.undistort(color, K, dist, None, K)
    map_x, map_y = cv2.initUndistortRectifyMap(K, dist, None, K, (w, h), cv2.CV_32FC1)
    depth_out = cv2.remap(
        depth, map_x, map_y, interpolation=cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_CONSTANT, borderValue=0,
    )
    return undistorted, depth_out


def _quaternion_matrix(q: _Quat, source: Path) -> FloatArray:
    """Unit quaternion (x, y, z, w) → (3, 3) rotation."""
    values = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    if not np.all(np.isfinite(values)):
        raise InputError(source, "pose.orientation: contains NaN or infinity")
    norm = float(np.linalg.norm(values))
    if abs(norm - 1.0) > 1e-3:
        raise InputError(
            source, f"pose.orientation: not a unit quaternion (norm {norm:.6g}, expected 1)"
        )
    x, y, z, w = values / norm
    return quat_to_matrix_np(np.array([w, x, y, z]), normalize=False)


def _read_table_pose(path: Path) -> FloatArray:
    """(4, 4) world (table) → base camera, from the table-pose YAML."""
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise InputError(path, f"malformed YAML: {str(exc).splitlines()[0]}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read file: {exc}") from None
    if not isinstance(raw, dict):
        raise InputError(path, "expected a mapping with a 'pose' key")
    try:
        model = _TableModel.model_validate(raw)
    except ValidationError as exc:
        raise file_error(path, exc) from None
    p = model.pose.position
    t = np.array([p.x, p.y, p.z], dtype=np.float64)
    if not np.all(np.isfinite(t)):
        raise InputError(path, "pose.position: contains NaN or infinity")
    T = np.eye(4)
    T[:3, :3] = _quaternion_matrix(model.pose.orientation, path)
    T[:3, 3] = t
    return T


def _read_calibration(path: Path) -> tuple[str, dict[str, FloatArray], dict[str, str] | None]:
    """(base name, {camera name: (4, 4) base → camera}, explicit serial map or None)."""
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise InputError(
            path, f"malformed JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read file: {exc}") from None
    if not isinstance(raw, dict):
        raise InputError(path, "expected a JSON object at the top level")
    try:
        model = _CalibrationModel.model_validate(raw)
    except ValidationError as exc:
        raise file_error(path, exc) from None
    bases = [key for key in model.camera_poses if "_to_" not in key]
    if len(bases) != 1:
        raise InputError(
            path,
            f"camera_poses: expected exactly one base camera entry (a key without '_to_'), "
            f"found {len(bases)}: {sorted(bases)}",
        )
    base = bases[0]
    poses: dict[str, FloatArray] = {}
    for key, pose in model.camera_poses.items():
        name = key
        if key != base:
            name, _, target = key.partition("_to_")
            if target != base or not name:
                raise InputError(
                    path,
                    f"camera_poses.{key}: expected '<camera>_to_{base}' (poses relative to the "
                    "base camera)",
                )
            if name in poses or name == base:
                raise InputError(path, f"camera_poses.{key}: camera {name!r} has two poses")
        field = f"camera_poses.{key}"
        R = check_rotation(pose.R, path, f"{field}.R")
        t = np.asarray(pose.T, dtype=np.float64)
        if t.shape != (3,):
            raise InputError(path, f"{field}.T: must have 3 values, got {t.size}")
        if not np.all(np.isfinite(t)):
            raise InputError(path, f"{field}.T: contains NaN or infinity")
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = t
        if key == base and not np.allclose(T, np.eye(4), rtol=0.0, atol=BASE_IDENTITY_TOLERANCE):
            raise InputError(
                path,
                f"{field}: the base camera's entry must be the identity (the table pose is "
                "world_to_base)",
            )
        poses[name] = T
    if model.cameras is not None:
        missing = sorted(set(model.cameras) - set(poses), key=_natural_key)
        if missing:
            raise InputError(path, f"cameras: {missing[0]!r} has no entry in camera_poses")
    return base, poses, model.serials


def _pair_cameras(
    names: list[str], folders: list[str], serials: dict[str, str] | None, calibration: Path,
    src_dir: Path,
) -> dict[str, str]:
    """{camera name: serial folder} by the precedence documented in the module docstring."""
    if serials is not None:
        unknown = sorted(set(serials) - set(names), key=_natural_key)
        if unknown:
            raise InputError(calibration, f"serials: {unknown[0]!r} is not a calibrated camera")
        unmapped = [n for n in names if n not in serials]
        if unmapped:
            raise InputError(calibration, f"serials: camera {unmapped[0]!r} has no serial")
        pairing = dict(serials)
        values = list(pairing.values())
        duplicates = sorted({v for v in values if values.count(v) > 1})
        if duplicates:
            raise InputError(calibration, f"serials: folder {duplicates[0]!r} is used twice")
        missing = [v for v in values if v not in folders]
        if missing:
            raise InputError(
                src_dir / missing[0], "camera folder named in the calibration's serials not found"
            )
        extra = sorted(set(folders) - set(values))
        if extra:
            raise InputError(
                src_dir / extra[0], "camera folder has no entry in calibration serials"
            )
        return pairing
    if set(names) == set(folders):
        return {n: n for n in names}
    if len(names) != len(folders):
        raise InputError(
            calibration,
            f"calibration has {len(names)} cameras but {src_dir} has {len(folders)} camera "
            "folders (add a 'serials' mapping to the calibration JSON)",
        )
    return dict(zip(sorted(names, key=_natural_key), sorted(folders, key=_natural_key)))


def import_reference(
    src_dir: Path | str,
    calibration: Path | str,
    table_pose: Path | str,
    out: Path | str,
    *,
    workspace: Workspace | None = None,
) -> Scene:
    """Convert a reference-layout capture into a scene directory (DESIGN §3.2).

    Args:
        src_dir: directory of per-camera serial folders.
        calibration: multical calibration JSON.
        table_pose: YAML with the table pose in the base camera (``world_to_cam0``).
        out: scene directory to write (atomically, via :func:`write_scene`).
        workspace: optional workspace box to store in the scene (world = table frame).

    Returns:
        The written scene (``path`` = ``out``): undistorted RGB colour, depth in metres
        (``depth_unit_m`` = 0.001), the folders' K, and ``cam_to_world`` per camera.

    Raises:
        InputError: naming the offending input file or folder (or the output, if it cannot be
            written). Nothing is written when it is raised.
    """
    src_dir, calibration, table_pose, out = (
        Path(src_dir), Path(calibration), Path(table_pose), Path(out)
    )
    claim_directory(out, SCENE_OUTPUT)  # a foreign --out is refused before anything is read
    if not src_dir.is_dir():
        raise InputError(src_dir, "capture directory does not exist")
    folders = sorted(
        (p.name for p in src_dir.iterdir() if p.is_dir() and any(
            (p / name).exists() for name in CAMERA_FILES)),
        key=_natural_key,
    )
    if not folders:
        raise InputError(
            src_dir, f"no camera folders (sub-directories with {', '.join(CAMERA_FILES)})"
        )
    _, poses, serials = _read_calibration(calibration)
    world_to_base = _read_table_pose(table_pose)
    names = sorted(poses, key=_natural_key)
    pairing = _pair_cameras(names, folders, serials, calibration, src_dir)

    views = []
    for name in names:
        color_bgr, depth_mm, K, dist = _load_camera(src_dir / pairing[name])
        color_bgr, depth_mm = undistort_images(color_bgr, depth_mm, K, dist)
        world_to_cam = poses[name] @ world_to_base
        cam_to_world = inverse_transform_np(world_to_cam)
        views.append(
            RGBDView(
                name=name,
                color=np.ascontiguousarray(color_bgr[:, :, ::-1]),
                depth_m=depth_mm.astype(np.float64) * DEPTH_UNIT_M,
                K=K,
                cam_to_world=cam_to_world,
            )
        )
    scene = Scene(views=tuple(views), workspace=workspace, depth_unit_m=DEPTH_UNIT_M)
    write_scene(scene, out)
    return replace(scene, path=out)
