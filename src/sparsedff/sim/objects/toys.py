"""Articulated plush toys: a long-tailed monkey lying on its back and two seated bears.

A toy is a tree of rigid bodies joined by soft two-axis hinges (:class:`JointSpec`), each body
made of fur-textured ellipsoids and capsules ("blobs") that are at the same time its visual
meshes and its collision shapes. Geometry is designed in the object frame at rest (identity
joint angles); every body's frame is the object frame translated to its joint, so body poses
are pure translations and a blob's body-frame geometry is its object-frame geometry minus the
joint position. Faces (eyes, muzzle, pads, belly patches) are painted in 3-D onto each blob's
own tile of its part's texture atlas.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sparsedff.sim import textures as tx
from sparsedff.sim.assets import BodyRegion, BodySpec, CollisionShape, JointSpec, ObjectAsset, VisualPart
from sparsedff.sim.objects.geometry import (
    Lathe,
    Mesh,
    atlas_uv,
    capsule,
    capsule_shape,
    ellipsoid,
    ellipsoid_shape,
    shifted_shape,
    visual,
)

Painter = Callable[[np.ndarray, np.ndarray], np.ndarray]
_TILE = (160, 320)
_RANGE = (-0.6, 0.6)
_FIRMNESS = 4.0
_DAMPING_S = 0.1


@dataclass(frozen=True)
class Fur:
    """Fur colours (0–255 RGB): ``base`` at the roots, ``tip`` at the fibre tips."""

    base: tuple[int, int, int]
    tip: tuple[int, int, int]


@dataclass(frozen=True)
class Blob:
    """One ellipsoid or capsule of a toy, object frame at rest.

    Attributes:
        label: semantic part (:data:`~sparsedff.sim.assets.PART_VOCABULARY`).
        lathe: the visual surface.
        collision: its collision shape, or ``None`` for small decorations.
        fur: fur colours of its texture tile.
        paint: draws decals on the (H, W, 3) float tile given the (H, W, 3) texel points.
        segments: mesh resolution around the lathe axis.
    """

    label: str
    lathe: Lathe
    collision: CollisionShape | None
    fur: Fur
    paint: Painter | None = None
    segments: int = 24


@dataclass(frozen=True)
class ToyBody:
    """A rigid body of a toy: its joint position ``origin`` (3,) in the object frame at rest,
    the outward ``direction`` (3,) of the limb it carries (for the hinge axes; unused for the
    root), its ``mass`` (kg) and its blobs."""

    name: str
    parent: str | None
    origin: tuple[float, float, float]
    direction: tuple[float, float, float]
    mass: float
    blobs: tuple[Blob, ...]


#: Rotations putting an ellipsoid lathe's pole axis along world x, y or z, each with the
#: texture seam (θ = 0) on a side that is hidden or at the back.
_POLES = {
    "x": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
    "y": np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]),
    "z": np.diag([-1.0, -1.0, 1.0]),
}


def ellipsoid_blob(label: str, centre: Sequence[float], semi_axes: Sequence[float], fur: Fur,
                   paint: Painter | None = None, collide: bool = True, pole: str = "x",
                   rows: int = 12, segments: int = 24) -> Blob:
    """A fur ellipsoid with axis-aligned ``semi_axes`` (3,) at ``centre`` (3,).

    ``pole`` is the world axis through the texture's pole fans; choose one that keeps painted
    faces away from the poles.
    """
    rotation = _POLES[pole]
    local = np.abs(rotation).T @ np.asarray(semi_axes, dtype=np.float64)
    lathe = ellipsoid(centre, local, rotation, rows)
    return Blob(label, lathe, _round_shape(centre, semi_axes) if collide else None, fur, paint,
                segments)


def _round_shape(centre: Sequence[float], semi_axes: Sequence[float]) -> CollisionShape:
    """A sphere for a nearly round blob (within 20 %: sphere contacts are analytic and rest
    without chatter), an ellipsoid otherwise."""
    semi = np.asarray(semi_axes, dtype=np.float64)
    if semi.max() <= 1.2 * semi.min():
        return CollisionShape("sphere", (float(semi.mean()),), tuple(float(c) for c in centre))
    return ellipsoid_shape(centre, semi)


def capsule_blob(label: str, start: Sequence[float], end: Sequence[float], radius: float,
                 fur: Fur, paint: Painter | None = None, segments: int = 20) -> Blob:
    """A fur capsule between hemisphere centres ``start`` and ``end`` (3,)."""
    return Blob(label, capsule(start, end, radius, 5), capsule_shape(start, end, radius), fur,
                paint, segments)


def limb(start: Sequence[float], direction: Sequence[float], length: float) -> np.ndarray:
    """(3,) end point ``start + length · unit(direction)``."""
    d = np.asarray(direction, dtype=np.float64)
    return np.asarray(start, dtype=np.float64) + length * d / np.linalg.norm(d)


def hinge_axes(direction: Sequence[float]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Two orthonormal (3,) axes perpendicular to a limb's ``direction``: the first
    horizontal where possible (the limb swings up and down about it), the second completing."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    first = np.cross(d, [0.0, 0.0, 1.0])
    if np.linalg.norm(first) < 1e-6:
        first = np.array([0.0, 1.0, 0.0])
    first /= np.linalg.norm(first)
    second = np.cross(d, first)
    return tuple(float(x) for x in first), tuple(float(x) for x in second / np.linalg.norm(second))


def _tile(blob: Blob, seed: int) -> np.ndarray:
    image = tx.fur_texture(seed, _TILE, blob.fur.base, blob.fur.tip)
    if blob.paint is not None:
        image = blob.paint(image, blob.lathe.texels(*_TILE))
    return image


def _body_visuals(body: ToyBody, seed: int) -> list[VisualPart]:
    """One part per label; its blobs side by side in one texture atlas."""
    parts = []
    offset = -np.asarray(body.origin)
    labels = dict.fromkeys(blob.label for blob in body.blobs)
    for k, label in enumerate(labels):
        blobs = [b for b in body.blobs if b.label == label]
        meshes = [atlas_uv(b.lathe.mesh(b.segments), i, len(blobs)) for i, b in enumerate(blobs)]
        tiles = [_tile(b, seed + 97 * k + 13 * i) for i, b in enumerate(blobs)]
        mesh = Mesh.concat(meshes).transformed(np.eye(3), offset)
        parts.append(visual(label, mesh, tx.to_uint8(np.concatenate(tiles, axis=1))))
    return parts


def _blob_volume(blob: Blob) -> float:
    shape = blob.collision
    if shape is None:
        return 0.0
    if shape.kind == "capsule":
        r, half = shape.size
        return float(np.pi * r**2 * 2.0 * half + 4.0 / 3.0 * np.pi * r**3)
    if shape.kind == "sphere":
        return float(4.0 / 3.0 * np.pi * shape.size[0] ** 3)
    return float(4.0 / 3.0 * np.pi * np.prod(shape.size))


def _centre_of_mass(body: ToyBody) -> np.ndarray:
    """(3,) object-frame centre of a body's collision blobs, volume weighted."""
    blobs = [b for b in body.blobs if b.collision is not None]
    weights = np.array([_blob_volume(b) for b in blobs])
    centres = np.array([b.collision.pos for b in blobs if b.collision is not None])
    return weights @ centres / weights.sum()


def joint_stiffness(bodies: Sequence[ToyBody], firmness: float) -> dict[str, float]:
    """Hinge stiffness (N·m/rad) of every non-root body: ``firmness`` × the gravity torque of
    the subtree it carries held out horizontally (its mass × g × the distance from the joint
    to its centre of mass), so a limb sags by about 1/firmness rad under its own weight and
    presses on the table with no more than its weight — a plush toy stays floppy."""
    children: dict[str, list[ToyBody]] = {}
    for body in bodies:
        if body.parent is not None:
            children.setdefault(body.parent, []).append(body)

    def subtree(body: ToyBody) -> list[ToyBody]:
        return [body, *(b for child in children.get(body.name, []) for b in subtree(child))]

    stiffness = {}
    for body in bodies:
        if body.parent is None:
            continue
        members = subtree(body)
        mass = sum(b.mass for b in members)
        centre = sum(b.mass * _centre_of_mass(b) for b in members) / mass
        lever = float(np.linalg.norm(centre - np.asarray(body.origin)))
        stiffness[body.name] = firmness * mass * 9.81 * max(lever, 0.01)
    return stiffness


def build_toy(name: str, bodies: Sequence[ToyBody], seed: int,
              firmness: float = _FIRMNESS, regions: Sequence[BodyRegion] = ()) -> ObjectAsset:
    """Assemble an articulated toy; each non-root body hinges on two axes across its limb,
    with :func:`joint_stiffness` springs and damping ``_DAMPING_S`` × stiffness. ``regions``
    are its named body parts for touch tasks (centres in the root body's frame)."""
    origins = {b.name: np.asarray(b.origin, dtype=np.float64) for b in bodies}
    stiffness = joint_stiffness(bodies, firmness)
    specs = []
    for index, body in enumerate(bodies):
        shapes = tuple(shifted_shape(blob.collision, -origins[body.name])
                       for blob in body.blobs if blob.collision is not None)
        visuals = tuple(_body_visuals(body, seed + 1009 * index))
        if body.parent is None:
            specs.append(BodySpec(body.name, None, body.mass, visuals, shapes, pos=body.origin))
            continue
        pos = tuple(float(x) for x in origins[body.name] - origins[body.parent])
        k = stiffness[body.name]
        joint = JointSpec(hinge_axes(body.direction), _RANGE, k, _DAMPING_S * k)
        specs.append(BodySpec(body.name, body.parent, body.mass, visuals, shapes, pos=pos,
                              joint=joint))
    return ObjectAsset(name, "toy", tuple(specs), regions=tuple(regions))


# ----------------------------------------------------------------------------------------------
# painters


def eyes(centres: Sequence[Sequence[float]], radius: float,
         highlight: Sequence[float]) -> Painter:
    """Glossy black eyes of ``radius`` at ``centres`` (3,), with a white highlight shifted by
    ``highlight`` (3,)."""
    def paint(image: np.ndarray, texels: np.ndarray) -> np.ndarray:
        for c in centres:
            image = tx.paint_disc(image, texels, c, 1.35 * radius, (245, 240, 230))
            image = tx.paint_disc(image, texels, c, radius, (15, 12, 12))
            image = tx.paint_disc(image, texels, np.add(c, highlight), 0.3 * radius,
                                  (250, 250, 250))
        return image
    return paint


def patch(centre: Sequence[float], radius: float, colour: tuple[int, int, int],
          scale: Sequence[float] = (1.0, 1.0, 1.0), then: Painter | None = None) -> Painter:
    """A soft-edged patch of lighter fur (an ellipsoidal region), then optionally more paint."""
    def paint(image: np.ndarray, texels: np.ndarray) -> np.ndarray:
        noisy = tx.modulate(tx.flat(image.shape[:2], colour),
                            tx.spectral_noise(image.shape[:2], np.random.default_rng(7), 3.0), 0.08)
        image = tx.blend(image, 0.25 * image + 0.75 * noisy,
                         tx.soft_edge(np.linalg.norm((texels - np.asarray(centre))
                                                      / np.asarray(scale), axis=-1) - radius,
                                       0.2 * radius))
        return image if then is None else then(image, texels)
    return paint


def chain(*painters: Painter) -> Painter:
    """Apply painters in order."""
    def paint(image: np.ndarray, texels: np.ndarray) -> np.ndarray:
        for p in painters:
            image = p(image, texels)
        return image
    return paint


def strokes(segments: Sequence[tuple[Sequence[float], Sequence[float]]], half_width: float,
            colour: tuple[int, int, int]) -> Painter:
    """Painted lines (mouths, stitches) along 3-D ``segments``."""
    def paint(image: np.ndarray, texels: np.ndarray) -> np.ndarray:
        for a, b in segments:
            image = tx.paint_segment(image, texels, a, b, half_width, colour)
        return image
    return paint


def dots(centres: Sequence[Sequence[float]], radius: float,
         colour: tuple[int, int, int]) -> Painter:
    """Painted dots (nostrils, pads) of ``radius`` at ``centres``."""
    def paint(image: np.ndarray, texels: np.ndarray) -> np.ndarray:
        for c in centres:
            image = tx.paint_disc(image, texels, c, radius, colour)
        return image
    return paint


# ----------------------------------------------------------------------------------------------
# the monkey (lying on its back, head towards +x, face up, tail towards −x)

_BROWN = Fur((78, 48, 28), (140, 94, 54))
_BEIGE = Fur((196, 156, 116), (236, 206, 166))


def _monkey_head() -> ToyBody:
    c = np.array([0.09, 0.0, 0.042])
    r = 0.042
    eye_dirs = [np.array([0.55, s * 0.3, 0.78]) / np.linalg.norm([0.55, 0.3, 0.78])
                for s in (-1, 1)]
    face = patch(c + r * np.array([0.45, 0.0, 0.89]), 0.03, _BEIGE.tip, (1.0, 1.3, 1.0),
                 eyes([c + r * d for d in eye_dirs], 0.0055, (0.002, 0.0, 0.0025)))
    muzzle_c = np.array([0.079, 0.0, 0.071])
    muzzle = chain(dots([muzzle_c + [0.009, s * 0.007, 0.011] for s in (-1, 1)], 0.0022,
                        (50, 30, 25)),
                   strokes([(muzzle_c + [-0.007, -0.012, 0.01], muzzle_c + [-0.011, 0.0, 0.011]),
                            (muzzle_c + [-0.011, 0.0, 0.011], muzzle_c + [-0.007, 0.012, 0.01])],
                           0.0011, (70, 35, 30)))
    blobs = (
        ellipsoid_blob("head", c, (r, r, r), _BROWN, face, rows=16, segments=32),
        ellipsoid_blob("nose", muzzle_c, (0.018, 0.026, 0.014), _BEIGE, muzzle, rows=10),
        *(ellipsoid_blob("ears", (0.088, s * 0.046, 0.047), (0.014, 0.006, 0.016), _BEIGE,
                         patch((0.088, s * 0.052, 0.047), 0.009, (220, 150, 140)), rows=8,
                         segments=16) for s in (-1, 1)),
    )
    return ToyBody("head", "torso", (0.045, 0.0, 0.038), (1.0, 0.0, 0.1), 0.05, blobs)


def _monkey_limbs() -> list[ToyBody]:
    bodies = []
    for side, tag in ((1, "left"), (-1, "right")):
        shoulder = np.array([0.03, side * 0.03, 0.016])
        d_arm = np.array([0.3, side * 0.954, 0.0])
        hand = limb(shoulder, d_arm, 0.095)
        arm = (capsule_blob("arms", shoulder, limb(shoulder, d_arm, 0.085), 0.014, _BROWN),
               ellipsoid_blob("arms", hand, (0.018, 0.018, 0.014), _BEIGE, rows=10))
        bodies.append(ToyBody(f"{tag}_arm", "torso", tuple(shoulder), tuple(d_arm), 0.02, arm))
        hip = np.array([-0.035, side * 0.022, 0.017])
        d_leg = np.array([-0.4, side * 0.917, 0.0])
        foot = limb(hip, d_leg, 0.092)
        leg = (capsule_blob("legs", hip, limb(hip, d_leg, 0.08), 0.016, _BROWN),
               ellipsoid_blob("legs", foot, (0.02, 0.02, 0.016), _BEIGE, rows=10))
        bodies.append(ToyBody(f"{tag}_leg", "torso", tuple(hip), tuple(d_leg), 0.025, leg))
    return bodies


def _monkey_tail() -> list[ToyBody]:
    points = [np.array(p) for p in ((-0.05, 0.0, 0.011), (-0.086, 0.006, 0.011),
                                    (-0.12, 0.02, 0.0105), (-0.148, 0.044, 0.0095))]
    radii = (0.010, 0.0095, 0.0085)
    bodies, parent = [], "torso"
    for k in range(3):
        a, b = points[k], points[k + 1]
        blob = capsule_blob("tail", a, b, radii[k], _BROWN)
        bodies.append(ToyBody(f"tail{k + 1}", parent, tuple(a), tuple(b - a), 0.006, (blob,)))
        parent = f"tail{k + 1}"
    return bodies


def make_monkey() -> ObjectAsset:
    """Brown plush monkey, 29 cm from tail tip to head, 0.25 kg, lying on its back."""
    centre = np.array([-0.005, 0.0, 0.035])
    belly = patch(centre + [0.005, 0.0, 0.035], 0.028, _BEIGE.tip, (1.3, 1.0, 1.0),
                  strokes([(centre + [-0.03, 0.0, 0.034], centre + [0.03, 0.0, 0.034])],
                          0.0006, (120, 90, 60)))
    torso = ToyBody("torso", None, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.085,
                    (ellipsoid_blob("body", centre, (0.055, 0.042, 0.035), _BROWN, belly,
                                    rows=16, segments=32),))
    # the rear: a palm-sized ball around the back end of the torso, where the tail and the
    # legs start
    regions = (BodyRegion("head", bodies=("head",)),
               BodyRegion("rear", centre=(-0.06, 0.0, 0.02), radius=0.05))
    return build_toy("monkey", [torso, _monkey_head(), *_monkey_limbs(), *_monkey_tail()],
                     seed=700, regions=regions)


# ----------------------------------------------------------------------------------------------
# the bears (seated, facing +x, legs stretched forward on the table)


@dataclass(frozen=True)
class BearDesign:
    """A seated bear derived from one template.

    Attributes:
        scale: body size relative to the 15 cm template.
        head: head size relative to the template (already including ``scale``).
        nose: nose tip size relative to the head's.
        fur, light: main fur and the muzzle/belly/pad fur.
        accent: colour of the painted scarf or bow at the neck.
        masses: torso, head, each arm, each leg (kg).
    """

    scale: float
    head: float
    nose: float
    fur: Fur
    light: Fur
    accent: tuple[int, int, int]
    masses: tuple[float, float, float, float]


def _bear_head(d: BearDesign, neck: np.ndarray) -> ToyBody:
    h = d.head
    c = neck + h * np.array([0.004, 0.0, 0.03])
    r = 0.034 * h
    eye_dirs = [np.array([0.78, s * 0.36, 0.22]) / np.linalg.norm([0.78, 0.36, 0.22])
                for s in (-1, 1)]
    muzzle_c = c + r * np.array([0.88, 0.0, -0.3])
    tip_c = muzzle_c + h * np.array([0.0105, 0.0, 0.004])
    mouth = strokes([(tip_c - h * np.array([0.0, 0.0, 0.004]),
                      tip_c - h * np.array([0.001, 0.0, 0.011])),
                     (tip_c - h * np.array([0.001, 0.0, 0.011]),
                      tip_c - h * np.array([0.002, 0.006, 0.013])),
                     (tip_c - h * np.array([0.001, 0.0, 0.011]),
                      tip_c - h * np.array([0.002, -0.006, 0.013]))], 0.0007 * h, (40, 25, 20))
    blobs = [
        ellipsoid_blob("head", c, (r, r, 0.95 * r), d.fur,
                       eyes([c + r * e for e in eye_dirs], 0.0042 * h,
                            (0.0, 0.0, 0.0014 * h)), pole="y", rows=16, segments=32),
        ellipsoid_blob("nose", muzzle_c, h * np.array([0.012, 0.016, 0.011]), d.light, mouth,
                       pole="y"),
        ellipsoid_blob("nose", tip_c, h * d.nose * np.array([0.004, 0.007, 0.005]),
                       Fur((22, 18, 18), (45, 38, 38)), collide=False, rows=8, segments=16),
    ]
    for s in (-1, 1):
        ear_c = c + r * np.array([-0.1, s * 0.62, 0.78])
        inner = patch(ear_c + h * np.array([0.005, 0.0, 0.0]), 0.007 * h, d.light.tip)
        blobs.append(ellipsoid_blob("ears", ear_c, h * np.array([0.005, 0.011, 0.011]), d.fur,
                                    inner, rows=8, segments=16))
    return ToyBody("head", "torso", tuple(neck), tuple(c - neck), d.masses[1], tuple(blobs))


def _bear_limbs(d: BearDesign, at: Callable[[Sequence[float]], np.ndarray]) -> list[ToyBody]:
    s = d.scale
    bodies = []
    for side, tag in ((1, "left"), (-1, "right")):
        shoulder = at((0.006, side * 0.03, 0.072))
        d_arm = np.array([0.35, side * 0.6, -0.72])
        paw = limb(shoulder, d_arm, 0.046 * s)
        arm = (capsule_blob("arms", shoulder, limb(shoulder, d_arm, 0.04 * s), 0.012 * s, d.fur),
               ellipsoid_blob("arms", paw, np.full(3, 0.0135 * s), d.fur,
                              patch(paw + s * np.array([0.006, 0.0, -0.01]), 0.007 * s,
                                    d.light.tip), rows=10))
        bodies.append(ToyBody(f"{tag}_arm", "torso", tuple(shoulder), tuple(d_arm),
                              d.masses[2], arm))
        hip = at((0.012, side * 0.024, 0.018))
        knee = at((0.056, side * 0.034, 0.018))
        foot = at((0.064, side * 0.035, 0.02))
        pad = patch(foot + s * np.array([0.011, 0.0, 0.0]), 0.009 * s, d.light.tip,
                    (1.0, 1.0, 1.25),
                    dots([foot + s * np.array([0.011, 0.006 * k, 0.011]) for k in (-1, 0, 1)],
                         0.0022 * s, d.light.tip))
        leg = (capsule_blob("legs", hip, knee, 0.018 * s, d.fur),
               ellipsoid_blob("legs", foot, s * np.array([0.011, 0.016, 0.02]), d.fur, pad,
                              rows=10))
        bodies.append(ToyBody(f"{tag}_leg", "torso", tuple(hip), tuple(knee - hip),
                              d.masses[3], leg))
    return bodies


def make_bear(name: str, d: BearDesign, seed: int) -> ObjectAsset:
    """A seated bear: torso (with a belly patch and a painted scarf), head with ears, muzzle
    and nose, two arms, two legs; centred so that its footprint straddles the z axis."""
    s = d.scale

    def at(p: Sequence[float]) -> np.ndarray:
        return s * (np.asarray(p, dtype=np.float64) - [0.02, 0.0, 0.0])

    centre = at((-0.004, 0.0, 0.045))
    semi = s * np.array([0.034, 0.038, 0.045])
    scarf_z = centre[2] + 0.8 * semi[2]

    def neckband(image: np.ndarray, texels: np.ndarray) -> np.ndarray:
        weight = tx.soft_edge(np.abs(texels[..., 2] - scarf_z) - 0.005 * s, 0.002 * s)
        return tx.blend(image, d.accent, weight)

    belly = patch(centre + s * np.array([0.03, 0.0, -0.008]), 0.022 * s, d.light.tip,
                  (0.7, 1.0, 1.2), neckband)
    torso = ToyBody("torso", None, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), d.masses[0],
                    (ellipsoid_blob("body", centre, semi, d.fur, belly, pole="z", rows=16,
                                    segments=32),))
    head = _bear_head(d, at((0.0, 0.0, 0.082)))
    # the rear: a palm-sized ball around the back of the seated torso, just above the table
    regions = (BodyRegion("head", bodies=("head",)),
               BodyRegion("rear", centre=tuple(float(v) for v in at((-0.035, 0.0, 0.03))), radius=0.045 * s))
    return build_toy(name, [torso, head, *_bear_limbs(d, at)], seed=seed, regions=regions)


def make_small_bear() -> ObjectAsset:
    """Golden-brown seated teddy, 15 cm tall, 0.12 kg, red scarf."""
    design = BearDesign(1.0, 1.0, 1.0, Fur((150, 100, 48), (212, 166, 100)),
                        Fur((214, 186, 140), (240, 222, 186)), (190, 40, 40),
                        (0.05, 0.03, 0.008, 0.012))
    return make_bear("small_bear", design, seed=800)


def make_big_bear() -> ObjectAsset:
    """Cream seated bear, 30 cm tall, 0.35 kg: a big head with a large black nose, blue band."""
    design = BearDesign(2.0, 2.1, 1.5, Fur((206, 194, 170), (244, 238, 222)),
                        Fur((232, 214, 190), (250, 240, 226)), (50, 90, 180),
                        (0.13, 0.1, 0.025, 0.035))
    return make_bear("big_bear", design, seed=900)
