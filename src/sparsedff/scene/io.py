"""Read and write the scene directory format ``sparsedff-scene/1`` (DESIGN §3.2).

Layout::

    SCENE/
      scene.json          {"format": "sparsedff-scene/1", "depth_unit_m": ..., "views": [...],
                           "workspace": {"min": [x, y, z], "max": [x, y, z]}}
      cam0/color.png      8-bit RGB PNG
      cam0/depth.png      16-bit single-channel PNG; 0 = no reading; metres = value × depth_unit_m
      cam0/mask.png       optional 8-bit single-channel PNG; non-zero = object of interest

Every problem with a scene raises :class:`~sparsedff.errors.InputError` whose ``source`` is the
offending file: ``SCENE/scene.json`` for anything stated in the JSON (including a bad image path),
or the image file itself for a missing, unreadable or malformed image. ``docs/formats.md`` lists
every check and its message.

Writing is atomic: the whole scene is encoded in memory and validated with the same checks as
reading, written into a temporary sibling directory, and renamed into place; an existing scene
directory is replaced only once the new one is complete, and only if sparsedff wrote it and
nothing else is in it (:mod:`sparsedff.outputs`).
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Mapping
from pathlib import Path, PurePosixPath
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, ValidationError

from sparsedff.atomic import atomic_directory
from sparsedff.errors import InputError
from sparsedff.outputs import OutputKind, format_is
from sparsedff.scene.checks import _shape, check_intrinsics, check_rigid
from sparsedff.scene.types import RGBDView, Scene, Workspace
from sparsedff.validation import file_error

SCENE_FORMAT = "sparsedff-scene/1"
"""The value of ``format`` in scene.json that this module reads and writes."""

SCENE_FILE = "scene.json"

SCENE_OUTPUT = OutputKind("scene", "scene directory", SCENE_FILE, format_is(SCENE_FORMAT))
"""A scene directory as an output (``sim scene``, ``scene import-reference``): replaced only when
it was written by sparsedff (its manifest lists every file in it), never a user's own capture."""

MAX_DEPTH_UNITS = 65535

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_COLOUR_TYPES = {0: "grayscale", 2: "RGB", 3: "palette", 4: "grayscale+alpha", 6: "RGBA"}
_SAFE_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._-]*$")


# --------------------------------------------------------------------------- JSON schema


class _Strict(BaseModel):
    """Strict types (no string → number coercion); unknown keys are ignored (forward compat)."""

    model_config = ConfigDict(strict=True, extra="ignore")


class _ViewModel(_Strict):
    name: str
    color: str
    depth: str
    mask: str | None = None
    K: list[list[float]]
    cam_to_world: list[list[float]]


class _WorkspaceModel(_Strict):
    min: list[float]
    max: list[float]


class _SceneModel(_Strict):
    format: str
    depth_unit_m: float
    views: list[_ViewModel]
    workspace: _WorkspaceModel | None = None


# --------------------------------------------------------------------------- shared checks
# (the calibration's: sparsedff.scene.checks)


def _check_depth_unit(unit: Any, source: str | os.PathLike[str]) -> float:
    if isinstance(unit, bool) or not isinstance(unit, (int, float)):
        raise InputError(source, f"depth_unit_m: must be a number, got {unit!r}")
    if not math.isfinite(unit) or unit <= 0.0:
        raise InputError(source, f"depth_unit_m: must be a positive finite number, got {unit!r}")
    return float(unit)


def _check_workspace(lo: Any, hi: Any, source: str | os.PathLike[str]) -> Workspace:
    arrays = []
    for key, value in (("min", lo), ("max", hi)):
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (3,):
            raise InputError(source, f"workspace.{key}: must have 3 values, got {arr.size}")
        if not np.all(np.isfinite(arr)):
            raise InputError(source, f"workspace.{key}: contains NaN or infinity")
        arrays.append(arr)
    lo_a, hi_a = arrays
    for axis, name in enumerate("xyz"):
        if lo_a[axis] > hi_a[axis]:
            raise InputError(
                source,
                f"workspace: min > max on axis {name} ({lo_a[axis]:g} > {hi_a[axis]:g})",
            )
    return Workspace(
        min=(float(lo_a[0]), float(lo_a[1]), float(lo_a[2])),
        max=(float(hi_a[0]), float(hi_a[1]), float(hi_a[2])),
    )


# --------------------------------------------------------------------------- PNG helpers


def _png_header(data: bytes) -> tuple[int, int, int, int] | None:
    """(width, height, bit depth, colour type) from a PNG's IHDR, or ``None`` if not a PNG."""
    if len(data) < 33 or data[:8] != _PNG_SIGNATURE or data[12:16] != b"IHDR":
        return None
    width = int.from_bytes(data[16:20], "big")
    height = int.from_bytes(data[20:24], "big")
    return width, height, data[24], data[25]


def _describe(bit_depth: int, colour_type: int) -> str:
    """E.g. ``an 8-bit RGB`` or ``a 16-bit grayscale``."""
    article = "an" if str(bit_depth).startswith("8") or bit_depth in (11, 18) else "a"
    kind = _PNG_COLOUR_TYPES.get(colour_type, f"colour type {colour_type}")
    return f"{article} {bit_depth}-bit {kind}"


def _read_png(
    path: Path, *, kind: str, bit_depth: int, colour_type: int, referenced_by: str
) -> npt.NDArray[np.generic]:
    """Read a PNG of the required bit depth and colour type (IHDR checked before decoding).

    Returns (H, W) for grayscale and (H, W, 3) **RGB** for colour images.
    """
    if not path.exists():
        raise InputError(path, f"file not found (referenced by {referenced_by} in {SCENE_FILE})")
    if not path.is_file():
        raise InputError(path, "not a regular file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot read file: {exc.strerror or exc}") from None
    header = _png_header(data)
    if header is None:
        raise InputError(path, "not a PNG file")
    width, height, got_depth, got_type = header
    if (got_depth, got_type) != (bit_depth, colour_type):
        raise InputError(
            path,
            f"{kind} must be {_describe(bit_depth, colour_type)} PNG, got "
            f"{_describe(got_depth, got_type)} PNG",
        )
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    want_dtype = np.uint8 if bit_depth == 8 else np.uint16
    want_shape = (height, width) if colour_type == 0 else (height, width, 3)
    if image is None or image.dtype != want_dtype or image.shape != want_shape:
        raise InputError(path, "cannot decode PNG (corrupt or truncated)")
    if colour_type == 2:
        image = np.ascontiguousarray(image[:, :, ::-1])
    return image


def _encode_png(image: npt.NDArray[np.generic], source: Path) -> bytes:
    """Encode (H, W) uint8/uint16 or (H, W, 3) uint8 RGB as PNG bytes."""
    if image.ndim == 3:
        image = np.ascontiguousarray(image[:, :, ::-1])
    ok, buffer = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise InputError(source, "cannot encode PNG")
    return buffer.tobytes()


# --------------------------------------------------------------------------- reading


def _check_inside(root: Path, rel: str, scene_json: Path, field: str) -> None:
    """Refuse ``rel`` unless ``root / rel`` stays inside ``root`` after '..' and symlinks."""
    if rel == "":
        raise InputError(scene_json, f"{field}: empty path")
    if "\\" in rel or "\x00" in rel:
        raise InputError(scene_json, f"{field}: path {rel!r} must use '/' separators only")
    if PurePosixPath(rel).is_absolute() or re.match(r"^[A-Za-z]:", rel):
        raise InputError(
            scene_json,
            f"{field}: absolute path {rel!r} is not allowed (paths are relative to the scene "
            "directory)",
        )
    resolved = (root / rel).resolve()
    if not resolved.is_relative_to(root):
        raise InputError(
            scene_json,
            f"{field}: path {rel!r} resolves to {str(resolved)!r}, outside the scene directory",
        )


def read_scene(path: Path | str) -> Scene:
    """Read and validate a scene directory (DESIGN §3.2).

    Args:
        path: the scene directory.

    Returns:
        The scene, with views in file order, ``depth_m = value × depth_unit_m`` (float64,
        0 = no reading), colour as (H, W, 3) uint8 RGB, masks as (H, W) bool, and
        ``Scene.path`` set to ``path``.

    Raises:
        InputError: naming ``SCENE/scene.json`` or the offending image file.
    """
    path = Path(path)
    root, scene_json, model = _read_scene_json(path)
    unit = _check_depth_unit(model.depth_unit_m, scene_json)
    workspace = (
        _check_workspace(model.workspace.min, model.workspace.max, scene_json)
        if model.workspace is not None
        else None
    )
    # All of scene.json is checked before any image is opened.
    checked = _check_views(model, root, path, scene_json)
    views = [_read_view(*view, unit=unit) for view in checked]
    return Scene(views=tuple(views), workspace=workspace, depth_unit_m=unit, path=path)


def _read_scene_json(path: Path) -> tuple[Path, Path, _SceneModel]:
    """The scene directory's resolved root, its scene.json and the parsed document (its types
    checked, its values not yet)."""
    if not path.exists():
        raise InputError(path, "scene directory does not exist")
    if not path.is_dir():
        raise InputError(path, "not a directory (expected a scene directory)")
    root = path.resolve()
    scene_json = path / SCENE_FILE
    if not scene_json.is_file():
        raise InputError(scene_json, "file not found (not a scene directory)")
    if not (scene_json.resolve()).is_relative_to(root):
        raise InputError(scene_json, "is a symlink to a file outside the scene directory")
    try:
        text = scene_json.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError(scene_json, "not UTF-8 text") from None
    except OSError as exc:
        raise InputError(scene_json, f"cannot read file: {exc.strerror or exc}") from None
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(
            scene_json, f"malformed JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from None
    if not isinstance(raw, dict):
        raise InputError(scene_json, "expected a JSON object at the top level")
    if "format" not in raw:
        raise InputError(scene_json, f"missing 'format' (expected {SCENE_FORMAT!r})")
    if raw["format"] != SCENE_FORMAT:
        raise InputError(
            scene_json, f"unsupported format {raw['format']!r} (expected {SCENE_FORMAT!r})"
        )
    try:
        model = _SceneModel.model_validate(raw)
    except ValidationError as exc:
        raise file_error(scene_json, exc) from None
    return root, scene_json, model


def _check_views(model: _SceneModel, root: Path, path: Path, scene_json: Path) -> list[tuple[Any, ...]]:
    """scene.json's views checked (names, calibration, image paths inside the scene directory):
    ``(name, K, T, colour path, depth path, mask path or None, index)`` each."""
    if not model.views:
        raise InputError(scene_json, "views: no views (at least one is required)")
    seen: set[str] = set()
    for i, view in enumerate(model.views):
        if not view.name:
            raise InputError(scene_json, f"views[{i}].name: empty view name")
        if view.name in seen:
            raise InputError(scene_json, f"views[{i}].name: duplicate view name {view.name!r}")
        seen.add(view.name)

    checked = []
    for i, view in enumerate(model.views):
        K = check_intrinsics(view.K, scene_json, f"views[{i}].K")
        T = check_rigid(view.cam_to_world, scene_json, f"views[{i}].cam_to_world")
        _check_inside(root, view.color, scene_json, f"views[{i}].color")
        _check_inside(root, view.depth, scene_json, f"views[{i}].depth")
        if view.mask is not None:
            _check_inside(root, view.mask, scene_json, f"views[{i}].mask")
        mask_path = path / view.mask if view.mask is not None else None
        checked.append((view.name, K, T, path / view.color, path / view.depth, mask_path, i))
    return checked


def _read_view(
    name: str, K: Any, T: Any, color_path: Path, depth_path: Path, mask_path: Path | None, i: int,
    *, unit: float,
) -> RGBDView:
    """One view's images read and checked against each other; depth in metres."""
    color = _read_png(
        color_path, kind="colour image", bit_depth=8, colour_type=2,
        referenced_by=f"views[{i}].color",
    )
    depth = _read_png(
        depth_path, kind="depth image", bit_depth=16, colour_type=0,
        referenced_by=f"views[{i}].depth",
    )
    if depth.shape != color.shape[:2]:
        raise InputError(
            depth_path,
            f"depth image is {depth.shape[1]}×{depth.shape[0]} but colour image "
            f"{color_path.name} is {color.shape[1]}×{color.shape[0]} (width×height)",
        )
    if not np.any(depth):
        raise InputError(depth_path, "depth image has no valid pixels (all zero)")
    mask = None
    if mask_path is not None:
        mask_u8 = _read_png(
            mask_path, kind="mask", bit_depth=8, colour_type=0,
            referenced_by=f"views[{i}].mask",
        )
        if mask_u8.shape != color.shape[:2]:
            raise InputError(
                mask_path,
                f"mask is {mask_u8.shape[1]}×{mask_u8.shape[0]} but colour image "
                f"{color_path.name} is {color.shape[1]}×{color.shape[0]} (width×height)",
            )
        mask = mask_u8 != 0
    return RGBDView(
        name=name,
        color=color.astype(np.uint8, copy=False),
        depth_m=depth.astype(np.float64) * unit,
        K=K,
        cam_to_world=T,
        mask=mask,
    )


# --------------------------------------------------------------------------- writing


def quantize_depth(depth_m: npt.ArrayLike, depth_unit_m: float) -> npt.NDArray[np.uint16]:
    """(H, W) metric depth → (H, W) uint16 depth units as written to depth.png.

    Rounds to the nearest unit; non-finite values, values that round to more than 65535 units,
    and values that round to 0 become 0 (no reading). Negative values must be rejected before.
    """
    depth = np.asarray(depth_m, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        units = np.rint(depth / depth_unit_m)
        invalid = ~np.isfinite(units) | (units > MAX_DEPTH_UNITS) | (units < 0)
    units = np.where(invalid, 0.0, units)
    return units.astype(np.uint16)


def _check_view_name(name: Any, index: int, scene_json: Path) -> str:
    if not isinstance(name, str) or not name:
        raise InputError(scene_json, f"views[{index}].name: must be a non-empty string")
    if not _SAFE_NAME.match(name) or name == SCENE_FILE:
        raise InputError(
            scene_json,
            f"views[{index}].name: {name!r} cannot be used as a directory name (use letters, "
            "digits, '.', '_' and '-', not starting with '.' or '-')",
        )
    return name


def _encode_scene(scene: Scene, path: Path) -> dict[str, bytes]:
    """Validate ``scene`` and encode it as ``{relative path: file bytes}``; touches no files."""
    scene_json = path / SCENE_FILE
    unit = _check_depth_unit(scene.depth_unit_m, scene_json)
    if len(scene.views) == 0:
        raise InputError(scene_json, "views: no views (at least one is required)")
    workspace = None
    if scene.workspace is not None:
        ws = _check_workspace(scene.workspace.min, scene.workspace.max, scene_json)
        workspace = {"min": list(ws.min), "max": list(ws.max)}
    files: dict[str, bytes] = {}
    entries = []
    seen: set[str] = set()
    for i, view in enumerate(scene.views):
        name = _check_view_name(view.name, i, scene_json)
        if name in seen:
            raise InputError(scene_json, f"views[{i}].name: duplicate view name {name!r}")
        seen.add(name)
        K = check_intrinsics(view.K, scene_json, f"views[{i}].K")
        T = check_rigid(view.cam_to_world, scene_json, f"views[{i}].cam_to_world")
        color_rel = f"{name}/color.png"
        depth_rel = f"{name}/depth.png"
        mask_rel = f"{name}/mask.png"
        color = np.asarray(view.color)
        if color.dtype != np.uint8 or color.ndim != 3 or color.shape[2] != 3:
            raise InputError(
                path / color_rel,
                f"colour image must be (H, W, 3) uint8 RGB, got {color.dtype} array of shape "
                f"{_shape(color.shape)}",
            )
        h, w = color.shape[:2]
        if h == 0 or w == 0:
            raise InputError(path / color_rel, "colour image is empty")
        depth = np.asarray(view.depth_m)
        if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.number):
            raise InputError(
                path / depth_rel,
                f"depth must be an (H, W) array of metres, got {depth.dtype} array of shape "
                f"{_shape(depth.shape)}",
            )
        if depth.shape != (h, w):
            raise InputError(
                path / depth_rel,
                f"depth image is {depth.shape[1]}×{depth.shape[0]} but colour image "
                f"{color_rel} is {w}×{h} (width×height)",
            )
        with np.errstate(invalid="ignore"):
            negative = np.isfinite(depth) & (depth < 0)
        if np.any(negative):
            raise InputError(path / depth_rel, f"depth has {int(negative.sum())} negative values")
        units = quantize_depth(depth, unit)
        if not np.any(units):
            raise InputError(
                path / depth_rel,
                "depth image has no valid pixels (all zero after rounding to depth units)",
            )
        files[color_rel] = _encode_png(color, path / color_rel)
        files[depth_rel] = _encode_png(units, path / depth_rel)
        entry: dict[str, Any] = {"name": name, "color": color_rel, "depth": depth_rel}
        if view.mask is not None:
            mask = np.asarray(view.mask)
            if mask.shape != (h, w):
                raise InputError(
                    path / mask_rel,
                    f"mask is {_shape(mask.shape[::-1])} but colour image {color_rel} is "
                    f"{w}×{h} (width×height)",
                )
            files[mask_rel] = _encode_png(
                np.where(mask != 0, 255, 0).astype(np.uint8), path / mask_rel
            )
            entry["mask"] = mask_rel
        entry["K"] = K.tolist()
        entry["cam_to_world"] = T.tolist()
        entries.append(entry)
    document: dict[str, Any] = {"format": SCENE_FORMAT, "depth_unit_m": unit, "views": entries}
    if workspace is not None:
        document["workspace"] = workspace
    files[SCENE_FILE] = (json.dumps(document, indent=2, allow_nan=False) + "\n").encode("utf-8")
    return files


def _check_extra_files(
    extra: Mapping[str, bytes], files: Mapping[str, bytes], path: Path
) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    dirs = {rel.split("/")[0] for rel in files}
    for rel, data in extra.items():
        parts = PurePosixPath(rel).parts
        if (
            not rel
            or PurePosixPath(rel).is_absolute()
            or "\\" in rel
            or any(part in ("", ".", "..") for part in parts)
        ):
            raise InputError(path / rel, "extra file path must be relative, without '.' or '..'")
        if rel in files or rel in dirs or any(name.startswith(f"{rel}/") for name in files):
            raise InputError(path / rel, "extra file would overwrite a scene file or directory")
        if not isinstance(data, (bytes, bytearray)):
            raise InputError(path / rel, "extra file content must be bytes")
        out[rel] = bytes(data)
    return out


def _write_files(root: Path, files: Mapping[str, bytes]) -> None:
    for rel, data in files.items():
        target = root / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        with open(target, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())


def write_scene(
    scene: Scene, path: Path | str, *, extra_files: Mapping[str, bytes] | None = None
) -> None:
    """Write ``scene`` as a scene directory at ``path``, atomically (DESIGN §3.2).

    Each view is written as ``NAME/color.png`` (8-bit RGB), ``NAME/depth.png`` (16-bit,
    ``round(depth_m / depth_unit_m)``; non-finite, zero-rounding and > 65535-unit values → 0)
    and, if it has a mask, ``NAME/mask.png`` (0 / 255). Poses and intrinsics are written with
    full float precision, so they read back float-exact.

    The scene is validated with the same checks as :func:`read_scene` and fully encoded in
    memory before anything is written; then the files go into a temporary sibling directory,
    which is renamed to ``path``. An existing ``path`` is replaced only if it is an empty
    directory or a scene directory written by sparsedff and nothing else
    (:data:`SCENE_OUTPUT`), and only after the new one is complete.

    Args:
        scene: the scene; view names must be usable as directory names.
        path: the scene directory to create or replace. Parent directories are created.
        extra_files: more files to include atomically, ``{relative posix path: bytes}`` (for
            example ``{"gt.json": ...}``); they may not overwrite scene files.

    Raises:
        InputError: naming ``path/scene.json`` (scene-level problems), the image file a view
            would be written to (image problems), or ``path`` (it cannot be replaced or
            written). Nothing is written when it is raised.
    """
    path = Path(path)
    files = _encode_scene(scene, path)
    if extra_files:
        files.update(_check_extra_files(extra_files, files, path))
    with atomic_directory(path, SCENE_OUTPUT) as tmp:
        _write_files(tmp, files)
