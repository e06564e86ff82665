"""Simulator-independent description of a tabletop object.

An :class:`ObjectAsset` is a small tree of rigid bodies. Each body carries textured visual
triangle meshes, one per semantic part (:data:`PART_VOCABULARY`), and convex collision shapes.
The MuJoCo scene builder (:mod:`sparsedff.sim.builder`) turns it into MJCF elements; the object
library (:mod:`sparsedff.sim.objects`) and the mesh loader produce it. Nothing here imports MuJoCo.

Frames: every body's pose is given in its parent's frame (the root body's in the object frame);
visual vertices and collision shapes are in their body's frame. Metres, radians, quaternions
are ``(w, x, y, z)``. The object frame has +z up, and the object rests on the table with its
lowest point near z = 0 when placed with the identity pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

#: Semantic part labels shared across instances of a category (evaluation only). Index 0 is
#: the background (table, clutter, nothing); label images store ``PART_VOCABULARY.index(name)``.
PART_VOCABULARY: tuple[str, ...] = (
    "background",
    # boxes
    "top",
    "bottom",
    "large_face",
    "narrow_side",
    # bowls, mugs and barrels (their "bottom" is the shared label above)
    "rim",
    "inner_wall",
    "outer_wall",
    "handle",
    # drill ("handle" above is the pistol grip)
    "body",
    "chuck",
    "battery",
    # toys ("body" above is the torso)
    "head",
    "ears",
    "nose",
    "arms",
    "legs",
    "tail",
    # decorations (catbowl face, stand of the floating mug) and unlabelled mesh files
    "face",
    "stand",
    "object",
)

#: Category of each object family, used to decide which labels are comparable.
Category = Literal["box", "bowl", "mug", "drill", "toy", "mesh", "clutter"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
UInt8Array = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class VisualPart:
    """A textured triangle mesh in its body's frame that renders one semantic part.

    Attributes:
        label: a name from :data:`PART_VOCABULARY`.
        vertices: (V, 3) float64 vertex positions, metres, body frame.
        faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside.
        uv: (V, 2) float64 texture coordinates in [0, 1], or ``None`` for a flat colour.
        texture: (H, W, 3) uint8 RGB image, row 0 at the top (v = 1), or ``None``.
        rgba: (4,) base colour, multiplied with the texture when there is one.
    """

    label: str
    vertices: FloatArray
    faces: IntArray
    uv: FloatArray | None = None
    texture: UInt8Array | None = None
    rgba: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        if self.label not in PART_VOCABULARY:
            raise ValueError(f"unknown part label {self.label!r}")
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError("vertices must be (V, 3)")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise ValueError("faces must be a non-empty (F, 3) array")
        if (self.uv is None) != (self.texture is None):
            raise ValueError("uv and texture go together")
        if self.uv is not None and self.uv.shape != (len(self.vertices), 2):
            raise ValueError("uv must be (V, 2)")


@dataclass(frozen=True)
class CollisionShape:
    """A convex collision shape in its body's frame.

    ``kind`` and ``size`` follow MuJoCo's geom conventions: box half-extents (3,), sphere
    radius (1,), capsule and cylinder radius and half-length along local z (2,), ellipsoid
    semi-axes (3,). ``kind == "mesh"`` uses ``vertices`` (M, 3), whose convex hull collides.
    """

    kind: Literal["box", "sphere", "capsule", "cylinder", "ellipsoid", "mesh"]
    size: tuple[float, ...] = ()
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    vertices: FloatArray | None = None

    def __post_init__(self) -> None:
        expected = {"box": 3, "sphere": 1, "capsule": 2, "cylinder": 2, "ellipsoid": 3, "mesh": 0}
        if len(self.size) != expected[self.kind]:
            raise ValueError(f"{self.kind} needs {expected[self.kind]} size values")
        if self.kind == "mesh" and (self.vertices is None or len(self.vertices) < 4):
            raise ValueError("a mesh collision shape needs at least 4 vertices")


@dataclass(frozen=True)
class JointSpec:
    """A soft joint between a body and its parent (articulated plush toys).

    Hinge axes are in the child body's frame; the joint sits at the child body's origin.
    ``stiffness`` (N·m/rad) pulls each hinge back to its spring reference, which the
    articulation draw sets, so a drawn pose holds while the toy settles.
    """

    axes: tuple[tuple[float, float, float], ...]
    range_rad: tuple[float, float]
    stiffness: float = 0.5
    damping: float = 0.05


@dataclass(frozen=True)
class BodySpec:
    """One rigid body of an object.

    Attributes:
        name: unique within the object.
        parent: name of the parent body, or ``None`` for the root (which gets a free joint).
        pos, quat: pose in the parent's frame (the root's in the object frame).
        mass: kg; distributed over the collision shapes by MuJoCo.
        visuals: what it looks like, one mesh per semantic part.
        collisions: what it collides with (convex pieces).
        joint: how it moves relative to its parent (``None`` for the root).
    """

    name: str
    parent: str | None
    mass: float
    visuals: tuple[VisualPart, ...]
    collisions: tuple[CollisionShape, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    joint: JointSpec | None = None


@dataclass(frozen=True)
class BodyRegion:
    """A named body part that a touch (paper §4.2: head caressing, butt patting) aims at.

    A surface point belongs to the region when it lies on one of ``bodies`` (all bodies when
    ``None``) and, if ``radius`` is set, within ``radius`` of ``centre``, a point in the frame
    of body ``frame`` (the root's by default). The head of a toy is its ``head`` body; its rear
    is a ball around the back of the torso, whatever body (torso, tail, legs) is there.

    Attributes:
        name: the part's name (``head``, ``rear``).
        bodies: body names, or ``None`` for every body.
        frame: the body whose frame ``centre`` is in (``None``: the root).
        centre: (3,) ball centre, metres, in ``frame``'s frame.
        radius: ball radius, metres (``None``: no ball, the whole of ``bodies``).
    """

    name: str
    bodies: tuple[str, ...] | None = None
    frame: str | None = None
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float | None = None

    def __post_init__(self) -> None:
        if self.bodies is None and self.radius is None:
            raise ValueError(f"region {self.name!r}: give its bodies, a ball radius, or both")
        if self.radius is not None and not self.radius > 0:
            raise ValueError(f"region {self.name!r}: the radius must be positive")


@dataclass(frozen=True)
class ObjectAsset:
    """A whole object: a tree of bodies, the root first.

    Attributes:
        name: library name or mesh file stem.
        category: object family; part labels are comparable within a category.
        bodies: root first, every parent before its children.
        friction: MuJoCo (sliding, torsional, rolling) friction of every collision shape.
        regions: named body parts for touch tasks (:class:`BodyRegion`), by name.
    """

    name: str
    category: Category
    bodies: tuple[BodySpec, ...] = field(default_factory=tuple)
    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001)
    regions: tuple[BodyRegion, ...] = ()

    def __post_init__(self) -> None:
        if not self.bodies or self.bodies[0].parent is not None:
            raise ValueError("the first body must be the root (parent None)")
        seen: set[str] = set()
        for body in self.bodies:
            if body.name in seen:
                raise ValueError(f"duplicate body {body.name!r}")
            if body.parent is not None and body.parent not in seen:
                raise ValueError(f"body {body.name!r} comes before its parent {body.parent!r}")
            if body.parent is not None and body.joint is None:
                raise ValueError(f"body {body.name!r} needs a joint to its parent")
            seen.add(body.name)
        for region in self.regions:
            unknown = {*(region.bodies or ()), *([region.frame] if region.frame else [])} - seen
            if unknown:
                raise ValueError(f"region {region.name!r} names unknown bodies {sorted(unknown)}")

    def region(self, name: str) -> BodyRegion:
        """The named region (``KeyError`` listing the known ones if absent)."""
        for region in self.regions:
            if region.name == name:
                return region
        known = ", ".join(r.name for r in self.regions) or "none"
        raise KeyError(f"{self.name} has no body part {name!r} (known: {known})")

    @property
    def articulated(self) -> bool:
        """Whether the object has joints besides its free root."""
        return len(self.bodies) > 1
