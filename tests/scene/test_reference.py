"""Importer for the reference capture layout: round trips from synthetic scenes, undistortion,
and every input error."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from scene_synth import make_synth, random_K, random_rigid
from sparsedff.errors import InputError
from sparsedff.scene import Scene, import_reference, read_scene
from sparsedff.scene.reference import undistort_images


def rigid_inverse(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def pose_entry(T: np.ndarray) -> dict[str, Any]:
    return {"R": T[:3, :3].tolist(), "T": T[:3, 3].tolist()}


@dataclass(frozen=True)
class Capture:
    src: Path
    calibration: Path
    table: Path
    folder_of: dict[str, str]
    """Serial folder of each original view name."""
    camera_of: dict[str, str]
    """Calibration camera name of each original view name."""


def write_capture(
    scene: Scene,
    root: Path,
    rng: np.random.Generator,
    *,
    mode: str = "sorted",
    base_pose: np.ndarray | None = None,
) -> Capture:
    """Write ``scene`` in the reference layout.

    ``mode``: ``sorted`` (cam names paired with sorted serial folders), ``explicit`` (shuffled
    pairing given in ``serials``) or ``identity`` (calibration cameras named by serial).
    ``base_pose`` replaces the identity base entry (the table pose is left as the true
    world → cam0).
    """
    n = len(scene.views)
    serials = [f"{s:012d}" for s in rng.choice(10**9, size=n, replace=False)]
    names = [v.name for v in scene.views]
    if mode == "sorted":
        folder_of = dict(zip(names, sorted(serials)))
        camera_of = {name: name for name in names}
    elif mode == "explicit":
        folder_of = dict(zip(names, rng.permutation(serials).tolist()))
        camera_of = {name: name for name in names}
    else:
        folder_of = dict(zip(names, serials))
        camera_of = dict(folder_of)
    src = root / "capture"
    for view in scene.views:
        folder = src / folder_of[view.name]
        folder.mkdir(parents=True)
        np.save(folder / "colors.npy", np.ascontiguousarray(view.color[:, :, ::-1]))
        np.save(folder / "depth.npy", np.rint(view.depth_m * 1000).astype(np.uint16))
        np.save(folder / "intrinsic.npy", view.K)
        np.save(folder / "distortion.npy", np.zeros(8))
    (src / "notes").mkdir()
    c2w0 = scene.views[0].cam_to_world
    base = camera_of[names[0]]
    B = np.eye(4) if base_pose is None else base_pose
    poses = {base: pose_entry(B)}
    for view in scene.views[1:]:
        cam_k_from_cam0 = rigid_inverse(view.cam_to_world) @ c2w0
        poses[f"{camera_of[view.name]}_to_{base}"] = pose_entry(cam_k_from_cam0)
    calib: dict[str, Any] = {
        "cameras": {camera_of[v.name]: {"model": "standard", "K": v.K.tolist()}
                    for v in scene.views},
        "camera_poses": poses,
    }
    if mode == "explicit":
        calib["serials"] = {camera_of[name]: folder for name, folder in folder_of.items()}
    (root / "calibration.json").write_text(json.dumps(calib))
    world_to_base = rigid_inverse(c2w0)
    qx, qy, qz, qw = Rotation.from_matrix(world_to_base[:3, :3]).as_quat()
    x, y, z = world_to_base[:3, 3]
    table = {"pose": {"position": {"x": float(x), "y": float(y), "z": float(z)},
                      "orientation": {"x": float(qx), "y": float(qy), "z": float(qz),
                                      "w": float(qw)}}}
    (root / "table.yaml").write_text(yaml.safe_dump(table))
    return Capture(src, root / "calibration.json", root / "table.yaml", folder_of, camera_of)


def check_import(scene: Scene, imported: Scene, capture: Capture) -> None:
    assert len(imported.views) == len(scene.views)
    assert imported.depth_unit_m == 0.001
    for view in scene.views:
        got = imported.view(capture.camera_of[view.name])
        np.testing.assert_array_equal(got.K, view.K)
        np.testing.assert_allclose(got.cam_to_world, view.cam_to_world, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(got.color, view.color)
        np.testing.assert_array_equal(got.depth_m, np.rint(view.depth_m * 1000) * 0.001)


@pytest.mark.parametrize("mode", ["sorted", "explicit", "identity"])
def test_import_round_trip(tmp_path, rng, mode):
    scene = make_synth(rng, width=48, height=36).scene
    capture = write_capture(scene, tmp_path, rng, mode=mode)
    out = tmp_path / "scene"
    imported = import_reference(capture.src, capture.calibration, capture.table, out)
    assert imported.path == out
    check_import(scene, imported, capture)
    check_import(scene, read_scene(out), capture)
    assert [v.name for v in read_scene(out).views] == [v.name for v in imported.views]


def test_import_accepts_a_nearly_identity_base_entry(tmp_path, rng):
    scene = make_synth(rng, width=40, height=30).scene
    near = np.eye(4)
    near[:3, 3] = [1e-12, -1e-12, 0.0]
    capture = write_capture(scene, tmp_path, rng, base_pose=near)
    imported = import_reference(capture.src, capture.calibration, capture.table, tmp_path / "s")
    check_import(scene, imported, capture)


def test_import_refuses_a_non_identity_base_entry(tmp_path, rng):
    scene = make_synth(rng, n_views=2, width=32, height=24).scene
    capture = write_capture(scene, tmp_path, rng, base_pose=random_rigid(rng))
    with pytest.raises(InputError) as info:
        import_reference(capture.src, capture.calibration, capture.table, tmp_path / "s")
    assert info.value.source == str(capture.calibration)
    assert "camera_poses.cam0: the base camera's entry must be the identity" in info.value.problem
    assert not (tmp_path / "s").exists()


def test_import_stores_a_workspace(tmp_path, rng):
    scene = make_synth(rng, n_views=2, width=32, height=24).scene
    capture = write_capture(scene, tmp_path, rng)
    imported = import_reference(
        capture.src, capture.calibration, capture.table, tmp_path / "s",
        workspace=scene.workspace,
    )
    assert read_scene(tmp_path / "s").workspace == scene.workspace == imported.workspace


def test_view_order_sorts_camera_numbers_numerically(tmp_path, rng):
    scene = make_synth(rng, n_views=1, width=24, height=18).scene
    view = scene.views[0]
    views = tuple(
        type(view)(name=f"cam{i}", color=view.color, depth_m=view.depth_m, K=view.K,
                   cam_to_world=view.cam_to_world)
        for i in range(11)
    )
    capture = write_capture(Scene(views=views), tmp_path, rng)
    imported = import_reference(capture.src, capture.calibration, capture.table, tmp_path / "s")
    assert [v.name for v in imported.views] == [f"cam{i}" for i in range(11)]


def test_undistortion_moves_points_to_their_pinhole_positions(rng):
    h, w = 120, 160
    K = random_K(rng, w, h)
    dist = np.array([-0.25, 0.08, 0.001, -0.0015, -0.01, 0.02, -0.01, 0.005])
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    ideal = np.array([[20.0, 15.0], [140.0, 18.0], [25.0, 100.0], [135.0, 105.0], [80.0, 60.0]])
    rays = np.column_stack([(ideal[:, 0] - cx) / fx, (ideal[:, 1] - cy) / fy, np.ones(5)])
    distorted, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, dist)
    distorted = distorted.reshape(-1, 2)
    assert np.linalg.norm(distorted - ideal, axis=1).max() > 3.0
    depth = np.zeros((h, w), np.uint16)
    color = np.zeros((h, w, 3), np.uint8)
    values = [700 + 13 * i for i in range(5)]
    for (u, v), value in zip(np.rint(distorted).astype(int), values):
        depth[v - 2 : v + 3, u - 2 : u + 3] = value
        color[v - 2 : v + 3, u - 2 : u + 3] = 255
    color_u, depth_u = undistort_images(color, depth, K, dist)
    assert depth_u.dtype == np.uint16 and color_u.dtype == np.uint8
    assert set(np.unique(depth_u)) <= set(values) | {0}
    for target, value in zip(ideal, values):
        rows, cols = np.nonzero(depth_u == value)
        assert rows.size > 0
        centroid = np.array([cols.mean(), rows.mean()])
        assert np.linalg.norm(centroid - target) < 1.5
        near = np.linalg.norm(
            np.stack(np.nonzero(color_u[..., 0] > 128)[::-1], axis=1) - target, axis=1
        )
        assert near.min() < 1.5


def test_import_with_distortion_never_interpolates_depth(tmp_path, rng):
    scene = make_synth(rng, n_views=2, width=48, height=36).scene
    capture = write_capture(scene, tmp_path, rng)
    folder = capture.src / capture.folder_of["cam0"]
    np.save(folder / "distortion.npy", np.array([0.1, -0.05, 0, 0, 0.01, 0, 0, 0]))
    imported = import_reference(capture.src, capture.calibration, capture.table, tmp_path / "s")
    original = np.load(folder / "depth.npy")
    got = np.rint(imported.view("cam0").depth_m * 1000).astype(np.uint16)
    assert set(np.unique(got)) <= set(np.unique(original)) | {0}
    assert not np.array_equal(got, original)


# --------------------------------------------------------------------------- input errors


@dataclass(frozen=True)
class ErrorCase:
    id: str
    mutate: Callable[[Capture], None]
    source: Callable[[Capture], Path]
    match: str


def cam_file(name: str) -> Callable[[Capture], Path]:
    return lambda c: c.src / c.folder_of["cam1"] / name


def save_cam(name: str, array: Any, **kwargs: Any) -> Callable[[Capture], None]:
    def mutate(c: Capture) -> None:
        np.save(c.src / c.folder_of["cam1"] / name, array, **kwargs)

    return mutate


def edit_calibration(fn: Callable[[dict[str, Any]], None]) -> Callable[[Capture], None]:
    def mutate(c: Capture) -> None:
        doc = json.loads(c.calibration.read_text())
        fn(doc)
        c.calibration.write_text(json.dumps(doc))

    return mutate


def edit_table(fn: Callable[[dict[str, Any]], None]) -> Callable[[Capture], None]:
    def mutate(c: Capture) -> None:
        doc = yaml.safe_load(c.table.read_text())
        fn(doc)
        c.table.write_text(yaml.safe_dump(doc))

    return mutate


def set_pose(key: str, field: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def fn(doc: dict[str, Any]) -> None:
        doc["camera_poses"][key][field] = value

    return fn


def rename_pose(old: str, new: str) -> Callable[[dict[str, Any]], None]:
    def fn(doc: dict[str, Any]) -> None:
        doc["camera_poses"][new] = doc["camera_poses"].pop(old)

    return fn


def drop_pose(key: str) -> Callable[[dict[str, Any]], None]:
    def fn(doc: dict[str, Any]) -> None:
        del doc["camera_poses"][key]
        del doc["cameras"][key.split("_to_")[0]]

    return fn


def unlink(path: Callable[[Capture], Path]) -> Callable[[Capture], None]:
    return lambda c: path(c).unlink()


def write_text(path: Callable[[Capture], Path], text: str) -> Callable[[Capture], None]:
    return lambda c: path(c).write_text(text)


def remove_capture(c: Capture) -> None:
    for folder in sorted(c.src.iterdir()):
        for f in folder.iterdir():
            f.unlink()
        folder.rmdir()


def explicit_serials(mapping: Callable[[Capture], dict[str, str]]) -> Callable[[Capture], None]:
    def mutate(c: Capture) -> None:
        doc = json.loads(c.calibration.read_text())
        doc["serials"] = mapping(c)
        c.calibration.write_text(json.dumps(doc))

    return mutate


def add_folder(name: str) -> Callable[[Capture], None]:
    def mutate(c: Capture) -> None:
        (c.src / name).mkdir()
        np.save(c.src / name / "colors.npy", np.zeros((H, W, 3), np.uint8))

    return mutate


def set_orientation(**values: float) -> Callable[[dict[str, Any]], None]:
    def fn(doc: dict[str, Any]) -> None:
        doc["pose"]["orientation"].update(values)

    return fn


def delete_w(doc: dict[str, Any]) -> None:
    del doc["pose"]["orientation"]["w"]


def nan_position(doc: dict[str, Any]) -> None:
    doc["pose"]["position"]["x"] = float("nan")


SRC = lambda c: c.src  # noqa: E731
CALIB = lambda c: c.calibration  # noqa: E731
TABLE = lambda c: c.table  # noqa: E731
H, W = 24, 32

ERROR_CASES = [
    ErrorCase("no-camera-folders", remove_capture, SRC, "no camera folders"),
    ErrorCase("calibration-missing", unlink(CALIB), CALIB, "file not found"),
    ErrorCase("calibration-malformed", write_text(CALIB, "{"), CALIB, "malformed JSON"),
    ErrorCase("calibration-list", write_text(CALIB, "[]"), CALIB, "JSON object"),
    ErrorCase("camera-poses-missing", edit_calibration(lambda d: d.pop("camera_poses")), CALIB,
              "missing required key 'camera_poses'"),
    ErrorCase("pose-T-missing", edit_calibration(lambda d: d["camera_poses"]["cam1_to_cam0"].pop(
        "T")), CALIB, "missing required key 'camera_poses.cam1_to_cam0.T'"),
    ErrorCase("two-bases", edit_calibration(rename_pose("cam1_to_cam0", "cam1")), CALIB,
              "exactly one base camera"),
    ErrorCase("chained-pose", edit_calibration(rename_pose("cam2_to_cam0", "cam2_to_cam1")),
              CALIB, "camera_poses.cam2_to_cam1: expected '<camera>_to_cam0'"),
    ErrorCase("R-not-rotation", edit_calibration(set_pose("cam1_to_cam0", "R", np.diag(
        [1.0, 1.0, -1.0]).tolist())), CALIB, "camera_poses.cam1_to_cam0.R: not rigid"),
    ErrorCase("R-shape", edit_calibration(set_pose("cam1_to_cam0", "R", [[1.0, 0.0]])), CALIB,
              "camera_poses.cam1_to_cam0.R: must be 3×3"),
    ErrorCase("T-length", edit_calibration(set_pose("cam2_to_cam0", "T", [0.0, 1.0])), CALIB,
              "camera_poses.cam2_to_cam0.T: must have 3 values"),
    ErrorCase("T-nan", edit_calibration(set_pose("cam2_to_cam0", "T", [0.0, float("nan"), 1.0])),
              CALIB, "camera_poses.cam2_to_cam0.T: contains NaN"),
    ErrorCase("camera-without-pose", edit_calibration(
        lambda d: d["camera_poses"].pop("cam3_to_cam0")), CALIB,
        "cameras: 'cam3' has no entry in camera_poses"),
    ErrorCase("count-mismatch", edit_calibration(drop_pose("cam3_to_cam0")), CALIB,
              "calibration has 3 cameras but"),
    ErrorCase("serials-unknown-camera", explicit_serials(
        lambda c: {**{k: c.folder_of[k] for k in c.folder_of}, "cam9": "x"}), CALIB,
        "serials: 'cam9' is not a calibrated camera"),
    ErrorCase("serials-incomplete", explicit_serials(
        lambda c: {k: c.folder_of[k] for k in ("cam0", "cam1", "cam2")}), CALIB,
        "serials: camera 'cam3' has no serial"),
    ErrorCase("serials-duplicate", explicit_serials(
        lambda c: {k: c.folder_of["cam0"] for k in c.folder_of}), CALIB, "used twice"),
    ErrorCase("serials-missing-folder", explicit_serials(
        lambda c: {**c.folder_of, "cam1": "999"}), lambda c: c.src / "999", "not found"),
    ErrorCase("serials-extra-folder", lambda c: (explicit_serials(lambda c: c.folder_of)(c),
              add_folder("zzz")(c)), lambda c: c.src / "zzz", "has no entry in calibration"),
    ErrorCase("table-missing", unlink(TABLE), TABLE, "file not found"),
    ErrorCase("table-malformed", write_text(TABLE, "pose: [unclosed"), TABLE, "malformed YAML"),
    ErrorCase("table-not-mapping", write_text(TABLE, "- 1\n- 2\n"), TABLE, "'pose' key"),
    ErrorCase("table-w-missing", edit_table(delete_w), TABLE,
              "missing required key 'pose.orientation.w'"),
    ErrorCase("table-string", write_text(TABLE, "pose:\n  position: {x: a, y: 0, z: 0}\n"
              "  orientation: {x: 0, y: 0, z: 0, w: 1}\n"), TABLE,
              "pose.position.x: must be a number"),
    ErrorCase("table-quaternion-not-unit", edit_table(set_orientation(x=0.0, y=0.0, z=0.0,
              w=2.0)), TABLE, "not a unit quaternion"),
    ErrorCase("table-position-nan", edit_table(nan_position), TABLE,
              "pose.position: contains NaN"),
    ErrorCase("colors-missing", unlink(cam_file("colors.npy")), cam_file("colors.npy"),
              "file not found"),
    ErrorCase("colors-float", save_cam("colors.npy", np.zeros((H, W, 3))), cam_file("colors.npy"),
              "expected (H, W, 3) uint8 BGR"),
    ErrorCase("colors-gray", save_cam("colors.npy", np.zeros((H, W), np.uint8)),
              cam_file("colors.npy"), "expected (H, W, 3) uint8 BGR"),
    ErrorCase("colors-pickled", save_cam("colors.npy", np.array([{"a": 1}], dtype=object),
              allow_pickle=True), cam_file("colors.npy"), "pickled objects"),
    ErrorCase("colors-garbage", write_text(cam_file("colors.npy"), "garbage"),
              cam_file("colors.npy"), "not a .npy file"),
    ErrorCase("depth-missing", unlink(cam_file("depth.npy")), cam_file("depth.npy"),
              "file not found"),
    ErrorCase("depth-float", save_cam("depth.npy", np.ones((H, W), np.float32)),
              cam_file("depth.npy"), "expected (H, W) uint16 millimetres"),
    ErrorCase("depth-size", save_cam("depth.npy", np.ones((H, W + 2), np.uint16)),
              cam_file("depth.npy"), "depth is 34×24 but colors.npy is 32×24"),
    ErrorCase("depth-all-zero", save_cam("depth.npy", np.zeros((H, W), np.uint16)),
              cam_file("depth.npy"), "no valid depth"),
    ErrorCase("intrinsic-missing", unlink(cam_file("intrinsic.npy")), cam_file("intrinsic.npy"),
              "file not found"),
    ErrorCase("intrinsic-shape", save_cam("intrinsic.npy", np.eye(2)), cam_file("intrinsic.npy"),
              "K: must be 3×3"),
    ErrorCase("intrinsic-focal", save_cam("intrinsic.npy", np.diag([-1.0, 1.0, 1.0])),
              cam_file("intrinsic.npy"), "focal lengths must be positive"),
    ErrorCase("intrinsic-strings", save_cam("intrinsic.npy", np.array([["a"] * 3] * 3)),
              cam_file("intrinsic.npy"), "numeric"),
    ErrorCase("distortion-missing", unlink(cam_file("distortion.npy")),
              cam_file("distortion.npy"), "file not found"),
    ErrorCase("distortion-count", save_cam("distortion.npy", np.zeros(3)),
              cam_file("distortion.npy"), "expected 8 OpenCV distortion coefficients"),
    ErrorCase("distortion-matrix", save_cam("distortion.npy", np.zeros((2, 4))),
              cam_file("distortion.npy"), "expected a vector"),
    ErrorCase("distortion-nan", save_cam("distortion.npy", np.full(8, np.nan)),
              cam_file("distortion.npy"), "NaN"),
]


@pytest.mark.parametrize("case", ERROR_CASES, ids=[c.id for c in ERROR_CASES])
def test_import_errors(tmp_path: Path, rng: np.random.Generator, case: ErrorCase) -> None:
    scene = make_synth(rng, width=W, height=H).scene
    capture = write_capture(scene, tmp_path, rng)
    case.mutate(capture)
    before = sorted(p.name for p in tmp_path.iterdir())
    out = tmp_path / "out"
    with pytest.raises(InputError) as info:
        import_reference(capture.src, capture.calibration, capture.table, out)
    assert info.value.source == str(case.source(capture))
    assert case.match in info.value.problem
    assert "\n" not in str(info.value)
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_import_missing_capture_directory(tmp_path: Path) -> None:
    with pytest.raises(InputError) as info:
        import_reference(tmp_path / "none", tmp_path / "c.json", tmp_path / "t.yaml",
                         tmp_path / "out")
    assert info.value.source == str(tmp_path / "none")
    assert not (tmp_path / "out").exists()


def test_import_refuses_an_output_file(tmp_path: Path, rng: np.random.Generator) -> None:
    scene = make_synth(rng, n_views=2, width=W, height=H).scene
    capture = write_capture(scene, tmp_path, rng)
    (tmp_path / "out").write_text("x")
    with pytest.raises(InputError) as info:
        import_reference(capture.src, capture.calibration, capture.table, tmp_path / "out")
    assert info.value.source == str(tmp_path / "out")
    assert (tmp_path / "out").read_text() == "x"
