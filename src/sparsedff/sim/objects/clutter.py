"""Random distractor objects for cluttered scenes (``monkey_scene``, ``--clutter N``).

A distractor is a small printed box, a can or a squashed ball, 4–8 cm in size, one rigid body
standing on z = 0 and centred on the z axis, category ``clutter``; every visual part is labelled
``background`` so it never counts as part of the object of interest.
"""

from __future__ import annotations

import numpy as np

from sparsedff.sim import textures as tx
from sparsedff.sim.assets import BodySpec, CollisionShape, ObjectAsset
from sparsedff.sim.objects.geometry import (
    Lathe,
    Mesh,
    box_shape,
    cuboid_faces,
    ellipsoid,
    ellipsoid_shape,
    visual,
)

_DENSITY_RANGE = (250.0, 700.0)
_MASS_RANGE = (0.02, 0.3)


def _box(rng: np.random.Generator) -> tuple[Mesh, CollisionShape, float]:
    size = rng.uniform(0.04, 0.08, 3)
    mesh = Mesh.concat(list(cuboid_faces((0.0, 0.0, 0.5 * size[2]), size, cuts=2).values()))
    return mesh, box_shape((0.0, 0.0, 0.5 * size[2]), size), float(np.prod(size))


def _can(rng: np.random.Generator) -> tuple[Mesh, CollisionShape, float]:
    radius = rng.uniform(0.02, 0.03)
    height = rng.uniform(0.05, 0.08)
    rim = 0.003
    profile = np.array([[0.0, 0.0], [radius - rim, 0.0], [radius, rim], [radius, height - rim],
                        [radius - rim, height], [0.0, height]])
    mesh = Lathe(profile).mesh(32)
    shape = CollisionShape("cylinder", (radius, 0.5 * height), (0.0, 0.0, 0.5 * height))
    return mesh, shape, float(np.pi * radius**2 * height)


def _ball(rng: np.random.Generator) -> tuple[Mesh, CollisionShape, float]:
    radius = rng.uniform(0.02, 0.035)
    semi = (radius, radius, 0.8 * radius)
    centre = (0.0, 0.0, semi[2])
    mesh = ellipsoid(centre, semi, rows=12).mesh(24)
    return mesh, ellipsoid_shape(centre, semi), float(4.0 / 3.0 * np.pi * np.prod(semi))


_KINDS = {"box": _box, "can": _can, "ball": _ball}


def make_clutter(rng: np.random.Generator) -> ObjectAsset:
    """A random distractor drawn from ``rng``: kind, size, print and density (mass clamped to
    0.02–0.3 kg). Named ``clutter_<kind>``."""
    kind = str(rng.choice(list(_KINDS)))
    texture = tx.pattern_texture(rng, (128, 256))
    mesh, shape, volume = _KINDS[kind](rng)
    mass = float(np.clip(volume * rng.uniform(*_DENSITY_RANGE), *_MASS_RANGE))
    body = BodySpec("body", None, mass, (visual("background", mesh, texture),), (shape,))
    return ObjectAsset(f"clutter_{kind}", "clutter", (body,))
