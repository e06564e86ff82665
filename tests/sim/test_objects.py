"""Tests of the procedural object library (sparsedff.sim.objects, DESIGN §5)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull, cKDTree

from sparsedff.sim.assets import PART_VOCABULARY, BodySpec, CollisionShape, ObjectAsset
from sparsedff.sim.objects import (
    DEFAULT_CLUTTER,
    LIBRARY_NAMES,
    make_clutter,
    make_object,
)
from sparsedff.sim.objects.geometry import smooth_vertex_normals

FAMILY_PARTS = {
    "box": {"top", "bottom", "large_face", "narrow_side"},
    "bowl": {"rim", "inner_wall", "outer_wall", "bottom"},
    "mug": {"rim", "inner_wall", "outer_wall", "bottom", "handle"},
    "drill": {"handle", "body", "chuck", "battery"},
    "toy": {"head", "ears", "nose", "body", "arms", "legs"},
}

#: name → (x, y, z) extent ranges in metres, ``None`` where unconstrained.
SIZES = {
    "box1": ((0.155, 0.165), (0.055, 0.065), (0.205, 0.215)),
    "box2": ((0.18, 0.20), (0.065, 0.075), (0.24, 0.26)),
    "drill": ((0.18, 0.23), None, (0.22, 0.27)),
    "bowl1": ((0.15, 0.17), (0.15, 0.17), (0.055, 0.065)),
    "bowl2": ((0.12, 0.14), (0.12, 0.14), (0.045, 0.055)),
    "catbowl": ((0.13, 0.17), (0.13, 0.17), (0.05, 0.085)),
    "mug": (None, (0.08, 0.09), (0.09, 0.10)),
    "floating_mug": (None, (0.08, 0.09), (0.14, 0.16)),
    "beer_barrel": (None, (0.08, 0.10), (0.09, 0.11)),
    "monkey": ((0.25, 0.30), None, None),
    "monkey_scene": ((0.25, 0.30), None, None),
    "monkey_hug": ((0.25, 0.30), None, None),
    "small_bear": (None, None, (0.13, 0.17)),
    "big_bear": (None, None, (0.27, 0.33)),
}

MASSES = {"box1": (0.35, 0.45), "box2": (0.35, 0.55), "drill": (0.9, 1.1),
          "bowl1": (0.2, 0.4), "bowl2": (0.2, 0.4), "catbowl": (0.2, 0.4),
          "mug": (0.25, 0.4), "floating_mug": (0.25, 0.4), "beer_barrel": (0.25, 0.4),
          "monkey": (0.1, 0.4), "monkey_scene": (0.1, 0.4), "monkey_hug": (0.1, 0.4), "small_bear": (0.1, 0.4),
          "big_bear": (0.1, 0.4)}


@pytest.fixture(scope="module")
def library() -> dict[str, ObjectAsset]:
    return {name: make_object(name) for name in LIBRARY_NAMES}


# ----------------------------------------------------------------------------------------------
# helpers


def _quat_matrix(quat: tuple[float, ...]) -> np.ndarray:
    return trimesh.transformations.quaternion_matrix(quat)


def world_from_body(asset: ObjectAsset) -> dict[str, np.ndarray]:
    """(4, 4) rest pose of every body in the object frame."""
    poses: dict[str, np.ndarray] = {}
    for body in asset.bodies:
        local = _quat_matrix(body.quat)
        local[:3, 3] = body.pos
        poses[body.name] = local if body.parent is None else poses[body.parent] @ local
    return poses


def transform(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    return points @ pose[:3, :3].T + pose[:3, 3]


def shape_mesh(shape: CollisionShape) -> trimesh.Trimesh:
    """A collision shape as a convex triangle mesh in its body frame."""
    s = shape.size
    if shape.kind == "mesh":
        assert shape.vertices is not None
        mesh = trimesh.convex.convex_hull(shape.vertices)
    elif shape.kind == "box":
        mesh = trimesh.creation.box(extents=2 * np.asarray(s))
    elif shape.kind == "sphere":
        mesh = trimesh.creation.icosphere(3, radius=s[0])
    elif shape.kind == "capsule":
        mesh = trimesh.creation.capsule(height=2 * s[1], radius=s[0], count=(16, 16))
    elif shape.kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=s[0], height=2 * s[1], sections=32)
    else:
        mesh = trimesh.creation.icosphere(3)
        mesh.apply_scale(np.asarray(s))
    pose = _quat_matrix(shape.quat)
    pose[:3, 3] = shape.pos
    return mesh.apply_transform(pose)


def planes(meshes: list[trimesh.Trimesh]) -> list[np.ndarray]:
    """(K, 4) outward unit face planes ``n · p + d`` of each convex mesh's hull."""
    return [ConvexHull(mesh.vertices).equations for mesh in meshes]


def inside_any(points: np.ndarray, hulls: list[np.ndarray], margin: float = 0.0) -> np.ndarray:
    """(P,) whether each point lies deeper than ``margin`` inside one of the convex ``hulls``
    (from :func:`planes`; a negative margin: within −margin, along the face normals)."""
    inside = np.zeros(len(points), dtype=bool)
    for eq in hulls:
        inside |= np.all(points @ eq[:, :3].T + eq[:, 3] < -margin, axis=1)
    return inside


def visual_mesh(body: BodySpec) -> trimesh.Trimesh:
    vertices = np.concatenate([p.vertices for p in body.visuals])
    offsets = np.cumsum([0] + [len(p.vertices) for p in body.visuals[:-1]])
    faces = np.concatenate([p.faces + o for p, o in zip(body.visuals, offsets, strict=True)])
    return trimesh.Trimesh(vertices, faces, process=False)


def object_vertices(asset: ObjectAsset) -> np.ndarray:
    poses = world_from_body(asset)
    return np.concatenate([transform(p.vertices, poses[b.name])
                           for b in asset.bodies for p in b.visuals])


# ----------------------------------------------------------------------------------------------
# API


def test_names_and_unknown_name() -> None:
    assert LIBRARY_NAMES == ("box1", "box2", "drill", "bowl1", "bowl2", "catbowl", "mug",
                             "floating_mug", "beer_barrel", "monkey", "small_bear", "big_bear",
                             "monkey_scene", "monkey_hug")
    assert DEFAULT_CLUTTER == {"monkey_scene": 4}
    with pytest.raises(ValueError, match="valid names: box1, box2"):
        make_object("teapot")


def _assert_same(a: ObjectAsset, b: ObjectAsset) -> None:
    assert (a.name, a.category, a.friction) == (b.name, b.category, b.friction)
    for x, y in zip(a.bodies, b.bodies, strict=True):
        assert (x.name, x.parent, x.mass, x.pos, x.quat, x.joint) == (
            y.name, y.parent, y.mass, y.pos, y.quat, y.joint)
        for p, q in zip(x.visuals, y.visuals, strict=True):
            assert p.label == q.label and p.rgba == q.rgba
            for u, v in ((p.vertices, q.vertices), (p.faces, q.faces), (p.uv, q.uv),
                         (p.texture, q.texture)):
                assert (u is None and v is None) or np.array_equal(u, v)
        for c, d in zip(x.collisions, y.collisions, strict=True):
            assert (c.kind, c.size, c.pos, c.quat) == (d.kind, d.size, d.pos, d.quat)
            assert (c.vertices is None and d.vertices is None) or np.array_equal(
                c.vertices, d.vertices)


@pytest.mark.parametrize("name", LIBRARY_NAMES)
def test_deterministic(library: dict[str, ObjectAsset], name: str) -> None:
    _assert_same(library[name], make_object(name))


def test_monkey_scene_is_the_monkey(library: dict[str, ObjectAsset]) -> None:
    scene, monkey = library["monkey_scene"], library["monkey"]
    assert scene.name == "monkey_scene"
    _assert_same(ObjectAsset("monkey", scene.category, scene.bodies, scene.friction), monkey)


# ----------------------------------------------------------------------------------------------
# shape, size, mass, parts


@pytest.mark.parametrize("name", LIBRARY_NAMES)
def test_size_and_rest_pose(library: dict[str, ObjectAsset], name: str) -> None:
    vertices = object_vertices(library[name])
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    assert -1e-6 <= lo[2] <= 0.005, "lowest point should sit on z = 0"
    assert np.all(np.abs(0.5 * (lo[:2] + hi[:2])) < 0.03), "roughly centred on the z axis"
    for extent, bounds in zip(hi - lo, SIZES[name], strict=True):
        if bounds is not None:
            assert bounds[0] <= extent <= bounds[1]


@pytest.mark.parametrize("name", LIBRARY_NAMES)
def test_mass_and_parts(library: dict[str, ObjectAsset], name: str) -> None:
    asset = library[name]
    assert all(body.mass > 0 for body in asset.bodies)
    total = sum(body.mass for body in asset.bodies)
    assert MASSES[name][0] <= total <= MASSES[name][1]
    labels = {p.label for body in asset.bodies for p in body.visuals}
    assert FAMILY_PARTS["mug" if asset.category == "mug" else asset.category] <= labels
    assert labels <= set(PART_VOCABULARY) - {"background"}
    if name.startswith("monkey"):
        assert "tail" in labels
    if name == "catbowl":
        assert {"ears", "face"} <= labels
    if name == "floating_mug":
        assert "stand" in labels
    assert sum(len(p.faces) for body in asset.bodies for p in body.visuals) <= 20000


def test_box_prints_differ(library: dict[str, ObjectAsset]) -> None:
    a = {p.label: p.texture for p in library["box1"].bodies[0].visuals}
    b = {p.label: p.texture for p in library["box2"].bodies[0].visuals}
    assert library["box1"].category == library["box2"].category == "box"
    mean_a = a["large_face"].reshape(-1, 3).mean(axis=0)
    mean_b = b["large_face"].reshape(-1, 3).mean(axis=0)
    assert np.abs(mean_a - mean_b).max() > 30


@pytest.mark.parametrize("name", ["bowl1", "bowl2", "catbowl", "mug", "beer_barrel"])
def test_vessel_walls_are_thin(library: dict[str, ObjectAsset], name: str) -> None:
    parts = {p.label: p for p in library[name].bodies[0].visuals}
    outer = trimesh.Trimesh(parts["outer_wall"].vertices, parts["outer_wall"].faces)
    inner = trimesh.Trimesh(parts["inner_wall"].vertices, parts["inner_wall"].faces)
    height = outer.bounds[1, 2]
    points = outer.vertices[np.abs(outer.vertices[:, 2] - 0.6 * height) < 0.1 * height]
    dense, _ = trimesh.sample.sample_surface(inner, 20000, seed=0)
    distance, _ = cKDTree(dense).query(points)
    assert 0.0035 <= np.median(distance) <= 0.0065


# ----------------------------------------------------------------------------------------------
# visual meshes


@pytest.mark.parametrize("name", LIBRARY_NAMES)
def test_visual_meshes_valid(library: dict[str, ObjectAsset], name: str) -> None:
    for body in library[name].bodies:
        for part in body.visuals:
            assert part.faces.dtype == np.int64 and part.vertices.dtype == np.float64
            tri = part.vertices[part.faces]
            area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]),
                                        axis=1)
            assert area.min() > 1e-12, f"degenerate face in {part.label}"
            assert part.uv is not None and part.texture is not None
            assert part.uv.min() >= 0.0 and part.uv.max() <= 1.0
            assert part.texture.dtype == np.uint8 and part.texture.ndim == 3
            assert part.texture.shape[2] == 3 and min(part.texture.shape[:2]) >= 64
        merged = visual_mesh(body)
        merged.merge_vertices(merge_tex=True, merge_norm=True)
        for component in merged.split(only_watertight=False):
            assert component.is_watertight, f"{body.name}: a visual component is not closed"
            assert component.is_winding_consistent
            assert component.volume > 0, f"{body.name}: faces point inward"


@pytest.mark.parametrize("name", ["box1", "bowl1", "drill", "big_bear"])
def test_textures_have_structure(library: dict[str, ObjectAsset], name: str) -> None:
    for body in library[name].bodies:
        for part in body.visuals:
            image = part.texture.astype(np.float64).mean(axis=2)
            h, w = (s // 8 * 8 for s in image.shape)
            coarse = image[:h, :w].reshape(h // 8, 8, w // 8, 8).mean(axis=(1, 3))
            fine = image[:h, :w] - np.repeat(np.repeat(coarse, 8, 0), 8, 1)
            assert coarse.std() > 2.0, f"{part.label}: no large-scale pattern"
            assert fine.std() > 2.0, f"{part.label}: no fine detail"


def test_smooth_normals_join_seams(library: dict[str, ObjectAsset]) -> None:
    part = next(p for p in library["bowl1"].bodies[0].visuals if p.label == "outer_wall")
    normals = smooth_vertex_normals(part.vertices, part.faces)
    keys = np.round(part.vertices / 1e-7).astype(np.int64)
    _, group, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    duplicated = np.nonzero(counts[group.reshape(-1)] > 1)[0]
    assert len(duplicated) > 0
    first = {}
    for index in duplicated:
        key = int(group.reshape(-1)[index])
        first.setdefault(key, index)
        np.testing.assert_allclose(normals[index], normals[first[key]], atol=1e-12)
    radial = part.vertices[:, :2] / np.linalg.norm(part.vertices[:, :2], axis=1, keepdims=True)
    assert np.all(np.einsum("ij,ij->i", normals[:, :2], radial) > 0), "outer normals point out"


# ----------------------------------------------------------------------------------------------
# collisions


@pytest.mark.parametrize("name", LIBRARY_NAMES)
def test_collision_shapes_valid(library: dict[str, ObjectAsset], name: str) -> None:
    for body in library[name].bodies:
        assert body.collisions
        for shape in body.collisions:
            assert all(s > 0 for s in shape.size)
            np.testing.assert_allclose(np.linalg.norm(shape.quat), 1.0, atol=1e-9)
            if shape.kind == "mesh":
                assert shape.vertices is not None and shape.vertices.shape[1] == 3
                centred = shape.vertices - shape.vertices.mean(axis=0)
                assert np.linalg.matrix_rank(centred, tol=1e-6) == 3, "coplanar hull points"
                assert ConvexHull(shape.vertices).volume > 1e-9


@pytest.mark.parametrize("name", LIBRARY_NAMES)
def test_collisions_cover_visuals(library: dict[str, ObjectAsset], name: str) -> None:
    """Most of the visual surface lies within 1 cm of a collision shape and vice versa."""
    for body in library[name].bodies:
        shapes = [shape_mesh(s) for s in body.collisions]
        hulls = planes(shapes)
        visual = visual_mesh(body)
        points, _ = trimesh.sample.sample_surface(visual, 4000, seed=0)
        near = inside_any(points, hulls, margin=-0.01)
        assert np.mean(near) > 0.97, f"{body.name}: visual not covered"
        shape_points = [trimesh.sample.sample_surface(m, 1500, seed=1)[0] for m in shapes]
        dense, _ = trimesh.sample.sample_surface(visual, 15000, seed=2)
        visual_tree = cKDTree(dense)
        for k, pts in enumerate(shape_points):
            others = hulls[:k] + hulls[k + 1:]
            exposed = pts[~inside_any(pts, others, margin=0.001)]
            if len(exposed):
                gap, _ = visual_tree.query(exposed)
                assert np.mean(gap < 0.01) > 0.95, f"{body.name}: shape {k} sticks out"


@pytest.mark.parametrize("name", ["monkey", "small_bear", "big_bear"])
def test_toy_bodies_do_not_overlap_at_rest(library: dict[str, ObjectAsset], name: str) -> None:
    asset = library[name]
    poses = world_from_body(asset)
    meshes = {b.name: [shape_mesh(s).apply_transform(poses[b.name]) for s in b.collisions]
              for b in asset.bodies}
    hulls = {name: planes(m) for name, m in meshes.items()}
    parent = {b.name: b.parent for b in asset.bodies}
    names = list(meshes)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if parent[a] == b or parent[b] == a:
                continue
            for mesh in meshes[a]:
                points, _ = trimesh.sample.sample_surface(mesh, 2000, seed=0)
                assert not inside_any(points, hulls[b], margin=0.001).any(), (a, b)


@pytest.mark.parametrize("name", ["monkey", "small_bear", "big_bear"])
def test_toy_joints(library: dict[str, ObjectAsset], name: str) -> None:
    asset = library[name]
    assert asset.articulated and asset.category == "toy"
    for body in asset.bodies[1:]:
        assert body.joint is not None and len(body.joint.axes) == 2
        axes = np.asarray(body.joint.axes)
        np.testing.assert_allclose(np.linalg.norm(axes, axis=1), 1.0, atol=1e-9)
        assert abs(axes[0] @ axes[1]) < 1e-9
        lo, hi = body.joint.range_rad
        assert -1.0 <= lo < 0 < hi <= 1.0
        assert body.joint.stiffness > 0 and body.joint.damping >= 0
    if name == "monkey":
        tail = [b for b in asset.bodies if any(p.label == "tail" for p in b.visuals)]
        assert len(tail) >= 2 and tail[1].parent == tail[0].name


def test_drill_stands_on_its_battery(library: dict[str, ObjectAsset]) -> None:
    body = library["drill"].bodies[0]
    shapes = [shape_mesh(s) for s in body.collisions]
    volumes = np.array([m.volume for m in shapes])
    centre = sum(v * m.center_mass for v, m in zip(volumes, shapes, strict=True)) / volumes.sum()
    battery = next(p for p in body.visuals if p.label == "battery")
    lo, hi = battery.vertices.min(axis=0), battery.vertices.max(axis=0)
    assert lo[2] < 1e-6
    assert np.all(centre[:2] > lo[:2] + 0.015) and np.all(centre[:2] < hi[:2] - 0.015)


# ----------------------------------------------------------------------------------------------
# clutter


def test_clutter() -> None:
    rng = np.random.default_rng(3)
    kinds = set()
    for _ in range(24):
        asset = make_clutter(rng)
        kinds.add(asset.name)
        assert asset.category == "clutter" and len(asset.bodies) == 1
        body = asset.bodies[0]
        assert 0.0 < body.mass <= 0.3
        assert {p.label for p in body.visuals} == {"background"}
        vertices = object_vertices(asset)
        extent = vertices.max(axis=0) - vertices.min(axis=0)
        assert 0.035 <= extent.max() <= 0.085
        assert abs(vertices[:, 2].min()) < 1e-6
    assert kinds == {"clutter_box", "clutter_can", "clutter_ball"}
    _assert_same(make_clutter(np.random.default_rng(5)), make_clutter(np.random.default_rng(5)))
