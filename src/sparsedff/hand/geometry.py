"""A hand's geometry fixed in its link frames: the collision primitives, triangle meshes and
points (query points, keypoints), and the tessellation and keypoints of primitives.

The hand's reader (:mod:`sparsedff.hand.mjcf`) makes them from a compiled model; the kinematics
(:class:`~sparsedff.hand.model.HandModel`) places them with link poses ``T_world_link``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from sparsedff.transforms import transform_points, transform_points_np

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Collision primitive types; a primitive's ``types`` code is its index in this tuple.
PRIMITIVE_TYPES: tuple[str, ...] = ("sphere", "capsule", "ellipsoid", "cylinder", "box")


@dataclass(frozen=True)
class CollisionPrimitives:
    """The hand's collision geometry as ``P`` analytic primitives fixed in link frames.

    Sizes follow MuJoCo's ``geom_size``: sphere ``(r, -, -)``; capsule and cylinder
    ``(r, half_length, -)`` along the geom's z axis; ellipsoid ``(a, b, c)`` semi-axes; box
    ``(hx, hy, hz)`` half extents. Unused entries are 0.

    Attributes:
        names: (P,) MJCF geom names.
        types: (P,) int64 codes into :data:`PRIMITIVE_TYPES`.
        links: (P,) int64 link index of each primitive.
        sizes: (P, 3) float64, metres.
        T_link_geom: (P, 4, 4) float64 pose of each primitive in its link frame.
        half_extents: (P, 3) float64 half extents of each primitive's box in its own frame
            (a capsule's is ``(r, r, half_length + r)``), for culling distance queries.
    """

    names: tuple[str, ...]
    types: IntArray
    links: IntArray
    sizes: FloatArray
    T_link_geom: FloatArray
    half_extents: FloatArray

    def __len__(self) -> int:
        return len(self.names)

    def posed(self, T_world_link: torch.Tensor) -> PosedPrimitives:
        """Place the primitives with link poses ``(B, L, 4, 4)`` → :class:`PosedPrimitives`."""
        T_lg = torch.as_tensor(
            self.T_link_geom, dtype=T_world_link.dtype, device=T_world_link.device
        )
        index = torch.as_tensor(self.links, device=T_world_link.device)
        return PosedPrimitives(self, T_world_link.index_select(1, index) @ T_lg)


@dataclass(frozen=True)
class PosedPrimitives:
    """Collision primitives at a batch of hand poses.

    Attributes:
        primitives: what the primitives are (types, sizes).
        T_world_geom: (B, P, 4, 4) world pose of each primitive.
    """

    primitives: CollisionPrimitives
    T_world_geom: torch.Tensor


@dataclass(frozen=True)
class LinkMesh:
    """A triangle mesh fixed in a link frame (a visual mesh or a tessellated primitive).

    Attributes:
        name: the MJCF geom it comes from.
        link: link index.
        vertices: (V, 3) float64, metres, link frame.
        faces: (F, 3) int64 vertex indices.
    """

    name: str
    link: int
    vertices: FloatArray
    faces: IntArray


@dataclass(frozen=True)
class LinkPoints:
    """Points fixed in link frames (query points, keypoints).

    Attributes:
        links: (K,) int64 link index of each point.
        local: (K, 3) float64 coordinates in the point's link frame, metres.
    """

    links: IntArray
    local: FloatArray

    def __len__(self) -> int:
        return int(self.links.shape[0])

    def points_world(self, T_world_link: torch.Tensor) -> torch.Tensor:
        """Link poses ``(B, L, 4, 4)`` → world points ``(B, K, 3)``; differentiable."""
        index = torch.as_tensor(self.links, device=T_world_link.device)
        local = torch.as_tensor(self.local, dtype=T_world_link.dtype, device=T_world_link.device)
        return transform_points(T_world_link.index_select(1, index), local)


# ---------------------------------------------------------------------- primitive helpers


def half_extents(kind: str, size: FloatArray) -> FloatArray:
    """Half extents of a primitive's bounding box in its own frame (MuJoCo sizes)."""
    r, h = float(size[0]), float(size[1])
    if kind == "sphere":
        return np.array([r, r, r])
    if kind == "capsule":
        return np.array([r, r, h + r])
    if kind == "cylinder":
        return np.array([r, r, h])
    return np.asarray(size[:3], dtype=np.float64).copy()


def tessellate(kind: str, size: FloatArray) -> tuple[FloatArray, IntArray]:
    """A primitive (MuJoCo sizes) as a triangle mesh in the geom frame."""
    import trimesh.creation

    if kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=float(size[0]))
    elif kind == "ellipsoid":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
        mesh.apply_scale(size[:3])
    elif kind == "capsule":
        mesh = trimesh.creation.capsule(
            height=2.0 * float(size[1]), radius=float(size[0]), count=[24, 24]
        )
    elif kind == "cylinder":
        mesh = trimesh.creation.cylinder(
            radius=float(size[0]), height=2.0 * float(size[1]), sections=32
        )
    else:
        mesh = trimesh.creation.box(extents=2.0 * size[:3])
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def primitive_mesh(prims: CollisionPrimitives, i: int) -> LinkMesh:
    """Primitive ``i`` of ``prims`` tessellated, as a link-frame mesh."""
    vertices, faces = tessellate(PRIMITIVE_TYPES[int(prims.types[i])], prims.sizes[i])
    vertices = transform_points_np(prims.T_link_geom[i], vertices)
    return LinkMesh(prims.names[i], int(prims.links[i]), vertices, faces)


def _segment(half: float, spacing: float) -> FloatArray:
    """Points along [-half, half] at most ``spacing`` apart, ends included (one point if half = 0)."""
    if half <= 1e-9:
        return np.zeros(1)
    return np.linspace(-half, half, int(math.ceil(2.0 * half / spacing)) + 1)


def _core(kind: str, size: FloatArray, spacing: float) -> tuple[FloatArray, float]:
    """One primitive's core points in its geom frame and the radius around them (MuJoCo sizes)."""
    if kind in ("capsule", "cylinder"):
        z = _segment(float(size[1]), spacing)
        return np.stack([np.zeros_like(z), np.zeros_like(z), z], -1), float(size[0])
    if kind == "sphere":
        return np.zeros((1, 3)), float(size[0])
    if kind == "ellipsoid":
        along = _segment(float(size.max() - size.min()), spacing)
        pts = np.zeros((len(along), 3))
        pts[:, int(np.argmax(size))] = along
        return pts, float(size.min())
    inset = size - size.min()
    axes = np.meshgrid(*(_segment(float(h), spacing) for h in inset), indexing="ij")
    return np.stack([a.ravel() for a in axes], -1), float(size[:3].min())


def primitive_keypoints(prims: CollisionPrimitives, spacing: float) -> LinkPoints:
    """Keypoints on each primitive's core (its medial axis or plane), in link frames.

    Capsules and cylinders: points along the axis segment; spheres: the centre; ellipsoids: the
    longest axis shrunk by the shortest semi-axis; boxes: a grid on the box shrunk by its
    smallest half extent (a box then acts like a rounded slab of that thickness).
    """
    links, local = [], []
    for i in range(len(prims)):
        pts, _ = _core(PRIMITIVE_TYPES[int(prims.types[i])], prims.sizes[i], spacing)
        links.append(np.full(len(pts), prims.links[i], dtype=np.int64))
        local.append(transform_points_np(prims.T_link_geom[i], pts))
    if not links:
        return LinkPoints(np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    return LinkPoints(np.concatenate(links), np.concatenate(local))


def primitive_keypoint_radii(prims: CollisionPrimitives, spacing: float) -> FloatArray:
    """(K,) the radius of the primitive around each of :func:`primitive_keypoints`' points, metres
    (capsule, cylinder, sphere: its radius; ellipsoid: its shortest semi-axis; box: its smallest
    half extent), in the same order."""
    radii = [np.full(len(pts), r) for pts, r in
             (_core(PRIMITIVE_TYPES[int(prims.types[i])], prims.sizes[i], spacing) for i in range(len(prims)))]
    return np.concatenate(radii) if radii else np.zeros(0)
