"""Mesh and collision-shape building blocks shared by every procedural object family.

Everything here works in one frame chosen by the caller (a body frame), metres, +z up.
Rotations are (3, 3) matrices acting on column vectors (``p_out = R @ p + t``); quaternions
are ``(w, x, y, z)`` as :class:`~sparsedff.sim.assets.CollisionShape` expects; both come from
:mod:`sparsedff.transforms`.

The workhorse is :class:`Lathe`, a surface of revolution of an (r, z) profile polyline around
the local z axis, followed by a scale, a rotation and a translation. Bowls, mugs, the drill body,
the stand and every ellipsoid or capsule of the plush toys are lathes, so one mesh routine with
one UV convention (u = angle / 2π, v = normalised position along the profile) serves them all,
and :meth:`Lathe.texels` returns the 3-D point under every texel so that decals (eyes, a painted
face) can be painted in 3-D without UV distortion.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from math import comb

import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull

from sparsedff.sim.assets import CollisionShape, FloatArray, IntArray, UInt8Array, VisualPart
from sparsedff.transforms import matrix_to_quat_np, rotation_between_np

_EPS = 1e-9


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh with optional per-vertex texture coordinates.

    Attributes:
        vertices: (V, 3) float64 positions.
        faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside.
        uv: (V, 2) float64 texture coordinates in [0, 1], or ``None``.
    """

    vertices: FloatArray
    faces: IntArray
    uv: FloatArray | None = None

    def transformed(self, rotation: FloatArray, translation: Sequence[float]) -> Mesh:
        """Apply ``p ↦ rotation @ p + translation``; (3, 3) proper rotation, (3,) offset."""
        moved = self.vertices @ np.asarray(rotation, dtype=np.float64).T
        return Mesh(moved + np.asarray(translation, dtype=np.float64), self.faces, self.uv)

    def select(self, face_mask: npt.NDArray[np.bool_]) -> Mesh:
        """The faces where ``face_mask`` (F,) is true, with unused vertices dropped."""
        faces = self.faces[face_mask]
        used, inverse = np.unique(faces, return_inverse=True)
        uv = None if self.uv is None else self.uv[used]
        return Mesh(self.vertices[used], inverse.reshape(-1, 3).astype(np.int64), uv)

    def signed_volume(self) -> float:
        """Enclosed volume, m³; positive when a closed mesh's faces point outward."""
        tri = self.vertices[self.faces]
        return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)

    def flipped(self) -> Mesh:
        """The same surface with every face's winding reversed."""
        return Mesh(self.vertices, self.faces[:, ::-1].copy(), self.uv)

    @staticmethod
    def concat(meshes: Sequence[Mesh]) -> Mesh:
        """One mesh holding all of ``meshes`` (all textured or all untextured)."""
        if not meshes:
            raise ValueError("nothing to concatenate")
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        faces = np.concatenate([m.faces + o for m, o in zip(meshes, offsets, strict=True)])
        vertices = np.concatenate([m.vertices for m in meshes])
        textured = [m.uv is not None for m in meshes]
        if any(textured) and not all(textured):
            raise ValueError("cannot mix textured and untextured meshes")
        uv = np.concatenate([m.uv for m in meshes if m.uv is not None]) if all(textured) else None
        return Mesh(vertices, faces.astype(np.int64), uv)


def arc_length_parameter(points: FloatArray) -> FloatArray:
    """(N,) cumulative arc length of an (N, D) polyline, normalised to [0, 1]."""
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    if np.any(steps < _EPS):
        raise ValueError("polyline has repeated points")
    s = np.concatenate([[0.0], np.cumsum(steps)])
    return s / s[-1]


@dataclass(frozen=True)
class Lathe:
    """A surface of revolution: the (r, z) ``profile`` swept around the local z axis.

    The local point at angle θ and profile index j is ``(r_j cos θ, r_j sin θ, z_j)``; it is
    scaled per axis by ``scale``, rotated by ``rotation`` and offset by ``translation``.
    Profile ends with r = 0 are poles (closed by triangle fans). Traverse the profile with the
    material on the left of the direction of travel in the (r, z) half-plane (r to the right,
    z up; e.g. from the bottom pole outward, then up): the triangles then face outward, and a
    profile from the axis at the bottom to the axis at the top bounds a closed solid.

    Attributes:
        profile: (N, 2) (r, z) points, r ≥ 0, no repeats, local frame.
        v: (N,) texture coordinate of each profile point (default: arc length in [0, 1]).
        scale: (3,) positive per-axis scale applied before the rotation.
        rotation: (3, 3) rotation.
        translation: (3,) offset.
    """

    profile: FloatArray
    v: FloatArray | None = None
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    rotation: FloatArray = field(default_factory=lambda: np.eye(3))
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def profile_v(self) -> FloatArray:
        """(N,) texture v of every profile point."""
        if self.v is not None:
            return np.asarray(self.v, dtype=np.float64)
        return arc_length_parameter(np.asarray(self.profile, dtype=np.float64))

    def _place(self, local: FloatArray) -> FloatArray:
        scaled = local * np.asarray(self.scale, dtype=np.float64)
        return scaled @ np.asarray(self.rotation).T + np.asarray(self.translation)

    def mesh(self, segments: int) -> Mesh:
        """The swept surface with ``segments`` steps around the axis; seam at θ = 0 duplicated."""
        profile = np.asarray(self.profile, dtype=np.float64)
        n = len(profile)
        theta = np.linspace(0.0, 2.0 * np.pi, segments + 1)
        r = profile[:, 0][:, None]
        z = np.broadcast_to(profile[:, 1][:, None], (n, segments + 1))
        local = np.stack([r * np.cos(theta), r * np.sin(theta), z], axis=-1)
        u = np.broadcast_to(np.arange(segments + 1) / segments, (n, segments + 1)).copy()
        pole = profile[:, 0] < _EPS
        u[pole, :segments] += 0.5 / segments
        v = np.broadcast_to(self.profile_v()[:, None], (n, segments + 1))
        index = np.arange(n * (segments + 1)).reshape(n, segments + 1)
        a, b = index[:-1, :-1], index[:-1, 1:]
        c, d = index[1:, 1:], index[1:, :-1]
        first = np.stack([a, b, c], axis=-1)
        second = np.stack([a, c, d], axis=-1)
        keep_first = np.broadcast_to(~pole[:-1, None], a.shape)
        keep_second = np.broadcast_to(~pole[1:, None], a.shape)
        faces = np.concatenate([first[keep_first], second[keep_second]])
        rows = np.concatenate([np.nonzero(keep_first)[0], np.nonzero(keep_second)[0]])
        order = np.argsort(rows, kind="stable")
        vertices = self._place(local.reshape(-1, 3))
        uv = np.stack([u.reshape(-1), v.reshape(-1)], axis=-1)
        return Mesh(vertices, faces[order].astype(np.int64), np.clip(uv, 0.0, 1.0))

    def face_rows(self, segments: int) -> IntArray:
        """(F,) profile segment index j (between points j and j + 1) of every face of mesh()."""
        pole = np.asarray(self.profile)[:, 0] < _EPS
        counts = np.where(pole[:-1] | pole[1:], 1, 2) * segments
        return np.repeat(np.arange(len(pole) - 1), counts).astype(np.int64)

    def point(self, theta: FloatArray, v: FloatArray) -> FloatArray:
        """Surface points (..., 3) at angles ``theta`` (...) and texture coordinates ``v`` (...)."""
        profile = np.asarray(self.profile, dtype=np.float64)
        pv = self.profile_v()
        r = np.interp(v, pv, profile[:, 0])
        z = np.interp(v, pv, profile[:, 1])
        local = np.stack([r * np.cos(theta), r * np.sin(theta), z], axis=-1)
        return self._place(local)

    def texels(self, height: int, width: int) -> FloatArray:
        """(H, W, 3) surface point under the centre of every texel of an (H, W) texture.

        Row 0 of the texture is v = 1 (top), as :class:`~sparsedff.sim.assets.VisualPart` says.
        """
        u = (np.arange(width) + 0.5) / width
        v = 1.0 - (np.arange(height) + 0.5) / height
        theta, vv = np.meshgrid(2.0 * np.pi * u, v)
        return self.point(theta, vv)


def ellipsoid_profile(rows: int) -> FloatArray:
    """(rows + 1, 2) unit semicircle from the south pole to the north pole, (r, z)."""
    phi = np.linspace(0.0, np.pi, rows + 1)
    profile = np.stack([np.sin(phi), -np.cos(phi)], axis=-1)
    profile[[0, -1], 0] = 0.0
    return profile


def ellipsoid(centre: Sequence[float], semi_axes: Sequence[float],
              rotation: FloatArray | None = None, rows: int = 14) -> Lathe:
    """A closed ellipsoid lathe; semi-axes (3,) along the rotated local x, y, z (pole axis z)."""
    return Lathe(ellipsoid_profile(rows), scale=tuple(float(s) for s in semi_axes),
                 rotation=np.eye(3) if rotation is None else np.asarray(rotation),
                 translation=tuple(float(c) for c in centre))


def capsule_profile(radius: float, length: float, cap_rows: int = 6) -> FloatArray:
    """(2·cap_rows + 2, 2) (r, z) profile of a capsule along z centred at 0; ``length`` between
    the hemisphere centres."""
    phi = np.linspace(0.0, 0.5 * np.pi, cap_rows + 1)
    bottom = np.stack([radius * np.sin(phi), -0.5 * length - radius * np.cos(phi)], axis=-1)
    top = np.stack([radius * np.cos(phi), 0.5 * length + radius * np.sin(phi)], axis=-1)
    profile = np.concatenate([bottom, top])
    profile[[0, -1], 0] = 0.0
    return profile


def capsule(start: Sequence[float], end: Sequence[float], radius: float,
            cap_rows: int = 6) -> Lathe:
    """A closed capsule lathe between hemisphere centres ``start`` and ``end`` (3,)."""
    a = np.asarray(start, dtype=np.float64)
    b = np.asarray(end, dtype=np.float64)
    length = float(np.linalg.norm(b - a))
    return Lathe(capsule_profile(radius, length, cap_rows),
                 rotation=rotation_between_np((0, 0, 1), b - a),
                 translation=tuple(float(x) for x in 0.5 * (a + b)))


def box_face_mesh(corner: Sequence[float], u_edge: Sequence[float], v_edge: Sequence[float],
                  uv_rect: tuple[float, float, float, float], cuts: int = 1) -> Mesh:
    """A flat rectangle ``corner + s·u_edge + t·v_edge`` (s, t ∈ [0, 1]), faces along
    ``u_edge × v_edge``, split into ``cuts × cuts`` quads; uv spans ``uv_rect`` =
    (u0, v0, u1, v1)."""
    s = np.linspace(0.0, 1.0, cuts + 1)
    ss, tt = np.meshgrid(s, s)
    vertices = (np.asarray(corner, dtype=np.float64) + ss.reshape(-1, 1) * np.asarray(u_edge)
                + tt.reshape(-1, 1) * np.asarray(v_edge))
    u0, v0, u1, v1 = uv_rect
    uv = np.stack([u0 + (u1 - u0) * ss.reshape(-1), v0 + (v1 - v0) * tt.reshape(-1)], axis=-1)
    index = np.arange((cuts + 1) ** 2).reshape(cuts + 1, cuts + 1)
    a, b = index[:-1, :-1], index[:-1, 1:]
    c, d = index[1:, 1:], index[1:, :-1]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                            np.stack([a, c, d], -1).reshape(-1, 3)])
    return Mesh(vertices, faces.astype(np.int64), uv)


def cuboid_faces(centre: Sequence[float], size: Sequence[float],
                 cuts: int = 1) -> dict[str, Mesh]:
    """The six outward faces of an axis-aligned box, keyed ``+x, -x, +y, -y, +z, -z``.

    ``centre`` (3,) and full extents ``size`` (3,). Each face's uv spans [0, 1]² and reads
    upright from outside: on the four side faces u runs to the viewer's right and v up (+z);
    on ``+z`` u runs along +x and v along +y, on ``-z`` u along +x and v along −y.
    """
    c = np.asarray(centre, dtype=np.float64)
    h = 0.5 * np.asarray(size, dtype=np.float64)
    ex, ey, ez = np.diag(2.0 * h)
    lo = c - h
    full = (0.0, 0.0, 1.0, 1.0)
    return {
        "-y": box_face_mesh(lo, ex, ez, full, cuts),
        "+y": box_face_mesh(lo + ex + ey, -ex, ez, full, cuts),
        "+x": box_face_mesh(lo + ex, ey, ez, full, cuts),
        "-x": box_face_mesh(lo + ey, -ey, ez, full, cuts),
        "+z": box_face_mesh(lo + ez, ex, ey, full, cuts),
        "-z": box_face_mesh(lo + ey, ex, -ey, full, cuts),
    }


def tube(path: FloatArray, radii: tuple[float, float], binormal: Sequence[float],
         sides: int = 16) -> Mesh:
    """A closed tube with an elliptic section swept along ``path`` (N, 3), capped at both ends.

    The section has semi-axis ``radii[0]`` in the path's plane (normal to the path and to
    ``binormal``) and ``radii[1]`` along ``binormal`` (3,), which must not be parallel to the
    path. uv: u along the path, v around the section. Faces point outward.
    """
    p = np.asarray(path, dtype=np.float64)
    tangent = np.gradient(p, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    b = np.asarray(binormal, dtype=np.float64)
    normal = np.cross(b, tangent)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    side = np.cross(tangent, normal)
    phi = np.linspace(0.0, 2.0 * np.pi, sides + 1)
    ring = (p[:, None, :] + radii[0] * np.cos(phi)[None, :, None] * normal[:, None, :]
            + radii[1] * np.sin(phi)[None, :, None] * side[:, None, :])
    n = len(p)
    u = np.broadcast_to(np.linspace(0.02, 0.98, n)[:, None], (n, sides + 1))
    v = np.broadcast_to(phi[None, :] / (2.0 * np.pi), (n, sides + 1))
    index = np.arange(n * (sides + 1)).reshape(n, sides + 1)
    a, bb = index[:-1, :-1], index[1:, :-1]
    c, d = index[1:, 1:], index[:-1, 1:]
    faces = [np.stack([a, bb, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    vertices = [ring.reshape(-1, 3)]
    uvs = [np.stack([u.reshape(-1), v.reshape(-1)], -1)]
    base = n * (sides + 1)
    for k, end in ((0, 0), (1, n - 1)):
        vertices.append(p[end][None])
        uvs.append(np.array([[0.0 if k == 0 else 1.0, 0.5]]))
        centre = base + k
        rim = index[end]
        fan = np.stack([np.full(sides, centre), rim[:-1], rim[1:]], -1)
        faces.append(fan if k == 0 else fan[:, ::-1])
    mesh = Mesh(np.concatenate(vertices), np.concatenate(faces).astype(np.int64),
                np.clip(np.concatenate(uvs), 0.0, 1.0))
    return mesh if mesh.signed_volume() > 0 else mesh.flipped()


def bezier(control: FloatArray, samples: int) -> FloatArray:
    """(samples, D) points of the Bézier curve with (K, D) ``control`` points."""
    ctrl = np.asarray(control, dtype=np.float64)
    t = np.linspace(0.0, 1.0, samples)[:, None]
    k = len(ctrl) - 1
    weights = np.concatenate([comb(k, i) * t**i * (1 - t) ** (k - i) for i in range(k + 1)], axis=1)
    return weights @ ctrl


def hull_shape(points: FloatArray) -> CollisionShape:
    """A mesh collision shape whose convex hull is that of ``points`` (M ≥ 4, 3)."""
    pts = np.asarray(points, dtype=np.float64)
    hull = ConvexHull(pts)
    return CollisionShape("mesh", vertices=np.ascontiguousarray(pts[hull.vertices]))


def capsule_shape(start: Sequence[float], end: Sequence[float], radius: float) -> CollisionShape:
    """A capsule collision shape between hemisphere centres ``start`` and ``end`` (3,)."""
    a = np.asarray(start, dtype=np.float64)
    b = np.asarray(end, dtype=np.float64)
    half = 0.5 * float(np.linalg.norm(b - a))
    quat = matrix_to_quat_np(rotation_between_np((0, 0, 1), b - a), trace_first=True)
    return CollisionShape("capsule", (radius, half), tuple(float(x) for x in 0.5 * (a + b)), tuple(quat.tolist()))


def box_shape(centre: Sequence[float], size: Sequence[float],
              rotation: FloatArray | None = None) -> CollisionShape:
    """A box collision shape of full extents ``size`` (3,) at ``centre`` (3,)."""
    quat = (1.0, 0.0, 0.0, 0.0)
    if rotation is not None:
        quat = tuple(matrix_to_quat_np(rotation, trace_first=True).tolist())
    return CollisionShape("box", tuple(0.5 * float(s) for s in size),
                          tuple(float(c) for c in centre), quat)


def ellipsoid_shape(centre: Sequence[float], semi_axes: Sequence[float],
                    rotation: FloatArray | None = None) -> CollisionShape:
    """An ellipsoid collision shape; ``semi_axes`` (3,) along the rotated x, y, z."""
    quat = (1.0, 0.0, 0.0, 0.0)
    if rotation is not None:
        quat = tuple(matrix_to_quat_np(rotation, trace_first=True).tolist())
    return CollisionShape("ellipsoid", tuple(float(s) for s in semi_axes),
                          tuple(float(c) for c in centre), quat)


def lathe_sector_pieces(bands: Sequence[FloatArray], sectors: int) -> list[CollisionShape]:
    """Convex pieces of a thick shell of revolution about z, for collision.

    Each band is an (M, 2) set of (r, z) points spanning a stretch of the wall (both of its
    surfaces). It is cut into ``sectors`` angular sectors; a piece is the hull of the band's
    points revolved to the sector's two edge angles and its middle angle (so the outer bulge
    is covered).
    """
    pieces = []
    edges = np.linspace(0.0, 2.0 * np.pi, sectors + 1)
    for band in bands:
        r = np.asarray(band)[:, 0][:, None]
        z = np.broadcast_to(np.asarray(band)[:, 1][:, None], (len(band), 3))
        for i in range(sectors):
            angles = np.array([edges[i], 0.5 * (edges[i] + edges[i + 1]), edges[i + 1]])
            pts = np.stack([r * np.cos(angles), r * np.sin(angles), z], axis=-1)
            pieces.append(hull_shape(pts.reshape(-1, 3)))
    return pieces


def disc_hull(profile: FloatArray, sectors: int = 24) -> CollisionShape:
    """The convex hull of the (K, 2) (r, z) points revolved at ``sectors`` angles."""
    angles = np.linspace(0.0, 2.0 * np.pi, sectors, endpoint=False)
    r = np.asarray(profile)[:, 0][:, None]
    z = np.broadcast_to(np.asarray(profile)[:, 1][:, None], (len(profile), sectors))
    pts = np.stack([r * np.cos(angles), r * np.sin(angles), z], axis=-1).reshape(-1, 3)
    keep = np.unique(np.round(pts, 9), axis=0)
    return hull_shape(keep)


def visual(label: str, mesh: Mesh, texture: UInt8Array | None,
           rgba: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)) -> VisualPart:
    """A :class:`VisualPart` from a mesh; the uv is dropped when there is no texture."""
    uv = mesh.uv if texture is not None else None
    return VisualPart(label, np.ascontiguousarray(mesh.vertices),
                      np.ascontiguousarray(mesh.faces, dtype=np.int64),
                      None if uv is None else np.ascontiguousarray(uv), texture, rgba)


def shifted_shape(shape: CollisionShape, offset: Sequence[float]) -> CollisionShape:
    """``shape`` translated by ``offset`` (3,) in its body frame (a mesh shape moves its
    vertices, any other shape its position)."""
    d = np.asarray(offset, dtype=np.float64)
    if shape.vertices is not None:
        return CollisionShape(shape.kind, shape.size, shape.pos, shape.quat, shape.vertices + d)
    pos = tuple(float(p) for p in np.asarray(shape.pos) + d)
    return CollisionShape(shape.kind, shape.size, pos, shape.quat)  # type: ignore[arg-type]


def shifted_visual(part: VisualPart, offset: Sequence[float]) -> VisualPart:
    """``part`` translated by ``offset`` (3,) in its body frame."""
    return VisualPart(part.label, part.vertices + np.asarray(offset, dtype=np.float64), part.faces,
                      part.uv, part.texture, part.rgba)


def atlas_uv(mesh: Mesh, slot: int, slots: int) -> Mesh:
    """Squeeze ``mesh``'s u into column ``slot`` of ``slots`` side-by-side texture tiles."""
    if mesh.uv is None:
        raise ValueError("mesh has no uv")
    uv = mesh.uv.copy()
    uv[:, 0] = (slot + uv[:, 0]) / slots
    return Mesh(mesh.vertices, mesh.faces, uv)


def smooth_vertex_normals(vertices: FloatArray, faces: IntArray,
                          tolerance: float = 1e-7) -> FloatArray:
    """(V, 3) unit vertex normals, area-weighted over every face touching the vertex's
    position, so that vertices duplicated along texture seams and at lathe poles share one
    normal (renderers otherwise shade a crease there).

    ``vertices`` (V, 3), ``faces`` (F, 3) counter-clockwise from outside; positions closer than
    ``tolerance`` (m) count as one.
    """
    keys = np.round(np.asarray(vertices) / tolerance).astype(np.int64)
    _, group = np.unique(keys, axis=0, return_inverse=True)
    group = group.reshape(-1)
    tri = np.asarray(vertices)[faces]
    face_normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    summed = np.zeros((int(group.max()) + 1, 3))
    for corner in range(3):
        np.add.at(summed, group[faces[:, corner]], face_normal)
    normals = summed[group]
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.where(length > 0, length, 1.0)
