"""Load a user mesh file (``.obj``, ``.stl``, ``.ply``) as a one-body :class:`ObjectAsset`.

Rules (also in docs/objects.md):

* **Frame.** The object frame is the file's own coordinates times ``scale``, in metres; nothing
  is recentred or reoriented, so ``world_from_object · (scale · v)`` is where file vertex v
  ends up (DESIGN §3.4). Category ``mesh``, name = file stem, every part labelled ``object``.
* **Appearance.** Each geometry in the file becomes one or more visual parts:
  an ``.obj`` with a texture keeps its uv and image (uv outside [0, 1] is folded by tiling the
  image, at most 4 × 4 tiles, else the mean colour is used; images larger than 2048 px are
  downscaled); a material without an image gives its flat colour; an ``.stl`` is flat grey.
  Vertex or face colours (``.ply``) cannot be carried by MuJoCo meshes, so they are baked: the
  colours are quantised into at most 16 clusters (k-means, fixed seed), every face goes to the
  cluster nearest its mean colour, and each cluster becomes a flat-coloured part.
* **Collision.** If the mesh is closed and nearly convex (volume ≥ 0.95 × its hull's) its
  convex hull collides; otherwise a CoACD convex decomposition (threshold 0.05, at most 32
  parts) does. Decompositions are cached as ``.npz`` (no pickles) in
  ``$SPARSEDFF_CACHE/coacd/`` or ``~/.cache/sparsedff/coacd/``, keyed by the SHA-256 of the
  file bytes, the scale and the CoACD parameters.
* **Mass.** ``mass_kg`` when given; else the volume (the closed mesh's, else the sum of its
  convex parts') × ``density_kg_m3`` when given; else the volume × 500 kg/m³ (a light solid:
  wood, a filled plastic part), clamped to [0.05, 1.5] kg. The default overestimates hollow
  objects (a 19 × 7 × 28 cm box weighs 1.5 kg by it, the library's box of that size 0.45 kg):
  give the mass of a hollow object.
* **Errors.** A missing, unreadable, empty, flat or non-finite mesh, an unsupported suffix or a
  non-positive scale raises :class:`~sparsedff.errors.InputError` naming the file.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import tempfile
import zipfile
from pathlib import Path

import coacd
import numpy as np
import trimesh
from PIL import Image
from scipy.cluster.vq import kmeans2
from scipy.spatial import ConvexHull, QhullError

from sparsedff.errors import InputError
from sparsedff.sim.assets import BodySpec, CollisionShape, FloatArray, ObjectAsset, VisualPart

SUPPORTED_SUFFIXES = (".obj", ".stl", ".ply")
DENSITY_KG_M3 = 500.0
MASS_RANGE_KG = (0.05, 1.5)
CONVEX_RATIO = 0.95
MAX_COLOUR_CLUSTERS = 16
MAX_TEXTURE_PX = 2048
MAX_UV_TILES = 4
COACD_PARAMS: dict[str, float | int | str] = {
    "threshold": 0.05,
    "max_convex_hull": 32,
    "preprocess_mode": "auto",
    "resolution": 2000,
    "mcts_iterations": 150,
    "seed": 0,
}
_GREY = (0.6, 0.6, 0.6, 1.0)
_log = logging.getLogger(__name__)


def cache_dir() -> Path:
    """Directory of cached convex decompositions (created on first write)."""
    root = os.environ.get("SPARSEDFF_CACHE")
    base = Path(root) if root else Path.home() / ".cache" / "sparsedff"
    return base / "coacd"


def load_mesh_object(
    path: Path, scale: float = 1.0, mass_kg: float | None = None, density_kg_m3: float | None = None
) -> ObjectAsset:
    """Load ``path`` as an :class:`ObjectAsset` in the file's own frame × ``scale`` (metres).

    Args:
        path: the mesh file.
        scale: uniform scale of the file's coordinates (metres per file unit).
        mass_kg: the object's mass (the module's rule otherwise).
        density_kg_m3: its density, times the volume (not with ``mass_kg``).

    Raises:
        InputError: the file is missing, unreadable, empty, flat or of an unsupported type,
            ``scale``, ``mass_kg`` or ``density_kg_m3`` is not a positive number, or both of the
            last two are given.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise InputError(path, f"unsupported mesh format {suffix!r} (use .obj, .stl or .ply)")
    if not (math.isfinite(scale) and scale > 0):
        raise InputError(path, f"scale must be a positive number, got {scale}")
    for name, value in (("mass", mass_kg), ("density", density_kg_m3)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise InputError(path, f"{name} must be a positive number, got {value}")
    if mass_kg is not None and density_kg_m3 is not None:
        raise InputError(path, "give a mass or a density, not both")
    data = path.read_bytes()
    geometries = _read_geometries(path)
    visuals: list[VisualPart] = []
    for geometry in geometries:
        visuals.extend(_visual_parts(geometry, scale))
    if not visuals:
        raise InputError(path, "mesh has no triangles")
    vertices = np.concatenate([v.vertices for v in visuals])
    if not np.isfinite(vertices).all():
        raise InputError(path, "mesh has non-finite vertex coordinates")
    offsets = np.cumsum([0] + [len(v.vertices) for v in visuals[:-1]])
    faces = np.concatenate([v.faces + o for v, o in zip(visuals, offsets, strict=True)])
    solid = trimesh.Trimesh(vertices, faces, process=True)
    collisions, volume = _collisions(path, solid, data, scale)
    mass = mesh_mass(volume, mass_kg, density_kg_m3)
    body = BodySpec("body", None, mass, tuple(visuals), tuple(collisions))
    return ObjectAsset(path.stem, "mesh", (body,))


def mesh_mass(volume_m3: float, mass_kg: float | None = None, density_kg_m3: float | None = None) -> float:
    """The mass rule of the module docstring (kg) for a solid of ``volume_m3``."""
    if mass_kg is not None:
        return float(mass_kg)
    if density_kg_m3 is not None:
        return float(volume_m3 * density_kg_m3)
    return float(np.clip(volume_m3 * DENSITY_KG_M3, *MASS_RANGE_KG))


def _read_geometries(path: Path) -> list[trimesh.Trimesh]:
    """Every triangle mesh in the file, with its scene transform applied."""
    try:
        loaded = trimesh.load(str(path), force="scene", process=False)
    except Exception as error:  # trimesh raises many types for malformed files
        raise InputError(path, f"cannot read mesh ({type(error).__name__}: {error})") from error
    try:
        geometries = loaded.dump(concatenate=False)
    except Exception as error:
        raise InputError(path, f"cannot read mesh ({type(error).__name__}: {error})") from error
    return [g for g in geometries if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]


def _valid_faces(vertices: FloatArray, faces: np.ndarray) -> np.ndarray:
    """(F,) mask of the faces with in-range indices and non-zero area."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    valid = np.all((faces >= 0) & (faces < len(vertices)), axis=1)
    tri = vertices[np.where(valid[:, None], faces, 0)]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return valid & (area > 1e-14)


def _compact(vertices: FloatArray, faces: np.ndarray,
             uv: FloatArray | None = None) -> tuple[FloatArray, np.ndarray, FloatArray | None]:
    used, inverse = np.unique(faces, return_inverse=True)
    return (np.ascontiguousarray(vertices[used]), inverse.reshape(-1, 3).astype(np.int64),
            None if uv is None else np.ascontiguousarray(uv[used]))


def _visual_parts(geometry: trimesh.Trimesh, scale: float) -> list[VisualPart]:
    """Visual parts of one geometry: textured, flat, or baked from vertex/face colours."""
    vertices = np.asarray(geometry.vertices, dtype=np.float64) * scale
    keep = _valid_faces(vertices, geometry.faces)
    faces = np.asarray(geometry.faces, dtype=np.int64)[keep]
    if len(faces) == 0:
        return []
    visual = geometry.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        return [_textured_part(vertices, faces, visual)]
    if isinstance(visual, trimesh.visual.ColorVisuals) and visual.kind in ("vertex", "face"):
        return _baked_colour_parts(vertices, faces, keep, visual)
    v, f, _ = _compact(vertices, faces)
    return [VisualPart("object", v, f, rgba=_GREY)]


def _material_image(material: object) -> Image.Image | None:
    image = getattr(material, "image", None)
    if image is None:
        image = getattr(material, "baseColorTexture", None)
    return image if isinstance(image, Image.Image) else None


def _material_rgba(material: object) -> tuple[float, float, float, float]:
    colour = getattr(material, "main_color", None)
    if colour is None:
        return _GREY
    c = np.asarray(colour, dtype=np.float64).reshape(-1)[:4] / 255.0
    return (float(c[0]), float(c[1]), float(c[2]), 1.0)


def _textured_part(vertices: FloatArray, faces: np.ndarray,
                   visual: trimesh.visual.TextureVisuals) -> VisualPart:
    image = _material_image(visual.material)
    uv = None if visual.uv is None else np.asarray(visual.uv, dtype=np.float64)
    usable = image is not None and uv is not None and uv.shape == (len(vertices), 2)
    if usable and np.isfinite(uv).all():
        texture, uv01 = _fold_uv(np.asarray(image.convert("RGB"), dtype=np.uint8), uv)
        if texture is not None:
            v, f, t = _compact(vertices, faces, uv01)
            return VisualPart("object", v, f, t, texture)
        mean = np.asarray(image.convert("RGB"), dtype=np.float64).mean(axis=(0, 1)) / 255.0
        rgba = (float(mean[0]), float(mean[1]), float(mean[2]), 1.0)
    else:
        rgba = _material_rgba(visual.material)
    v, f, _ = _compact(vertices, faces)
    return VisualPart("object", v, f, rgba=rgba)


def _fold_uv(image: np.ndarray, uv: FloatArray) -> tuple[np.ndarray | None, FloatArray]:
    """Map wrapping uv into [0, 1] by tiling the (H, W, 3) image; ``None`` if too many tiles."""
    lo = np.floor(uv.min(axis=0))
    hi = np.maximum(np.ceil(uv.max(axis=0)), lo + 1)
    tiles = (hi - lo).astype(int)
    if tiles.max() > MAX_UV_TILES:
        return None, uv
    h, w = image.shape[:2]
    factor = min(1.0, MAX_TEXTURE_PX / max(h * tiles[1], w * tiles[0]))
    if factor < 1.0:
        size = (max(int(w * factor), 1), max(int(h * factor), 1))
        image = np.asarray(Image.fromarray(image).resize(size, Image.Resampling.LANCZOS))
    tiled = np.tile(image, (int(tiles[1]), int(tiles[0]), 1))
    folded = np.clip((uv - lo) / tiles, 0.0, 1.0)
    return np.ascontiguousarray(tiled, dtype=np.uint8), folded


def _baked_colour_parts(vertices: FloatArray, faces: np.ndarray, keep: np.ndarray,
                        visual: trimesh.visual.ColorVisuals) -> list[VisualPart]:
    """Quantise vertex (or face) colours into ≤ 16 flat-coloured parts; ``faces`` are the
    rows of the geometry's faces where ``keep`` holds."""
    if visual.kind == "vertex":
        colours = np.asarray(visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
        face_colour = colours[faces].mean(axis=1)
        samples = colours
    else:
        face_colour = np.asarray(visual.face_colors, dtype=np.float64)[keep, :3] / 255.0
        samples = face_colour
    unique = np.unique(np.round(samples, 3), axis=0)
    k = int(min(MAX_COLOUR_CLUSTERS, len(unique)))
    if k <= 1:
        centres = unique[:1]
        labels = np.zeros(len(faces), dtype=int)
    else:
        centres, _ = kmeans2(unique, k, minit="++", seed=np.random.default_rng(0))
        labels = np.argmin(((face_colour[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
    parts = []
    for cluster in range(len(centres)):
        selected = labels == cluster
        if not selected.any():
            continue
        colour = face_colour[selected].mean(axis=0)
        v, f, _ = _compact(vertices, faces[selected])
        parts.append(VisualPart("object", v, f,
                                rgba=(float(colour[0]), float(colour[1]), float(colour[2]), 1.0)))
    return parts


def _hull_volume(points: FloatArray) -> float:
    return float(ConvexHull(points).volume)


def _collisions(path: Path, solid: trimesh.Trimesh, data: bytes,
                scale: float) -> tuple[list[CollisionShape], float]:
    """Convex collision pieces and the volume used for the mass (m³)."""
    try:
        hull_volume = _hull_volume(solid.vertices)
    except (QhullError, ValueError) as error:
        raise InputError(path, "mesh has no volume (all vertices coplanar)") from error
    closed = solid.is_watertight and solid.is_winding_consistent and solid.volume > 0
    if closed and solid.volume >= CONVEX_RATIO * hull_volume:
        hull = ConvexHull(solid.vertices)
        vertices = np.ascontiguousarray(solid.vertices[hull.vertices])
        return [CollisionShape("mesh", vertices=vertices)], float(solid.volume)
    parts = _decomposition(solid, data, scale)
    volume = float(solid.volume) if closed else sum(_hull_volume(p) for p in parts)
    return [CollisionShape("mesh", vertices=p) for p in parts], volume


def _cache_key(data: bytes, scale: float) -> str:
    digest = hashlib.sha256(data)
    digest.update(repr(float(scale)).encode())
    digest.update(json.dumps(COACD_PARAMS, sort_keys=True).encode())
    return digest.hexdigest()


def _decomposition(solid: trimesh.Trimesh, data: bytes, scale: float) -> list[FloatArray]:
    """Convex parts (each (M, 3) hull vertices) of ``solid``, from the cache if possible."""
    file = cache_dir() / f"{_cache_key(data, scale)}.npz"
    cached = _read_cache(file)
    if cached is not None:
        return cached
    parts = _run_coacd(solid)
    _write_cache(file, parts)
    return parts


def _read_cache(file: Path) -> list[FloatArray] | None:
    if not file.is_file():
        return None
    try:
        with np.load(file, allow_pickle=False) as archive:
            parts = [np.asarray(archive[k], dtype=np.float64) for k in sorted(archive.files)]
    except (OSError, ValueError, KeyError, zipfile.BadZipFile):
        _log.warning("ignoring unreadable decomposition cache %s", file)
        return None
    if not parts or any(p.ndim != 2 or p.shape[1] != 3 or len(p) < 4 for p in parts):
        return None
    return parts


def _write_cache(file: Path, parts: list[FloatArray]) -> None:
    try:
        file.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=file.parent, suffix=".tmp", delete=False) as handle:
            np.savez(handle, **{f"part_{k:03d}": p for k, p in enumerate(parts)})
        os.replace(handle.name, file)
    except OSError as error:
        _log.warning("cannot write decomposition cache %s: %s", file, error)


def _run_coacd(solid: trimesh.Trimesh) -> list[FloatArray]:
    coacd.set_log_level("error")
    mesh = coacd.Mesh(np.asarray(solid.vertices, dtype=np.float64),
                      np.asarray(solid.faces, dtype=np.int64))
    result = coacd.run_coacd(mesh, **COACD_PARAMS)
    parts = []
    for vertices, _faces in result:
        points = np.asarray(vertices, dtype=np.float64)
        try:
            hull = ConvexHull(points)
        except (QhullError, ValueError):
            continue
        parts.append(np.ascontiguousarray(points[hull.vertices]))
    if not parts:
        hull = ConvexHull(solid.vertices)
        parts.append(np.ascontiguousarray(solid.vertices[hull.vertices]))
    return parts
