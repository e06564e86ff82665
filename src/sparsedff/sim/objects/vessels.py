"""Bowls, mugs and the barrel mug: thick-walled lathes with glazed or wooden textures.

Every vessel is one rigid body in the object frame: +z up along the vessel's axis, the
underside at z = 0, the handle (if any) on the +x side. The visual surface is one closed lathe
profile — underside, outer wall, rounded rim, inner wall, inner floor — cut into the parts
``bottom`` (underside and inner floor), ``outer_wall``, ``rim``, ``inner_wall`` (plus ``face``
on the cat bowl), all sharing one texture. Collision: a convex base disc plus the wall cut
into angular sectors × height bands of convex slabs, and capsules along the handle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from sparsedff.sim import textures as tx
from sparsedff.sim.assets import (
    BodySpec,
    Category,
    CollisionShape,
    FloatArray,
    ObjectAsset,
    VisualPart,
)
from sparsedff.sim.lathe_textures import GlazeStyle, LatheBands, ceramic_texture, glaze_texture, wood_texture
from sparsedff.sim.objects.geometry import (
    Lathe,
    Mesh,
    bezier,
    capsule_shape,
    disc_hull,
    hull_shape,
    lathe_sector_pieces,
    shifted_shape,
    shifted_visual,
    tube,
    visual,
)

_PX_PER_M = 2000.0


@dataclass(frozen=True)
class VesselShape:
    """Dimensions of a vessel, metres.

    Attributes:
        height: top of the rim above the underside.
        rim_radius: outer radius at the top of the wall.
        foot_radius: outer radius where the wall meets the underside.
        wall: wall thickness (also the rim's diameter).
        floor: thickness of the bottom (inner floor height).
        kind: ``bowl`` (r grows like z^exponent: flat near the foot, steep at the rim),
            ``mug`` (straight, possibly tapered) or ``barrel`` (bulging by ``bulge``).
        exponent: bowl curvature; 0.5 is a parabola.
        bulge: extra radius of a barrel at mid height.
        bevel: size of the chamfer between the underside and the wall.
    """

    height: float
    rim_radius: float
    foot_radius: float
    wall: float
    floor: float
    kind: Literal["bowl", "mug", "barrel"]
    exponent: float = 0.5
    bulge: float = 0.0
    bevel: float = 0.002


@dataclass(frozen=True)
class VesselGeometry:
    """The lathe of a vessel and what the parts, textures and collisions need to know.

    Attributes:
        lathe: the closed visual profile, v = arc length.
        segment_labels: (N − 1,) part label of every profile segment.
        outer: (K, 2) (r, z) outer wall polyline, foot to rim.
        inner: (K, 2) the outer wall offset inward by the wall thickness (unclipped).
        bands: where the foot and the rim lie along texture v.
        collisions: base disc and wall slabs.
    """

    lathe: Lathe
    segment_labels: tuple[str, ...]
    outer: FloatArray
    inner: FloatArray
    bands: LatheBands
    collisions: tuple[CollisionShape, ...]

    def radius_at(self, z: float) -> float:
        """Outer radius of the wall at height ``z`` (m)."""
        return float(np.interp(z, self.outer[:, 1], self.outer[:, 0]))

    def v_at_outer(self, z: float) -> float:
        """Texture v of the outer wall at height ``z``."""
        labels = np.asarray(self.segment_labels)
        profile_v = self.lathe.profile_v()
        start = int(np.argmax(labels == "outer_wall"))
        count = len(self.outer)
        z_outer = np.asarray(self.lathe.profile)[start:start + count, 1]
        return float(np.interp(z, z_outer, profile_v[start:start + count]))


def outer_curve(shape: VesselShape, samples: int = 16) -> FloatArray:
    """(samples, 2) (r, z) outer wall from the chamfer at the foot to the start of the rim."""
    s = np.linspace(0.0, 1.0, samples)
    top = shape.height - 0.5 * shape.wall
    r = shape.foot_radius + (shape.rim_radius - shape.foot_radius) * s
    if shape.kind == "bowl":
        z = shape.bevel + (top - shape.bevel) * s ** (1.0 / shape.exponent)
    else:
        z = shape.bevel + (top - shape.bevel) * s
    if shape.kind == "barrel":
        r = r + shape.bulge * np.sin(np.pi * s)
    return np.stack([r, z], axis=-1)


def _inward_normals(curve: FloatArray) -> FloatArray:
    """(K, 2) unit normals of an upward (r, z) polyline pointing into the vessel's cavity."""
    tangent = np.gradient(curve, axis=0)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=-1)
    return normal / np.linalg.norm(normal, axis=1, keepdims=True)


def _clip_to_floor(inner: FloatArray, floor: float) -> FloatArray:
    """The inner wall from the top down to where it meets the floor height, top first."""
    top_down = inner[::-1]
    below = np.nonzero(top_down[:, 1] <= floor)[0]
    if len(below) == 0:
        return np.concatenate([top_down, [[top_down[-1, 0], floor]]])
    k = int(below[0])
    a, b = top_down[k - 1], top_down[k]
    t = (a[1] - floor) / (a[1] - b[1])
    return np.concatenate([top_down[:k], [a + t * (b - a)]])


def _assemble(chunks: list[tuple[str, FloatArray]]) -> tuple[FloatArray, tuple[str, ...]]:
    """Join (label, (M, 2)) polylines that share end points into one profile and its
    per-segment labels."""
    points = [chunks[0][1][:1]]
    labels: list[str] = []
    for label, chunk in chunks:
        points.append(chunk[1:])
        labels.extend([label] * (len(chunk) - 1))
    return np.concatenate(points), tuple(labels)


_RIM_STEPS = 6
_DISC_STEPS = 4


def _rim_arc(outer: FloatArray, inner: FloatArray, wall: float) -> FloatArray:
    """(_RIM_STEPS + 1, 2) half circle over the top from the outer to the inner wall."""
    normal = _inward_normals(outer)[-1]
    up = np.array([normal[1], -normal[0]])
    angles = np.linspace(0.0, np.pi, _RIM_STEPS + 1)[:, None]
    arc = 0.5 * (outer[-1] + inner[-1]) + 0.5 * wall * (np.cos(angles) * -normal
                                                         + np.sin(angles) * up)
    arc[0], arc[-1] = outer[-1], inner[-1]
    return arc


def _disc(r0: float, r1: float, z: float) -> FloatArray:
    """(_DISC_STEPS + 1, 2) flat radial segment from radius r0 to r1 at height z."""
    return np.stack([np.linspace(r0, r1, _DISC_STEPS + 1), np.full(_DISC_STEPS + 1, z)], -1)


def _vessel_collisions(shape: VesselShape, outer: FloatArray, inner: FloatArray,
                       rim: FloatArray, floor_r: float, sectors: int,
                       wall_bands: int) -> tuple[CollisionShape, ...]:
    """A convex base disc plus ``sectors`` × ``wall_bands`` convex wall slabs."""
    foot = shape.foot_radius - shape.bevel
    base = np.concatenate([[[0.0, 0.0], [foot, 0.0]], outer[outer[:, 1] <= shape.floor],
                           [[floor_r, shape.floor], [0.0, shape.floor]]])
    cuts = np.linspace(0, len(outer) - 1, wall_bands + 1).round().astype(int)
    bands = [np.concatenate([outer[k0:k1 + 1], inner[k0:k1 + 1]])
             for k0, k1 in zip(cuts[:-1], cuts[1:], strict=True)]
    bands[-1] = np.concatenate([bands[-1], rim])
    return (disc_hull(base, sectors), *lathe_sector_pieces(bands, sectors))


def vessel_geometry(shape: VesselShape, sectors: int = 20, wall_bands: int = 2,
                    samples: int = 16) -> VesselGeometry:
    """Build the profile, labels, texture bands and collision pieces of a vessel."""
    outer = outer_curve(shape, samples)
    inner = outer + shape.wall * _inward_normals(outer)
    rim = _rim_arc(outer, inner, shape.wall)
    inner_wall = _clip_to_floor(inner, shape.floor)
    floor_r = float(inner_wall[-1, 0])
    foot = shape.foot_radius - shape.bevel
    profile, labels = _assemble([
        ("bottom", _disc(0.0, foot, 0.0)),
        ("bottom", np.stack([[foot, 0.0], outer[0]])),
        ("outer_wall", outer),
        ("rim", rim),
        ("inner_wall", inner_wall),
        ("bottom", _disc(floor_r, 0.0, shape.floor)),
    ])
    lathe = Lathe(profile)
    v = lathe.profile_v()
    bands = LatheBands(foot=float(v[labels.index("outer_wall")]),
                       rim=float(v[labels.index("rim") + _RIM_STEPS // 2]),
                       floor=float(v[len(labels) - _DISC_STEPS]))
    collisions = _vessel_collisions(shape, outer, inner, rim, floor_r, sectors, wall_bands)
    return VesselGeometry(lathe, labels, outer, inner, bands, collisions)


def texture_shape(geometry: VesselGeometry) -> tuple[int, int]:
    """(H, W) texture size giving about 20 px/cm around the rim and along the profile."""
    circumference = 2.0 * np.pi * float(geometry.outer[:, 0].max())
    profile = np.asarray(geometry.lathe.profile)
    length = float(np.linalg.norm(np.diff(profile, axis=0), axis=1).sum())
    w = int(np.clip(round(circumference * _PX_PER_M / 64) * 64, 256, 1024))
    h = int(np.clip(round(length * _PX_PER_M / 64) * 64, 256, 1024))
    return h, w


def vessel_visuals(geometry: VesselGeometry, texture: np.ndarray, segments: int = 64,
                   face_mask: np.ndarray | None = None) -> list[VisualPart]:
    """One textured part per label; faces where ``face_mask`` (F,) holds become ``face``."""
    mesh = geometry.lathe.mesh(segments)
    rows = geometry.lathe.face_rows(segments)
    labels = np.asarray(geometry.segment_labels)[rows]
    if face_mask is not None:
        labels = np.where(face_mask, "face", labels)
    parts = []
    for label in ("rim", "inner_wall", "outer_wall", "bottom", "face"):
        selected = labels == label
        if selected.any():
            parts.append(visual(label, mesh.select(selected), texture))
    return parts


@dataclass(frozen=True)
class HandleSpec:
    """A C-shaped handle on the +x side, from ``z_high`` down to ``z_low`` (m), reaching
    ``reach`` beyond the wall, with an elliptic section of ``radii`` (in-plane, across)."""

    z_low: float
    z_high: float
    reach: float
    radii: tuple[float, float]


def handle_part(geometry: VesselGeometry, spec: HandleSpec, wall: float,
                texture: np.ndarray) -> tuple[VisualPart, list[CollisionShape]]:
    """The handle's visual tube (ends buried mid-wall) and capsules along it."""
    top = np.array([geometry.radius_at(spec.z_high) - 0.5 * wall, 0.0, spec.z_high])
    bottom = np.array([geometry.radius_at(spec.z_low) - 0.5 * wall, 0.0, spec.z_low])
    out = np.array([1.33 * spec.reach, 0.0, 0.0])
    lift = np.array([0.0, 0.0, 0.15 * (spec.z_high - spec.z_low)])
    path = bezier(np.stack([top, top + out + lift, bottom + out, bottom]), 24)
    mesh = tube(path, spec.radii, (0.0, 1.0, 0.0), sides=14)
    knots = path[np.linspace(0, len(path) - 1, 6).round().astype(int)]
    radius = 0.5 * (spec.radii[0] + spec.radii[1])
    shapes = [capsule_shape(a, b, radius) for a, b in zip(knots[:-1], knots[1:], strict=True)]
    return visual("handle", mesh, texture), shapes


def _asset(name: str, category: Category, mass: float, visuals: list[VisualPart],
           collisions: list[CollisionShape] | tuple[CollisionShape, ...]) -> ObjectAsset:
    body = BodySpec("body", None, mass, tuple(visuals), tuple(collisions))
    return ObjectAsset(name, category, (body,))


# ----------------------------------------------------------------------------------------------
# the library's vessels

_BOWL1 = VesselShape(0.06, 0.08, 0.036, 0.005, 0.006, "bowl", exponent=0.55)
_BOWL2 = VesselShape(0.05, 0.065, 0.032, 0.0045, 0.0055, "bowl", exponent=0.7)
_CATBOWL = VesselShape(0.058, 0.074, 0.042, 0.005, 0.006, "bowl", exponent=0.42)
_MUG = VesselShape(0.095, 0.0425, 0.040, 0.005, 0.007, "mug")
_BARREL = VesselShape(0.10, 0.038, 0.038, 0.006, 0.008, "barrel", bulge=0.008, bevel=0.003)


def _glazed(geometry: VesselGeometry, style: GlazeStyle, stripes: tuple[float, ...] = ()
            ) -> np.ndarray:
    bands = LatheBands(geometry.bands.foot, geometry.bands.rim, geometry.bands.floor,
                       tuple(geometry.v_at_outer(z) for z in stripes))
    return glaze_texture(style, bands, texture_shape(geometry))


def _outer_decal(geometry: VesselGeometry, image: np.ndarray, decal: np.ndarray, angle: float,
                 z: float, size_m: tuple[float, float]) -> np.ndarray:
    """Project ``decal`` (h, w, 4) onto the outer wall only, centred at height ``z`` on the
    side at ``angle`` (rad, from +x towards +y), upright."""
    shape = image.shape[:2]
    v_rows = 1.0 - (np.arange(shape[0]) + 0.5) / shape[0]
    outer_rows = (v_rows > geometry.bands.foot) & (v_rows < geometry.bands.rim)
    mask = np.broadcast_to(outer_rows[:, None], shape)
    radial = np.array([np.cos(angle), np.sin(angle), 0.0])
    centre = geometry.radius_at(z) * radial + np.array([0.0, 0.0, z])
    right = np.cross(-radial, [0.0, 0.0, 1.0])
    return tx.project_decal(image, geometry.lathe.texels(*shape), decal, centre, right,
                            (0.0, 0.0, 1.0), size_m, mask)


def make_bowl1() -> ObjectAsset:
    """Cream stoneware bowl, 16 cm across and 6 cm deep, brown dipped rim, flower motifs."""
    geometry = vessel_geometry(_BOWL1, sectors=20, wall_bands=3)
    style = GlazeStyle((236, 226, 200), (244, 238, 222), (125, 62, 30), (80, 55, 40),
                       ((40, 80, 160), (200, 60, 60), (240, 190, 60)), "flowers",
                       (182, 150, 118), seed=101)
    texture = tx.to_uint8(_glazed(geometry, style, (0.022,)))
    return _asset("bowl1", "bowl", 0.32, vessel_visuals(geometry, texture), geometry.collisions)


def make_bowl2() -> ObjectAsset:
    """Blue glazed bowl, 13 cm across and 5 cm deep, white rim, leaf motifs."""
    geometry = vessel_geometry(_BOWL2, sectors=20, wall_bands=3)
    style = GlazeStyle((48, 92, 168), (190, 214, 236), (240, 240, 235), (20, 30, 60),
                       ((250, 250, 245), (120, 190, 90), (250, 200, 80)), "leaves",
                       (170, 140, 110), seed=202)
    texture = tx.to_uint8(_glazed(geometry, style, (0.018, 0.03)))
    return _asset("bowl2", "bowl", 0.22, vessel_visuals(geometry, texture), geometry.collisions)


def _ear(geometry: VesselGeometry, shape: VesselShape, angle: float) -> tuple[Mesh, CollisionShape]:
    """A flattened cone standing on the rim at ``angle`` (rad), its base sunk into the rim."""
    radius = geometry.radius_at(shape.height) - 0.5 * shape.wall
    tangent = np.array([-np.sin(angle), np.cos(angle), 0.0])
    radial = np.array([np.cos(angle), np.sin(angle), 0.0])
    rotation = np.stack([tangent, -radial, [0.0, 0.0, 1.0]], axis=1)
    cone = Lathe(np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [0.55, 0.5], [0.0, 1.0]]),
                 scale=(0.016, 0.0045, 0.022), rotation=rotation,
                 translation=(radius * radial[0], radius * radial[1], shape.height - 0.004))
    mesh = cone.mesh(24)
    return mesh, hull_shape(mesh.vertices)


def make_catbowl() -> ObjectAsset:
    """White cat bowl, 15 cm across: two ears on the rim and a painted face on the outer wall
    at −x (the face region is labelled ``face``, the ears ``ears``)."""
    geometry = vessel_geometry(_CATBOWL, sectors=20, wall_bands=3)
    style = GlazeStyle((246, 244, 238), (250, 236, 236), (235, 150, 165), (90, 80, 80),
                       ((235, 150, 165), (120, 120, 130), (250, 210, 120)), "dots",
                       (200, 180, 160), seed=303)
    image = _glazed(geometry, style)
    z_face = 0.55 * _CATBOWL.height
    size = 0.85 * _CATBOWL.height
    decal = tx.cat_face_decal(256, background=(255, 252, 240))
    texture = tx.to_uint8(_outer_decal(geometry, image, decal, np.pi, z_face, (size, size)))
    centre = np.array([-geometry.radius_at(z_face), 0.0, z_face])
    right, up = np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    segments = 64
    mesh = geometry.lathe.mesh(segments)
    rows = geometry.lathe.face_rows(segments)
    centroids = mesh.vertices[mesh.faces].mean(axis=1)
    s = (centroids - centre) @ right / size
    t = (centroids - centre) @ up / size
    on_outer = np.asarray(geometry.segment_labels)[rows] == "outer_wall"
    inside = s**2 + t**2 <= (0.5 * tx.CAT_FACE_EXTENT) ** 2
    face_mask = on_outer & (centroids[:, 0] < 0.0) & inside
    visuals = vessel_visuals(geometry, texture, segments, face_mask)
    ear_meshes, ear_shapes = [], []
    ear_tex = tx.to_uint8(ceramic_texture(style, (64, 128)))
    for angle in (np.pi - 0.42, np.pi + 0.42):
        mesh_e, shape_e = _ear(geometry, _CATBOWL, angle)
        ear_meshes.append(mesh_e)
        ear_shapes.append(shape_e)
    visuals.append(visual("ears", Mesh.concat(ear_meshes), ear_tex))
    return _asset("catbowl", "bowl", 0.3, visuals, [*geometry.collisions, *ear_shapes])


_MUG_STYLE = GlazeStyle((200, 40, 45), (240, 236, 228), (250, 246, 238), (60, 20, 20),
                        ((250, 246, 238), (30, 30, 35), (250, 200, 60)), "dots",
                        (190, 160, 130), seed=404)
_MUG_HANDLE = HandleSpec(0.022, 0.078, 0.03, (0.0065, 0.0085))


def _mug_parts() -> tuple[list[VisualPart], list[CollisionShape]]:
    geometry = vessel_geometry(_MUG, sectors=16, wall_bands=1)
    image = _glazed(geometry, _MUG_STYLE, (0.012,))
    logo = tx.label_decal("MORNING", (256, 128), (250, 246, 238), (40, 30, 30), "rounded",
                          subtitle=tx.random_words(np.random.default_rng(405), 2))
    image = _outer_decal(geometry, image, logo, 0.5 * np.pi, 0.05, (0.05, 0.025))
    texture = tx.to_uint8(image)
    handle_tex = tx.to_uint8(ceramic_texture(_MUG_STYLE, (64, 256)))
    handle, handle_shapes = handle_part(geometry, _MUG_HANDLE, _MUG.wall, handle_tex)
    return [*vessel_visuals(geometry, texture, 48), handle], [*geometry.collisions, *handle_shapes]


def make_mug() -> ObjectAsset:
    """Red mug, 8.5 cm across and 9.5 cm tall, white inside, handle on +x, logo on +y."""
    visuals, collisions = _mug_parts()
    return _asset("mug", "mug", 0.3, visuals, collisions)


_STAND_HEIGHT = 0.056


def make_floating_mug() -> ObjectAsset:
    """The mug raised 5.6 cm on a thin pedestal stand (label ``stand``), 15 cm tall in all."""
    visuals, collisions = _mug_parts()
    lift = (0.0, 0.0, _STAND_HEIGHT - 0.001)
    stand = Lathe(np.array([[0.0, 0.0], [0.036, 0.0], [0.04, 0.003], [0.04, 0.006],
                            [0.03, 0.009], [0.008, 0.012], [0.006, 0.016], [0.006, 0.048],
                            [0.009, 0.051], [0.026, 0.053], [0.026, _STAND_HEIGHT],
                            [0.0, _STAND_HEIGHT]]))
    stand_tex = tx.to_uint8(tx.metal_texture(406, (128, 512), (70, 72, 80)))
    stand_shapes = [
        disc_hull(np.array([[0.0, 0.0], [0.036, 0.0], [0.04, 0.003], [0.04, 0.006],
                            [0.03, 0.009], [0.0, 0.009]])),
        CollisionShape("cylinder", (0.0065, 0.021), (0.0, 0.0, 0.031)),
        disc_hull(np.array([[0.0, 0.05], [0.009, 0.051], [0.026, 0.053], [0.026, _STAND_HEIGHT],
                            [0.0, _STAND_HEIGHT]])),
    ]
    raised = [shifted_visual(v, lift) for v in visuals]
    shapes = [*(shifted_shape(c, lift) for c in collisions), *stand_shapes]
    parts = [*raised, visual("stand", stand.mesh(48), stand_tex)]
    return _asset("floating_mug", "mug", 0.34, parts, shapes)


def make_beer_barrel() -> ObjectAsset:
    """Wooden barrel mug, 10 cm tall, bulging to 9.2 cm across, two metal hoops, a chunky
    wooden handle on +x and a branded oval on −x."""
    geometry = vessel_geometry(_BARREL, sectors=16, wall_bands=3)
    shape = texture_shape(geometry)
    bands = LatheBands(geometry.bands.foot, geometry.bands.rim, geometry.bands.floor,
                       (geometry.v_at_outer(0.02), geometry.v_at_outer(0.08)))
    image = wood_texture(505, bands, shape)
    brand = tx.label_decal("BIER", (256, 160), (225, 200, 150), (90, 40, 20), "ellipse",
                           subtitle="EST. 1516")
    image = _outer_decal(geometry, image, brand, np.pi, 0.05, (0.045, 0.03))
    texture = tx.to_uint8(image)
    handle_tex = tx.to_uint8(wood_texture(506, LatheBands(-1.0, 2.0, 2.0), (64, 256), 5))
    handle, handle_shapes = handle_part(geometry, HandleSpec(0.02, 0.08, 0.032, (0.008, 0.011)),
                                        _BARREL.wall, handle_tex)
    visuals = [*vessel_visuals(geometry, texture, 48), handle]
    return _asset("beer_barrel", "mug", 0.36, visuals, [*geometry.collisions, *handle_shapes])
