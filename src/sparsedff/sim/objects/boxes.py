"""Cracker boxes: printed cardboard cuboids standing on their bottom face.

Object frame: the box stands on z = 0, centred on the z axis; x along the long horizontal
side, y along the short one. Parts: ``large_face`` (the ±y faces, x × z; front at −y, back at
+y), ``narrow_side`` (±x, y × z), ``top`` (+z) and ``bottom`` (−z). The two large faces share
one texture (front | back side by side), so do the two narrow sides. Collision: one box.
"""

from __future__ import annotations

import numpy as np

from sparsedff.sim.assets import BodySpec, ObjectAsset
from sparsedff.sim.box_print import BoxPrint, cracker_box_faces
from sparsedff.sim.objects.geometry import Mesh, atlas_uv, box_shape, cuboid_faces, visual


def make_cracker_box(name: str, size_m: tuple[float, float, float], mass: float,
                     style: BoxPrint) -> ObjectAsset:
    """A printed cracker box of outer ``size_m`` (x, y, z) metres and ``mass`` kg."""
    faces = cuboid_faces((0.0, 0.0, 0.5 * size_m[2]), size_m, cuts=4)
    prints = cracker_box_faces(style, size_m)
    large = Mesh.concat([atlas_uv(faces["-y"], 0, 2), atlas_uv(faces["+y"], 1, 2)])
    narrow = Mesh.concat([atlas_uv(faces["+x"], 0, 2), atlas_uv(faces["-x"], 1, 2)])
    visuals = (
        visual("large_face", large, np.concatenate([prints["front"], prints["back"]], axis=1)),
        visual("narrow_side", narrow, np.concatenate([prints["right"], prints["left"]], axis=1)),
        visual("top", faces["+z"], prints["top"]),
        visual("bottom", faces["-z"], prints["bottom"]),
    )
    body = BodySpec("body", None, mass, visuals, (box_shape((0, 0, 0.5 * size_m[2]), size_m),))
    return ObjectAsset(name, "box", (body,))


def make_box1() -> ObjectAsset:
    """Red "CRUNCHOS" box of square crackers, 16 × 6 × 21 cm, 0.4 kg."""
    style = BoxPrint("CRUNCHOS", (196, 34, 30), (250, 198, 38), (60, 20, 10), (224, 158, 68),
                     round_crackers=False, seed=11)
    return make_cracker_box("box1", (0.16, 0.06, 0.21), 0.4, style)


def make_box2() -> ObjectAsset:
    """Blue "WHEATLY" box of round crackers, 19 × 7 × 25 cm, 0.45 kg."""
    style = BoxPrint("WHEATLY", (34, 78, 160), (245, 130, 32), (15, 25, 60), (214, 170, 96),
                     round_crackers=True, seed=22)
    return make_cracker_box("box2", (0.19, 0.07, 0.25), 0.45, style)
