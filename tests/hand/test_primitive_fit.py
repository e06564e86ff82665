"""Least-volume capsule / box fits of collision meshes (:mod:`sparsedff.hand.primitive_fit`)."""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from sparsedff.hand.primitive_fit import (
    FittedPrimitive,
    _capsule_for_axis,
    _hull_points,
    _pca_axes,
    _surface_error_naive,
    fit_box,
    fit_capsule,
    fit_primitive,
    surface_error,
)

SIGNS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)


def random_rigid(seed: int) -> np.ndarray:
    """(4, 4) random rigid transform."""
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = np.random.default_rng(seed).normal(scale=0.1, size=3)
    return T


def transformed(mesh: trimesh.Trimesh, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return mesh.vertices @ T[:3, :3].T + T[:3, 3], np.asarray(mesh.faces)


def convex_cloud(seed: int, n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """An anisotropic random cloud (interior points included) and its hull faces."""
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3)) * rng.uniform(0.005, 0.05, size=3)
    pts = pts @ random_rigid(seed)[:3, :3].T + random_rigid(seed)[:3, 3]
    return pts, ConvexHull(pts).simplices


def outside_by(p: FittedPrimitive, points: np.ndarray) -> np.ndarray:
    """(N,) how far each point lies outside the primitive (<= 0 inside), computed independently."""
    local = (points - p.T_mesh_geom[:3, 3]) @ p.T_mesh_geom[:3, :3]
    if p.kind == "box":
        return (np.abs(local) - p.size).max(axis=1)
    r, h = p.size[:2]
    z = np.clip(local[:, 2], -h, h)
    return np.sqrt(local[:, 0] ** 2 + local[:, 1] ** 2 + (local[:, 2] - z) ** 2) - r


def assert_proper(T: np.ndarray) -> None:
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    assert np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_box_recovers_a_transformed_box(seed: int) -> None:
    extents = np.random.default_rng(seed).uniform(0.01, 0.08, size=3)
    T = random_rigid(seed)
    v, f = transformed(trimesh.creation.box(extents=extents), T)
    fit = fit_box(v, f)
    assert fit.kind == "box"
    assert_proper(fit.T_mesh_geom)
    np.testing.assert_allclose(np.sort(fit.size), np.sort(extents / 2), atol=1e-6)
    corners = (SIGNS * fit.size) @ fit.T_mesh_geom[:3, :3].T + fit.T_mesh_geom[:3, 3]
    true = (SIGNS * extents / 2) @ T[:3, :3].T + T[:3, 3]
    gaps = np.linalg.norm(corners[:, None] - true[None], axis=2)
    assert gaps.min(axis=1).max() < 1e-6 and gaps.min(axis=0).max() < 1e-6
    assert fit.mean_error_m < 1e-9 and fit.max_error_m < 1e-9
    assert fit.volume == pytest.approx(np.prod(extents), rel=1e-6)


def test_fit_primitive_picks_the_box_for_a_cube() -> None:
    v, f = transformed(trimesh.creation.box(extents=[0.05, 0.055, 0.06]), random_rigid(3))
    assert fit_primitive(v, f).kind == "box"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_capsule_recovers_a_transformed_capsule(seed: int) -> None:
    rng = np.random.default_rng(seed)
    radius, height = rng.uniform(0.008, 0.02), rng.uniform(0.02, 0.08)  # height: the cylinder part
    T = random_rigid(seed + 10)
    v, f = transformed(trimesh.creation.capsule(height=height, radius=radius), T)
    fit = fit_capsule(v, f)
    assert fit.kind == "capsule"
    assert_proper(fit.T_mesh_geom)
    assert fit.size[0] == pytest.approx(radius, rel=0.01)
    assert fit.size[1] == pytest.approx(height / 2, rel=0.01)
    assert fit.size[2] == 0.0
    cos = abs(fit.T_mesh_geom[:3, 2] @ T[:3, 2])
    assert np.degrees(np.arccos(min(cos, 1.0))) < 1.0
    np.testing.assert_allclose(fit.T_mesh_geom[:3, 3], T[:3, 3], atol=1e-3 * radius)
    assert fit.mean_error_m < 0.01 * radius


def test_fit_primitive_picks_the_capsule_for_a_long_thin_capsule() -> None:
    v, f = transformed(trimesh.creation.capsule(height=0.08, radius=0.008), random_rigid(4))
    assert fit_primitive(v, f).kind == "capsule"
    assert fit_primitive(v, f, kinds=("box",)).kind == "box"


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("fit", [fit_capsule, fit_box])
def test_every_vertex_is_contained(seed: int, fit) -> None:
    v, f = convex_cloud(seed)
    p = fit(v, f)
    assert outside_by(p, v).max() <= 1e-9
    assert_proper(p.T_mesh_geom)
    assert p.max_error_m >= p.mean_error_m >= 0.0


@pytest.mark.parametrize("kind", ["capsule", "box"])
def test_surface_error_matches_the_naive_loop(kind: str) -> None:
    rng = np.random.default_rng(7)
    for trial in range(5):
        size = np.r_[rng.uniform(0.01, 0.05, size=2), 0.0] if kind == "capsule" else rng.uniform(0.01, 0.05, 3)
        T = random_rigid(100 + trial)
        points = T[:3, 3] + rng.normal(scale=0.05, size=(300, 3))
        fast, naive = surface_error(kind, size, T, points), _surface_error_naive(kind, size, T, points)
        np.testing.assert_allclose(fast, naive, rtol=0, atol=1e-12)


def test_surface_error_of_known_points() -> None:
    T = np.eye(4)
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 3.0], [2.0, 0.0, 0.5]])  # centre, beyond the cap, outside the side
    assert surface_error("capsule", [1.0, 1.0, 0.0], T, pts) == pytest.approx((1.0, 1.0))
    assert surface_error("box", [1.0, 2.0, 3.0], T, pts) == pytest.approx((2 / 3, 1.0))


@pytest.mark.parametrize("seed", range(4))
def test_volumes_and_the_refinement_never_worsens(seed: int) -> None:
    v, f = convex_cloud(seed)
    cap, box = fit_capsule(v, f), fit_box(v, f)
    r, h = cap.size[:2]
    assert cap.volume == pytest.approx(np.pi * r**2 * 2 * h + 4 / 3 * np.pi * r**3, rel=1e-12)
    assert box.volume == pytest.approx(8 * np.prod(box.size), rel=1e-12)
    hull = _hull_points(v)
    pca_volume = _capsule_for_axis(hull, _pca_axes(hull)[0])[0]
    assert cap.volume <= pca_volume * (1 + 1e-9)
    assert fit_primitive(v, f).volume == min(cap.volume, box.volume)


def test_fits_are_deterministic() -> None:
    v, f = convex_cloud(11)
    for fit in (fit_capsule, fit_box):
        a, b = fit(v, f), fit(v, f)
        assert a.kind == b.kind and a.volume == b.volume and a.mean_error_m == b.mean_error_m
        assert np.array_equal(a.size, b.size) and np.array_equal(a.T_mesh_geom, b.T_mesh_geom)
    assert fit_capsule(v, f, seed=1).mean_error_m != fit_capsule(v, f, seed=0).mean_error_m


def test_a_5k_vertex_mesh_fits_fast() -> None:
    mesh = trimesh.creation.uv_sphere(radius=1.0, count=[48, 56])
    mesh.apply_scale([0.01, 0.015, 0.04])
    v, f = transformed(mesh, random_rigid(5))
    assert len(v) >= 5000
    for fit in (fit_capsule, fit_box):
        start = time.perf_counter()
        fit(v, f)
        elapsed = time.perf_counter() - start
        print(f"{fit.__name__}: {elapsed:.3f} s for {len(v)} vertices")
        assert elapsed < 3.0  # ~0.2 s on an idle core; generous for shared CI machines


@pytest.mark.parametrize(
    ("vertices", "faces", "match"),
    [
        (np.eye(3), [[0, 1, 2]], "non-coplanar"),
        (np.c_[np.random.default_rng(0).random((10, 2)), np.zeros(10)], [[0, 1, 2]], "non-coplanar"),
        (np.r_[np.eye(3), [[0.0, 0.0, 0.0]]], np.zeros((0, 3), dtype=int), "faces"),
        (np.r_[np.eye(3), [[np.nan, 0.0, 0.0]]], [[0, 1, 2]], "NaN"),
        (np.r_[np.eye(3), [[0.0, 0.0, 0.0]]], [[0, 1, 9]], "indices"),
        (np.zeros((4, 2)), [[0, 1, 2]], "shape"),
    ],
)
def test_degenerate_input_raises(vertices, faces, match: str) -> None:
    for fit in (fit_capsule, fit_box, fit_primitive):
        with pytest.raises(ValueError, match=match):
            fit(vertices, faces)


def test_bad_kinds_raise() -> None:
    v, f = convex_cloud(0)
    with pytest.raises(ValueError, match="kinds"):
        fit_primitive(v, f, kinds=("sphere",))
    with pytest.raises(ValueError, match="kinds"):
        fit_primitive(v, f, kinds=())
    with pytest.raises(ValueError, match="kind"):
        surface_error("cylinder", [1.0, 1.0, 0.0], np.eye(4), np.zeros((1, 3)))


def test_inspire_hand_collision_meshes() -> None:
    spec = importlib.util.find_spec("robosuite")  # located, not imported: its import needs extras
    if spec is None or not spec.submodule_search_locations:
        pytest.skip("robosuite is not installed")
    mujoco = pytest.importorskip("mujoco")
    root = Path(spec.submodule_search_locations[0])
    m = mujoco.MjModel.from_xml_path(str(root / "models/assets/grippers/inspire_right_hand.xml"))
    rows = []
    for g in range(m.ngeom):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        if not name.endswith("_col") or m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        i = m.geom_dataid[g]
        v = m.mesh_vert[m.mesh_vertadr[i]:m.mesh_vertadr[i] + m.mesh_vertnum[i]].astype(np.float64)
        f = m.mesh_face[m.mesh_faceadr[i]:m.mesh_faceadr[i] + m.mesh_facenum[i]].astype(np.int64)
        start = time.perf_counter()
        p = fit_primitive(v, f)
        rows.append((name, len(v), p, time.perf_counter() - start))
        assert outside_by(p, v).max() <= 1e-9
    assert len(rows) == 13
    print(f"\n{'geom':26s} {'verts':>6s} {'kind':8s} {'mean mm':>8s} {'max mm':>7s} {'s':>6s}")
    for name, n, p, s in rows:
        print(f"{name:26s} {n:6d} {p.kind:8s} {p.mean_error_m * 1e3:8.2f} {p.max_error_m * 1e3:7.2f} {s:6.3f}")
    fingers = {name: p.mean_error_m for name, _, p, _ in rows if name != "r_palm_col"}
    assert max(fingers.values()) <= 3e-3, fingers
