"""Scene directory round trips and every validation error of read_scene / write_scene."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from PIL import Image

import sparsedff.scene.io as scene_io
from scene_synth import make_synth
from sparsedff.errors import InputError
from sparsedff.scene import SCENE_FORMAT, Scene, Workspace, read_scene, write_scene


def small_scene(rng: np.random.Generator, **kwargs: Any) -> Scene:
    return make_synth(rng, n_views=2, width=32, height=24, **kwargs).scene


def assert_same_scene(a: Scene, b: Scene) -> None:
    assert [v.name for v in a.views] == [v.name for v in b.views]
    assert a.depth_unit_m == b.depth_unit_m
    assert a.workspace == b.workspace
    for va, vb in zip(a.views, b.views):
        np.testing.assert_array_equal(va.color, vb.color)
        np.testing.assert_array_equal(va.depth_m, vb.depth_m)
        np.testing.assert_array_equal(va.K, vb.K)
        np.testing.assert_array_equal(va.cam_to_world, vb.cam_to_world)
        if va.mask is None:
            assert vb.mask is None
        else:
            np.testing.assert_array_equal(va.mask, vb.mask)


# --------------------------------------------------------------------------- round trips


def test_write_read_round_trip(rng, tmp_path):
    scene = small_scene(rng)
    out = tmp_path / "scene"
    write_scene(scene, out)
    back = read_scene(out)
    assert back.path == out
    assert back.workspace == scene.workspace
    assert back.depth_unit_m == scene.depth_unit_m
    for orig, got in zip(scene.views, back.views):
        assert got.name == orig.name
        assert got.color.dtype == np.uint8 and got.depth_m.dtype == np.float64
        np.testing.assert_array_equal(got.color, orig.color)
        np.testing.assert_array_equal(got.mask, orig.mask)
        np.testing.assert_array_equal(got.K, orig.K)
        np.testing.assert_array_equal(got.cam_to_world, orig.cam_to_world)
        assert np.all((got.depth_m > 0) == (orig.depth_m > 0))
        assert np.abs(got.depth_m - orig.depth_m).max() <= scene.depth_unit_m / 2 + 1e-12
    # A second round trip is bit-exact (depth is already quantised).
    write_scene(back, tmp_path / "again")
    assert_same_scene(back, read_scene(tmp_path / "again"))


def test_files_on_disk_match_the_contract(rng, tmp_path):
    scene = replace(small_scene(rng), depth_unit_m=0.0001)
    out = tmp_path / "scene"
    write_scene(scene, out)
    doc = json.loads((out / "scene.json").read_text())
    assert doc["format"] == SCENE_FORMAT == "sparsedff-scene/1"
    assert doc["depth_unit_m"] == 0.0001
    assert doc["views"][0]["color"] == "cam0/color.png"
    assert doc["views"][0]["depth"] == "cam0/depth.png"
    assert doc["views"][0]["mask"] == "cam0/mask.png"
    assert doc["workspace"] == {"min": list(scene.workspace.min), "max": list(scene.workspace.max)}
    view = scene.views[0]
    with Image.open(out / "cam0" / "color.png") as im:
        assert im.mode == "RGB"
        np.testing.assert_array_equal(np.asarray(im), view.color)
    with Image.open(out / "cam0" / "depth.png") as im:
        assert im.mode.startswith("I;16")
        stored = np.asarray(im).astype(np.int64)
    np.testing.assert_array_equal(stored, np.rint(view.depth_m / 0.0001).astype(np.int64))
    with Image.open(out / "cam0" / "mask.png") as im:
        assert im.mode == "L"
        np.testing.assert_array_equal(np.asarray(im) != 0, view.mask)


def test_depth_quantisation_and_overflow(tmp_path, rng):
    scene = small_scene(rng)
    view = scene.views[0]
    depth = view.depth_m.copy()
    depth[0, :4] = [70.0, 65.535, 0.0004, np.inf]
    depth[1, :2] = [0.0006, np.nan]
    scene = replace(scene, views=(replace(view, depth_m=depth),) + scene.views[1:])
    write_scene(scene, tmp_path / "s")
    got = read_scene(tmp_path / "s").views[0].depth_m
    assert got[0, :4].tolist() == [0.0, 65.535, 0.0, 0.0]
    assert got[1, :2].tolist() == [0.001, 0.0]


def test_depth_png_is_bit_exact_over_the_full_range(tmp_path, rng):
    scene = small_scene(rng)
    units = rng.integers(1, 65536, scene.views[0].depth_m.shape)
    units[0, 0], units[0, 1] = 1, 65535
    view = replace(scene.views[0], depth_m=units * 0.001)
    write_scene(replace(scene, views=(view,), workspace=None), tmp_path / "s")
    raw = cv2.imread(str(tmp_path / "s" / "cam0" / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    np.testing.assert_array_equal(raw, units)
    np.testing.assert_array_equal(read_scene(tmp_path / "s").views[0].depth_m, units * 0.001)


def test_optional_mask_and_workspace(tmp_path, rng):
    scene = small_scene(rng, masks=False, workspace=None)
    write_scene(scene, tmp_path / "s")
    doc = json.loads((tmp_path / "s" / "scene.json").read_text())
    assert "workspace" not in doc and "mask" not in doc["views"][0]
    back = read_scene(tmp_path / "s")
    assert back.workspace is None and all(v.mask is None for v in back.views)
    assert not (tmp_path / "s" / "cam0" / "mask.png").exists()


def test_reader_accepts_paths_with_dotdot_that_stay_inside(tmp_path, rng):
    write_scene(small_scene(rng), tmp_path / "s")
    doc = json.loads((tmp_path / "s" / "scene.json").read_text())
    doc["views"][0]["color"] = "cam1/../cam0/color.png"
    doc["unknown_future_key"] = {"ignored": True}
    (tmp_path / "s" / "scene.json").write_text(json.dumps(doc))
    assert read_scene(tmp_path / "s").views[0].name == "cam0"


def test_reader_accepts_a_null_mask(tmp_path, rng):
    write_scene(small_scene(rng), tmp_path / "s")
    setter("views.1.mask", None)(tmp_path / "s")
    back = read_scene(tmp_path / "s")
    assert back.views[0].mask is not None and back.views[1].mask is None


def test_reader_accepts_symlinks_inside_the_scene(tmp_path, rng):
    write_scene(small_scene(rng), tmp_path / "s")
    os.symlink("color.png", tmp_path / "s" / "cam0" / "link.png")
    doc = json.loads((tmp_path / "s" / "scene.json").read_text())
    doc["views"][0]["color"] = "cam0/link.png"
    (tmp_path / "s" / "scene.json").write_text(json.dumps(doc))
    os.symlink(tmp_path / "s", tmp_path / "alias")
    assert read_scene(tmp_path / "alias").views[0].color.shape == (24, 32, 3)


def test_write_replaces_an_existing_scene_atomically(tmp_path, rng):
    out = tmp_path / "s"
    first, second = small_scene(rng), small_scene(rng)
    write_scene(first, out)
    write_scene(second, out)
    assert_same_scene(read_scene(out), read_scene_after_write(second, tmp_path / "ref"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ref", "s"]


def test_write_never_replaces_a_scene_holding_a_users_file(tmp_path, rng):
    """A file sparsedff did not write, inside an earlier scene, makes the write refuse."""
    out = tmp_path / "s"
    write_scene(small_scene(rng), out)
    before = read_scene(out)
    (out / "cam0" / "notes.txt").write_text("mine")
    with pytest.raises(InputError) as info:
        write_scene(small_scene(rng), out)
    assert info.value.source == str(out)
    assert "is not a scene directory written by sparsedff" in info.value.problem
    assert (out / "cam0" / "notes.txt").read_text() == "mine"
    assert_same_scene(read_scene(out), before)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]


def test_write_never_replaces_a_hand_made_scene(tmp_path, rng):
    """A scene directory in the documented layout that sparsedff did not write (no manifest,
    a user's own capture) is theirs: refused, untouched."""
    out = tmp_path / "s"
    write_scene(small_scene(rng), out)
    (out / ".sparsedff-output.json").unlink()
    files = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(InputError, match="not a scene directory written by sparsedff"):
        write_scene(small_scene(rng), out)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == files


def read_scene_after_write(scene: Scene, path: Path) -> Scene:
    write_scene(scene, path)
    return read_scene(path)


def test_failed_write_keeps_the_old_scene_and_leaves_no_temporaries(tmp_path, rng, monkeypatch):
    out = tmp_path / "s"
    old = small_scene(rng)
    write_scene(old, out)
    before = read_scene(out)

    def failing(root: Path, files: dict[str, bytes]) -> None:
        (root / "partial").write_bytes(b"x")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(scene_io, "_write_files", failing)
    with pytest.raises(InputError) as info:
        write_scene(small_scene(rng), out)
    assert info.value.source == str(out)
    assert "no space left on device" in info.value.problem
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]
    assert_same_scene(read_scene(out), before)
    with pytest.raises(InputError):
        write_scene(old, tmp_path / "new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]


def test_extra_files_are_written_atomically(tmp_path, rng):
    out = tmp_path / "s"
    write_scene(small_scene(rng), out, extra_files={"gt.json": b"{}", "cam0/labels.png": b"x"})
    assert (out / "gt.json").read_bytes() == b"{}"
    assert (out / "cam0" / "labels.png").read_bytes() == b"x"
    read_scene(out)


def test_write_creates_parents_and_accepts_an_empty_directory(tmp_path, rng):
    write_scene(small_scene(rng), tmp_path / "a" / "b" / "s")
    (tmp_path / "empty").mkdir()
    write_scene(small_scene(rng), tmp_path / "empty")
    read_scene(tmp_path / "a" / "b" / "s")
    read_scene(tmp_path / "empty")


# --------------------------------------------------------------------------- read errors


def edit_json(fn: Callable[[dict[str, Any]], None]) -> Callable[[Path], None]:
    def mutate(root: Path) -> None:
        doc = json.loads((root / "scene.json").read_text())
        fn(doc)
        (root / "scene.json").write_text(json.dumps(doc))

    return mutate


def setter(path: str, value: Any) -> Callable[[Path], None]:
    """Set a dotted key (``views.0.K``) in scene.json; the value ``DELETE`` removes it."""

    def fn(doc: dict[str, Any]) -> None:
        *parents, last = path.split(".")
        node: Any = doc
        for key in parents:
            node = node[int(key)] if isinstance(node, list) else node[key]
        key: Any = int(last) if isinstance(node, list) else last
        if value is DELETE:
            del node[key]
        else:
            node[key] = value

    return edit_json(fn)


DELETE = object()


def write_png(rel: str, image: np.ndarray) -> Callable[[Path], None]:
    def mutate(root: Path) -> None:
        assert cv2.imwrite(str(root / rel), image)

    return mutate


def write_bytes(rel: str, data: bytes) -> Callable[[Path], None]:
    def mutate(root: Path) -> None:
        (root / rel).write_bytes(data)

    return mutate


def truncate(rel: str) -> Callable[[Path], None]:
    def mutate(root: Path) -> None:
        data = (root / rel).read_bytes()
        (root / rel).write_bytes(data[: len(data) // 2])

    return mutate


def remove(rel: str) -> Callable[[Path], None]:
    def mutate(root: Path) -> None:
        target = root / rel
        if target.is_dir():
            for child in target.iterdir():
                child.unlink()
            target.rmdir()
        else:
            target.unlink()

    return mutate


def symlink_outside(rel: str) -> Callable[[Path], None]:
    def mutate(root: Path) -> None:
        outside = root.parent / "outside.png"
        outside.write_bytes((root / rel).read_bytes())
        (root / rel).unlink()
        os.symlink(outside, root / rel)

    return mutate


def make_dir(rel: str) -> Callable[[Path], None]:
    def mutate(root: Path) -> None:
        (root / rel).unlink()
        (root / rel).mkdir()

    return mutate


def raw_json(text: str) -> Callable[[Path], None]:
    return write_bytes("scene.json", text.encode())


def reflected(doc: dict[str, Any]) -> None:
    T = np.array(doc["views"][0]["cam_to_world"])
    T[:3, 0] *= -1
    doc["views"][0]["cam_to_world"] = T.tolist()


def scaled(doc: dict[str, Any]) -> None:
    T = np.array(doc["views"][0]["cam_to_world"])
    T[:3, :3] *= 1.001
    doc["views"][0]["cam_to_world"] = T.tolist()


def duplicate_view(doc: dict[str, Any]) -> None:
    doc["views"][1]["name"] = doc["views"][0]["name"]


def nan_K(doc: dict[str, Any]) -> None:
    doc["views"][0]["K"][0][2] = float("nan")


def inf_pose(doc: dict[str, Any]) -> None:
    doc["views"][1]["cam_to_world"][0][3] = float("inf")


H, W = 24, 32


@dataclass(frozen=True)
class ReadCase:
    id: str
    mutate: Callable[[Path], None]
    source: str
    match: str


READ_CASES = [
    ReadCase("scene-json-missing", remove("scene.json"), "scene.json", "file not found"),
    ReadCase("scene-json-symlink-outside", symlink_outside("scene.json"), "scene.json",
             "is a symlink to a file outside the scene directory"),
    ReadCase("malformed-json", raw_json("{\"format\": "), "scene.json", "malformed JSON"),
    ReadCase("not-utf8", write_bytes("scene.json", b"\xff\xfe{}"), "scene.json", "not UTF-8"),
    ReadCase("top-level-list", raw_json("[]"), "scene.json", "JSON object at the top level"),
    ReadCase("format-missing", setter("format", DELETE), "scene.json", "missing 'format'"),
    ReadCase("format-unknown", setter("format", "sparsedff-scene/2"), "scene.json",
             "unsupported format 'sparsedff-scene/2'"),
    ReadCase("format-wrong-type", setter("format", 1), "scene.json", "unsupported format 1"),
    ReadCase("views-missing", setter("views", DELETE), "scene.json",
             "missing required key 'views'"),
    ReadCase("depth-unit-missing", setter("depth_unit_m", DELETE), "scene.json",
             "missing required key 'depth_unit_m'"),
    ReadCase("view-key-missing", setter("views.1.K", DELETE), "scene.json",
             "missing required key 'views[1].K'"),
    ReadCase("view-depth-missing", setter("views.0.depth", DELETE), "scene.json",
             "missing required key 'views[0].depth'"),
    ReadCase("views-not-list", setter("views", {"cam0": {}}), "scene.json",
             "views: must be a JSON array"),
    ReadCase("name-wrong-type", setter("views.0.name", 3), "scene.json",
             "views[0].name: must be a string"),
    ReadCase("K-entry-string", setter("views.0.K.0.0", "100"), "scene.json",
             "views[0].K[0][0]: must be a number"),
    ReadCase("depth-unit-string", setter("depth_unit_m", "0.001"), "scene.json",
             "depth_unit_m: must be a number"),
    ReadCase("mask-wrong-type", setter("views.0.mask", 5), "scene.json", "views[0].mask"),
    ReadCase("workspace-wrong-type", setter("workspace", [0, 1]), "scene.json",
             "workspace: must be a JSON object, got [0, 1]"),
    ReadCase("depth-unit-bool", setter("depth_unit_m", True), "scene.json",
             "depth_unit_m: must be a number, got true"),
    ReadCase("zero-views", setter("views", []), "scene.json", "no views"),
    ReadCase("duplicate-names", edit_json(duplicate_view), "scene.json",
             "views[1].name: duplicate view name 'cam0'"),
    ReadCase("empty-name", setter("views.0.name", ""), "scene.json", "empty view name"),
    ReadCase("K-not-3x3", setter("views.0.K", [[1, 0, 0], [0, 1, 0]]), "scene.json",
             "views[0].K: must be 3×3, got shape 2×3"),
    ReadCase("K-ragged", setter("views.0.K", [[1, 0, 0], [0, 1], [0, 0, 1]]), "scene.json",
             "views[0].K: must be a 3×3 matrix"),
    ReadCase("K-negative-fx", setter("views.0.K.0.0", -100.0), "scene.json",
             "focal lengths must be positive"),
    ReadCase("K-zero-fy", setter("views.1.K.1.1", 0.0), "scene.json",
             "views[1].K: focal lengths must be positive"),
    ReadCase("K-bad-last-row", setter("views.0.K.2", [0.0, 0.0, 2.0]), "scene.json",
             "views[0].K: last row must be [0, 0, 1]"),
    ReadCase("K-lower-entry", setter("views.0.K.1.0", 0.5), "scene.json", "K[1][0] must be 0"),
    ReadCase("K-nan", edit_json(nan_K), "scene.json", "views[0].K: contains NaN or infinity"),
    ReadCase("pose-not-4x4", setter("views.0.cam_to_world", np.eye(4)[:3].tolist()),
             "scene.json", "views[0].cam_to_world: must be 4×4, got shape 3×4"),
    ReadCase("pose-not-orthonormal", edit_json(scaled), "scene.json",
             "views[0].cam_to_world: not rigid: rotation part is not orthonormal"),
    ReadCase("pose-reflection", edit_json(reflected), "scene.json", "det(R) = -1"),
    ReadCase("pose-last-row", setter("views.0.cam_to_world.3", [0.0, 0.0, 1.0, 1.0]),
             "scene.json", "last row must be [0, 0, 0, 1]"),
    ReadCase("pose-inf", edit_json(inf_pose), "scene.json",
             "views[1].cam_to_world: contains NaN or infinity"),
    ReadCase("depth-unit-zero", setter("depth_unit_m", 0.0), "scene.json",
             "depth_unit_m: must be a positive finite number"),
    ReadCase("depth-unit-negative", setter("depth_unit_m", -0.001), "scene.json",
             "depth_unit_m: must be a positive finite number"),
    ReadCase("depth-unit-nan", setter("depth_unit_m", float("nan")), "scene.json",
             "depth_unit_m: must be a positive finite number"),
    ReadCase("workspace-min-gt-max", setter("workspace.min.2", 1.0), "scene.json",
             "workspace: min > max on axis z"),
    ReadCase("workspace-short", setter("workspace.max", [1.0, 1.0]), "scene.json",
             "workspace.max: must have 3 values"),
    ReadCase("workspace-nan", setter("workspace.min.0", float("nan")), "scene.json",
             "workspace.min: contains NaN or infinity"),
    ReadCase("workspace-key-missing", setter("workspace.max", DELETE), "scene.json",
             "missing required key 'workspace.max'"),
    ReadCase("path-dotdot-escape", setter("views.0.color", "../outside.png"), "scene.json",
             "views[0].color: path '../outside.png' resolves to"),
    ReadCase("path-deep-dotdot-escape", setter("views.1.depth", "cam1/../../other/depth.png"),
             "scene.json", "outside the scene directory"),
    ReadCase("path-absolute", setter("views.0.depth", "/etc/passwd"), "scene.json",
             "views[0].depth: absolute path '/etc/passwd' is not allowed"),
    ReadCase("path-empty", setter("views.0.color", ""), "scene.json", "views[0].color: empty"),
    ReadCase("path-backslash", setter("views.0.color", "cam0\\color.png"), "scene.json",
             "'/' separators"),
    ReadCase("path-symlink-outside", symlink_outside("cam0/color.png"), "scene.json",
             "views[0].color: path 'cam0/color.png' resolves to"),
    ReadCase("mask-path-escape", setter("views.0.mask", "../m.png"), "scene.json",
             "views[0].mask"),
    ReadCase("color-missing", remove("cam0/color.png"), "cam0/color.png",
             "file not found (referenced by views[0].color in scene.json)"),
    ReadCase("depth-missing", remove("cam1/depth.png"), "cam1/depth.png", "file not found"),
    ReadCase("mask-missing", remove("cam0/mask.png"), "cam0/mask.png", "file not found"),
    ReadCase("color-is-directory", make_dir("cam0/color.png"), "cam0/color.png",
             "not a regular file"),
    ReadCase("color-not-png", write_bytes("cam0/color.png", b"not an image at all" * 3),
             "cam0/color.png", "not a PNG file"),
    ReadCase("color-jpeg", write_bytes("cam0/color.png", cv2.imencode(
        ".jpg", np.zeros((H, W, 3), np.uint8))[1].tobytes()), "cam0/color.png", "not a PNG"),
    ReadCase("color-truncated", truncate("cam0/color.png"), "cam0/color.png", "cannot decode"),
    ReadCase("depth-truncated", truncate("cam0/depth.png"), "cam0/depth.png", "cannot decode"),
    ReadCase("color-16-bit", write_png("cam0/color.png", np.ones((H, W, 3), np.uint16)),
             "cam0/color.png",
             "colour image must be an 8-bit RGB PNG, got a 16-bit RGB PNG"),
    ReadCase("color-grayscale", write_png("cam0/color.png", np.ones((H, W), np.uint8)),
             "cam0/color.png", "got an 8-bit grayscale PNG"),
    ReadCase("color-rgba", write_png("cam0/color.png", np.ones((H, W, 4), np.uint8)),
             "cam0/color.png", "got an 8-bit RGBA PNG"),
    ReadCase("depth-8-bit", write_png("cam1/depth.png", np.ones((H, W), np.uint8)),
             "cam1/depth.png",
             "depth image must be a 16-bit grayscale PNG, got an 8-bit grayscale PNG"),
    ReadCase("depth-rgb", write_png("cam0/depth.png", np.ones((H, W, 3), np.uint16)),
             "cam0/depth.png", "got a 16-bit RGB PNG"),
    ReadCase("color-depth-size", write_png("cam0/depth.png", np.ones((H, W + 1), np.uint16)),
             "cam0/depth.png", "depth image is 33×24 but colour image color.png is 32×24"),
    ReadCase("mask-size", write_png("cam1/mask.png", np.ones((H - 1, W), np.uint8)),
             "cam1/mask.png", "mask is 32×23 but colour image color.png is 32×24"),
    ReadCase("mask-16-bit", write_png("cam0/mask.png", np.ones((H, W), np.uint16)),
             "cam0/mask.png", "mask must be an 8-bit grayscale PNG, got a 16-bit grayscale"),
    ReadCase("depth-all-zero", write_png("cam1/depth.png", np.zeros((H, W), np.uint16)),
             "cam1/depth.png", "depth image has no valid pixels (all zero)"),
]


@pytest.fixture
def scene_dir(tmp_path: Path, rng: np.random.Generator) -> Path:
    root = tmp_path / "s"
    write_scene(small_scene(rng), root)
    return root


@pytest.mark.parametrize("case", READ_CASES, ids=[c.id for c in READ_CASES])
def test_read_errors(scene_dir: Path, case: ReadCase) -> None:
    case.mutate(scene_dir)
    with pytest.raises(InputError) as info:
        read_scene(scene_dir)
    err = info.value
    assert err.source == str(scene_dir / case.source)
    assert case.match in err.problem
    assert "\n" not in str(err)
    assert not err.problem.endswith(".")


def test_read_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(InputError) as info:
        read_scene(tmp_path / "nope")
    assert info.value.source == str(tmp_path / "nope")
    assert info.value.problem == "scene directory does not exist"


def test_read_file_instead_of_directory(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    with pytest.raises(InputError) as info:
        read_scene(tmp_path / "f")
    assert info.value.source == str(tmp_path / "f")
    assert "not a directory" in info.value.problem


def test_read_checks_the_whole_json_before_images(scene_dir: Path) -> None:
    remove("cam0/color.png")(scene_dir)
    setter("views.1.K.0.0", -1.0)(scene_dir)
    with pytest.raises(InputError) as info:
        read_scene(scene_dir)
    assert info.value.source == str(scene_dir / "scene.json")


def test_pydantic_error_reports_a_count_of_the_others(scene_dir: Path) -> None:
    edit_json(lambda doc: doc.update(views=[{}]))(scene_dir)
    pattern = r"missing required key 'views\[0\]\.\w+' \(and 4 more problems\)"
    with pytest.raises(InputError, match=pattern):
        read_scene(scene_dir)


# --------------------------------------------------------------------------- write errors


def replace_view(i: int, **changes: Any) -> Callable[[Scene], Scene]:
    def fn(scene: Scene) -> Scene:
        views = list(scene.views)
        views[i] = replace(views[i], **changes)
        return replace(scene, views=tuple(views))

    return fn


def with_depth(i: int, fn: Callable[[np.ndarray], np.ndarray]) -> Callable[[Scene], Scene]:
    def edit(scene: Scene) -> Scene:
        return replace_view(i, depth_m=fn(scene.views[i].depth_m.copy()))(scene)

    return edit


def with_pose(i: int, fn: Callable[[np.ndarray], np.ndarray]) -> Callable[[Scene], Scene]:
    def edit(scene: Scene) -> Scene:
        return replace_view(i, cam_to_world=fn(scene.views[i].cam_to_world.copy()))(scene)

    return edit


def negative_pixel(depth: np.ndarray) -> np.ndarray:
    depth[3, 3] = -0.5
    return depth


def bad_rotation(T: np.ndarray) -> np.ndarray:
    T[0, 1] += 0.01
    return T


def nan_translation(T: np.ndarray) -> np.ndarray:
    T[1, 3] = np.nan
    return T


@dataclass(frozen=True)
class WriteCase:
    id: str
    edit: Callable[[Scene], Scene]
    source: str
    match: str


WRITE_CASES = [
    WriteCase("zero-views", lambda s: replace(s, views=()), "scene.json", "no views"),
    WriteCase("duplicate-names", replace_view(1, name="cam0"), "scene.json",
              "views[1].name: duplicate view name 'cam0'"),
    WriteCase("name-with-slash", replace_view(0, name="a/b"), "scene.json",
              "cannot be used as a directory name"),
    WriteCase("name-dotdot", replace_view(0, name=".."), "scene.json", "directory name"),
    WriteCase("name-empty", replace_view(0, name=""), "scene.json", "non-empty string"),
    WriteCase("name-scene-json", replace_view(0, name="scene.json"), "scene.json",
              "directory name"),
    WriteCase("K-not-3x3", replace_view(0, K=np.eye(4)), "scene.json", "views[0].K: must be 3×3"),
    WriteCase("K-negative-focal", replace_view(1, K=np.diag([-1.0, 1.0, 1.0])), "scene.json",
              "views[1].K: focal lengths must be positive"),
    WriteCase("K-bad-last-row", replace_view(0, K=np.array([[1, 0, 0], [0, 1, 0], [0, 1, 1.0]])),
              "scene.json", "last row must be [0, 0, 1]"),
    WriteCase("pose-not-rigid", with_pose(0, bad_rotation), "scene.json", "not rigid"),
    WriteCase("pose-reflection", replace_view(0, cam_to_world=np.diag([1.0, 1.0, -1.0, 1.0])),
              "scene.json", "det(R) = -1"),
    WriteCase("pose-nan", with_pose(1, nan_translation), "scene.json", "NaN or infinity"),
    WriteCase("pose-shape", replace_view(0, cam_to_world=np.eye(3)), "scene.json", "must be 4×4"),
    WriteCase("depth-unit-zero", lambda s: replace(s, depth_unit_m=0.0), "scene.json",
              "depth_unit_m: must be a positive finite number"),
    WriteCase("depth-unit-nan", lambda s: replace(s, depth_unit_m=float("nan")), "scene.json",
              "depth_unit_m"),
    WriteCase("workspace-min-gt-max",
              lambda s: replace(s, workspace=Workspace((0.0, 1.0, 0.0), (1.0, 0.0, 1.0))),
              "scene.json", "workspace: min > max on axis y"),
    WriteCase("workspace-inf",
              lambda s: replace(s, workspace=Workspace((0.0, 0.0, -np.inf), (1.0, 1.0, 1.0))),
              "scene.json", "workspace.min: contains NaN or infinity"),
    WriteCase("color-float", replace_view(0, color=np.zeros((H, W, 3))), "cam0/color.png",
              "(H, W, 3) uint8 RGB"),
    WriteCase("color-gray", replace_view(1, color=np.zeros((H, W), np.uint8)), "cam1/color.png",
              "(H, W, 3) uint8 RGB"),
    WriteCase("depth-size", with_depth(0, lambda d: d[:, 1:]), "cam0/depth.png",
              "depth image is 31×24 but colour image cam0/color.png is 32×24"),
    WriteCase("depth-3d", with_depth(0, lambda d: d[..., None]), "cam0/depth.png",
              "(H, W) array of metres"),
    WriteCase("depth-negative", with_depth(1, negative_pixel), "cam1/depth.png",
              "1 negative values"),
    WriteCase("depth-all-zero", with_depth(0, np.zeros_like), "cam0/depth.png",
              "no valid pixels"),
    WriteCase("depth-all-overflow", with_depth(0, lambda d: np.full_like(d, 100.0)),
              "cam0/depth.png", "no valid pixels"),
    WriteCase("depth-all-nan", with_depth(0, lambda d: np.full_like(d, np.nan)),
              "cam0/depth.png", "no valid pixels"),
    WriteCase("mask-size", replace_view(1, mask=np.zeros((H, W - 2), bool)), "cam1/mask.png",
              "mask is 30×24"),
]


@pytest.mark.parametrize("case", WRITE_CASES, ids=[c.id for c in WRITE_CASES])
def test_write_errors(tmp_path: Path, rng: np.random.Generator, case: WriteCase) -> None:
    scene = case.edit(small_scene(rng))
    out = tmp_path / "parent" / "s"
    with pytest.raises(InputError) as info:
        write_scene(scene, out)
    assert info.value.source == str(out / case.source)
    assert case.match in info.value.problem
    assert not (tmp_path / "parent").exists()
    assert list(tmp_path.iterdir()) == []


def test_write_refuses_to_replace_a_file(tmp_path: Path, rng: np.random.Generator) -> None:
    (tmp_path / "s").write_text("keep me")
    with pytest.raises(InputError) as info:
        write_scene(small_scene(rng), tmp_path / "s")
    assert info.value.source == str(tmp_path / "s")
    assert "is not a scene directory written by sparsedff" in info.value.problem
    assert (tmp_path / "s").read_text() == "keep me"
    assert [p.name for p in tmp_path.iterdir()] == ["s"]


def test_write_refuses_to_replace_a_non_scene_directory(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / "precious.txt").write_text("keep me")
    with pytest.raises(InputError) as info:
        write_scene(small_scene(rng), tmp_path / "home")
    assert info.value.source == str(tmp_path / "home")
    assert "is not a scene directory written by sparsedff" in info.value.problem
    assert (tmp_path / "home" / "precious.txt").read_text() == "keep me"
    assert [p.name for p in tmp_path.iterdir()] == ["home"]


@pytest.mark.parametrize(
    ("name", "match"),
    [("../escape.json", "relative"), ("/abs.json", "relative"), ("scene.json", "overwrite"),
     ("cam0/depth.png", "overwrite"), ("cam0", "overwrite")],
)
def test_write_refuses_bad_extra_files(
    tmp_path: Path, rng: np.random.Generator, name: str, match: str
) -> None:
    out = tmp_path / "s"
    with pytest.raises(InputError) as info:
        write_scene(small_scene(rng), out, extra_files={name: b"x"})
    assert info.value.source == str(out / name)
    assert match in info.value.problem
    assert list(tmp_path.iterdir()) == []
