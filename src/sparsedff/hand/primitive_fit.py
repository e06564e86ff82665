"""Least-volume analytic collision primitives (capsule, box) that contain a link's triangle mesh.

For hands whose MJCF collides with meshes only (e.g. robosuite's Inspire hand): each primitive
contains every mesh vertex, hence the mesh's convex hull. The box is the minimum-volume oriented
bounding box; the capsule minimises its volume over the axis direction (Nelder–Mead from the best
PCA axis) and, per direction, solves the covering capsule exactly (minimum enclosing circle of the
projected points, then a bounded search over the radius). Sizes follow MuJoCo's ``geom_size``.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.optimize import minimize, minimize_scalar
from scipy.spatial import ConvexHull, QhullError

FloatArray = npt.NDArray[np.float64]
Kind = Literal["capsule", "box"]
KINDS: tuple[Kind, ...] = ("capsule", "box")


@dataclass(frozen=True)
class FittedPrimitive:
    """A primitive fitted to a mesh, expressed in the mesh's frame.

    Attributes:
        kind: ``"capsule"`` or ``"box"``.
        size: (3,) MuJoCo ``geom_size``: capsule ``(r, half_length, 0)`` along the geom's z axis;
            box ``(hx, hy, hz)`` half extents.
        T_mesh_geom: (4, 4) pose of the primitive's frame in the mesh's frame (det R = +1).
        volume: m^3 of the primitive.
        mean_error_m: mean distance, over points sampled uniformly on the mesh surface, from a
            point to the primitive's surface.
        max_error_m: max of the same.
    """

    kind: Kind
    size: FloatArray
    T_mesh_geom: FloatArray
    volume: float
    mean_error_m: float
    max_error_m: float


def _check_mesh(vertices: npt.ArrayLike, faces: npt.ArrayLike) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """Validated ``(V, 3)`` float64 vertices and ``(F, 3)`` int64 faces; ValueError otherwise."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError("vertices contain NaN or inf")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise ValueError(f"faces must have shape (F, 3) with F > 0, got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer) or f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"faces must be integer indices into the {len(v)} vertices")
    s = np.linalg.svd(v - v.mean(axis=0), compute_uv=False) if len(v) >= 4 else np.zeros(1)
    if s[-1] <= 1e-9 * max(s[0], 1e-300):
        raise ValueError("the mesh needs at least 4 non-coplanar vertices")
    return v, f.astype(np.int64)


def _hull_points(v: FloatArray) -> FloatArray:
    """(H, 3) convex-hull vertices of ``v`` (non-degenerate: checked by :func:`_check_mesh`)."""
    return v[ConvexHull(v).vertices]


def _sample_surface(v: FloatArray, f: npt.NDArray[np.int64], n: int, seed: int) -> FloatArray:
    """(n, 3) points uniform on the mesh surface (area-weighted faces, uniform barycentrics)."""
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not area.sum() > 0:
        raise ValueError("the mesh has zero surface area")
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(f), size=n, p=area / area.sum())
    u, w = rng.random(n), rng.random(n)
    flip = u + w > 1
    u[flip], w[flip] = 1 - u[flip], 1 - w[flip]
    t = tri[idx]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + w[:, None] * (t[:, 2] - t[:, 0])


def _signed_distance(kind: str, size: npt.ArrayLike, T_mesh_geom: npt.ArrayLike,
                     points: npt.ArrayLike) -> FloatArray:
    """(N,) signed distance (negative inside) from ``points`` (N, 3), mesh frame, to the primitive."""
    size, T = np.asarray(size, dtype=np.float64), np.asarray(T_mesh_geom, dtype=np.float64)
    p = (np.asarray(points, dtype=np.float64).reshape(-1, 3) - T[:3, 3]) @ T[:3, :3]
    if kind == "capsule":
        axial = np.clip(p[:, 2], -size[1], size[1])
        return np.linalg.norm(p - axial[:, None] * np.array([0.0, 0.0, 1.0]), axis=1) - size[0]
    if kind == "box":
        q = np.abs(p) - size
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
    raise ValueError(f"unknown primitive kind {kind!r}; expected one of {KINDS}")


def surface_error(kind: str, size: npt.ArrayLike, T_mesh_geom: npt.ArrayLike,
                  points: npt.ArrayLike) -> tuple[float, float]:
    """``(mean, max)`` distance from ``points`` (N, 3), mesh frame, to the primitive's surface.

    ``size`` is MuJoCo's (3,) ``geom_size`` and ``T_mesh_geom`` the (4, 4) primitive pose.
    """
    d = np.abs(_signed_distance(kind, size, T_mesh_geom, points))
    if d.size == 0:
        raise ValueError("surface_error needs at least one point")
    return float(d.mean()), float(d.max())


def _surface_error_naive(kind: str, size: npt.ArrayLike, T_mesh_geom: npt.ArrayLike,
                         points: npt.ArrayLike) -> tuple[float, float]:
    """Per-point loop reference for :func:`surface_error` (same arguments, same result)."""
    T, half, out = np.asarray(T_mesh_geom, dtype=np.float64), np.asarray(size, dtype=np.float64), []
    if kind not in KINDS:
        raise ValueError(f"unknown primitive kind {kind!r}; expected one of {KINDS}")
    for x in np.asarray(points, dtype=np.float64):
        p = T[:3, :3].T @ (x - T[:3, 3])
        if kind == "capsule":  # distance to the nearest point of the axis segment, minus r
            out.append(abs(math.dist(p, (0.0, 0.0, min(max(p[2], -half[1]), half[1]))) - half[0]))
        elif all(abs(p[i]) <= half[i] for i in range(3)):  # inside the box: the nearest face
            out.append(min(half[i] - abs(p[i]) for i in range(3)))
        else:  # outside: the nearest point of the box
            out.append(math.dist(p, np.clip(p, -half, half)))
    return float(np.mean(out)), float(np.max(out))


def _frame_from_z(z: FloatArray) -> FloatArray:
    """(3, 3) proper rotation whose third column is the unit vector ``z``."""
    a = np.eye(3)[int(np.argmin(np.abs(z)))]
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _circle3(p: tuple[float, ...], q: tuple[float, ...], s: tuple[float, ...]) -> tuple[float, float, float]:
    """``(cx, cy, r)`` of the circle through three 2-D points (collinear: on the farthest pair)."""
    ax, ay, bx, by = q[0] - p[0], q[1] - p[1], s[0] - p[0], s[1] - p[1]
    d = 2.0 * (ax * by - ay * bx)
    if abs(d) < 1e-300:
        m, n = max(((p, q), (p, s), (q, s)), key=lambda e: math.dist(*e))
        return 0.5 * (m[0] + n[0]), 0.5 * (m[1] + n[1]), 0.5 * math.dist(m, n)
    a2, b2 = ax * ax + ay * ay, bx * bx + by * by
    ux, uy = (by * a2 - ay * b2) / d, (ax * b2 - bx * a2) / d
    return p[0] + ux, p[1] + uy, math.hypot(ux, uy)


def _min_enclosing_circle(xy: FloatArray) -> tuple[FloatArray, float]:
    """Centre (2,) and radius of the smallest circle containing ``xy`` (N, 2) (iterative Welzl)."""
    with contextlib.suppress(QhullError):  # (only the hull's vertices can touch the circle)
        xy = xy[ConvexHull(xy).vertices]
    pts = [tuple(p) for p in xy[np.random.default_rng(0).permutation(len(xy))].tolist()]

    def out(p: tuple[float, ...], cx: float, cy: float, r: float) -> bool:
        return math.hypot(p[0] - cx, p[1] - cy) > r * (1 + 1e-12) + 1e-15

    (cx, cy), r = pts[0], 0.0
    for i, p in enumerate(pts):
        if not out(p, cx, cy, r):
            continue
        (cx, cy), r = p, 0.0
        for j in range(i):
            q = pts[j]
            if not out(q, cx, cy, r):
                continue
            cx, cy = 0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1])
            r = 0.5 * math.dist(p, q)
            for k in range(j):
                if out(pts[k], cx, cy, r):
                    cx, cy, r = _circle3(p, q, pts[k])
    return np.array([cx, cy]), r


def _capsule_for_axis(pts: FloatArray, axis: FloatArray) -> tuple[float, FloatArray, FloatArray]:
    """Least-volume capsule along ``axis`` (3,) containing ``pts`` (N, 3).

    Returns ``(volume, size (3,), T_mesh_geom (4, 4))``. The axis line passes through the centre of
    the points' minimum enclosing circle in the perpendicular plane; for a radius ``r`` the segment
    is the shortest keeping every point within ``r`` of it.
    """
    R = _frame_from_z(axis / np.linalg.norm(axis))
    local = pts @ R
    c2, r0 = _min_enclosing_circle(local[:, :2])
    t, rho2 = local[:, 2], np.sum((local[:, :2] - c2) ** 2, axis=1)

    def ends(r: FloatArray) -> tuple[FloatArray, FloatArray]:
        s = np.sqrt(np.maximum(np.asarray(r)[..., None] ** 2 - rho2, 0.0))
        return (t - s).max(axis=-1), (t + s).min(axis=-1)

    def volume(r: FloatArray) -> FloatArray:
        top, bottom = ends(r)
        return np.pi * r**2 * np.maximum(top - bottom, 0.0) + 4.0 / 3.0 * np.pi * r**3

    r0 = r0 * (1 + 1e-12) + 1e-15
    r_hi = float(np.hypot(r0, 0.5 * (t.max() - t.min()))) + r0 * 1e-9
    grid = np.linspace(r0, r_hi, 17)
    k = int(np.argmin(volume(grid)))
    best = minimize_scalar(lambda r: float(volume(np.asarray(r))), method="bounded",
                           bounds=(grid[max(k - 1, 0)], grid[min(k + 1, 16)]), options={"xatol": 1e-8 * r_hi})
    r = float(best.x) if best.fun < volume(grid[k]) else float(grid[k])
    top, bottom = (float(e) for e in ends(np.asarray(r)))
    half, mid = max(top - bottom, 0.0) / 2.0, (top + bottom) / 2.0
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, R @ np.array([c2[0], c2[1], mid])
    size = np.array([r, half, 0.0])
    return _volume("capsule", size), size, T


def _pca_axes(pts: FloatArray) -> FloatArray:
    """(3, 3) principal axes of ``pts`` as rows, largest variance first."""
    return np.linalg.svd(pts - pts.mean(axis=0), full_matrices=False)[2]


def _volume(kind: str, size: FloatArray) -> float:
    """m^3 of a capsule ``(r, half_length, 0)`` or a box ``(hx, hy, hz)``."""
    if kind == "capsule":
        return float(np.pi * size[0] ** 2 * 2.0 * size[1] + 4.0 / 3.0 * np.pi * size[0] ** 3)
    return float(8.0 * np.prod(size))


def _finish(kind: Kind, size: FloatArray, T: FloatArray, v: FloatArray, f: npt.NDArray[np.int64],
            samples: int, seed: int) -> FittedPrimitive:
    """Grow ``size`` until it contains every vertex (float round-off only), then score the fit."""
    grow = max(float(_signed_distance(kind, size, T, v).max()), 0.0) + 1e-12 * float(size.max())
    size = size + (np.array([grow, 0.0, 0.0]) if kind == "capsule" else grow)
    mean, worst = surface_error(kind, size, T, _sample_surface(v, f, samples, seed))
    return FittedPrimitive(kind, size, T, _volume(kind, size), mean, worst)


def fit_capsule(vertices: npt.ArrayLike, faces: npt.ArrayLike, *, samples: int = 2000,
                seed: int = 0) -> FittedPrimitive:
    """Least-volume capsule containing every vertex of the mesh (V, 3) / (F, 3), in the mesh frame."""
    v, f = _check_mesh(vertices, faces)
    pts = _hull_points(v)
    scale = np.abs(pts - pts.mean(axis=0)).max()
    pts_n = (pts - pts.mean(axis=0)) / scale  # well-conditioned volumes for Nelder–Mead
    starts = [_capsule_for_axis(pts_n, a) for a in _pca_axes(pts_n)]
    best = int(np.argmin([s[0] for s in starts]))
    u0 = starts[best][2][:3, 2]
    B = _frame_from_z(u0)

    def objective(ab: FloatArray) -> float:
        return _capsule_for_axis(pts_n, B @ np.array([ab[0], ab[1], 1.0]))[0]

    res = minimize(objective, np.zeros(2), method="Nelder-Mead",
                   options={"xatol": 1e-5, "fatol": 1e-8, "maxiter": 300,
                            "initial_simplex": np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]])})
    axis = B @ np.array([res.x[0], res.x[1], 1.0]) if res.fun < starts[best][0] else u0
    _, size, T = _capsule_for_axis(pts, axis)  # re-solve in metres on the mesh's own points
    return _finish("capsule", size, T, v, f, samples, seed)


def fit_box(vertices: npt.ArrayLike, faces: npt.ArrayLike, *, samples: int = 2000,
            seed: int = 0) -> FittedPrimitive:
    """Minimum-volume oriented bounding box of the mesh (V, 3) / (F, 3), in the mesh frame."""
    import trimesh.bounds  # deferred like sparsedff.hand.geometry: trimesh is slow to import

    v, f = _check_mesh(vertices, faces)
    pts = _hull_points(v)
    to_origin, _ = trimesh.bounds.oriented_bounds(pts)
    R = to_origin[:3, :3].T.copy()  # to_origin is rigid: its inverse rotation is the transpose
    if np.linalg.det(R) < 0:
        R[:, 0] = -R[:, 0]
    local = pts @ R
    lo, hi = local.min(axis=0), local.max(axis=0)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, R @ (0.5 * (lo + hi))
    return _finish("box", 0.5 * (hi - lo), T, v, f, samples, seed)


def fit_primitive(vertices: npt.ArrayLike, faces: npt.ArrayLike, kinds: Sequence[str] = KINDS, *,
                  samples: int = 2000, seed: int = 0) -> FittedPrimitive:
    """The least-volume primitive among ``kinds`` containing the mesh (V, 3) / (F, 3)."""
    fitters = {"capsule": fit_capsule, "box": fit_box}
    if not kinds or any(k not in fitters for k in kinds):
        raise ValueError(f"kinds must be a non-empty subset of {KINDS}, got {tuple(kinds)}")
    fits = [fitters[k](vertices, faces, samples=samples, seed=seed) for k in dict.fromkeys(kinds)]
    return min(fits, key=lambda p: p.volume)
