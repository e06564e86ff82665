"""A cordless pistol drill standing on its battery.

Object frame: the battery pack's underside on z = 0, the drill pointing along +x, the motor
body's axis at z = 0.21 m in the xz plane. Parts: ``body`` (motor housing, a lathe about x with
an oval section), ``chuck`` (metal lathe at the front), ``handle`` (raked oval grip and the
trigger) and ``battery`` (box under the grip). 20.5 cm long, 24.7 cm tall, 1.0 kg; its centre of
mass lies over the battery's footprint so it stands.
"""

from __future__ import annotations

import numpy as np

from sparsedff.sim import textures as tx
from sparsedff.sim.assets import BodySpec, CollisionShape, ObjectAsset, VisualPart
from sparsedff.sim.objects.geometry import (
    Lathe,
    Mesh,
    atlas_uv,
    box_shape,
    capsule_profile,
    cuboid_faces,
    hull_shape,
    visual,
)
from sparsedff.transforms import axis_angle_to_matrix_np, matrix_to_quat_np, rotation_between_np

_AXIS_Z = 0.21
_TO_X = axis_angle_to_matrix_np((0.0, 1.0, 0.0), 0.5 * np.pi)
_BODY_PROFILE = np.array([
    [0.0, -0.100], [0.014, -0.0985], [0.024, -0.095], [0.031, -0.089], [0.035, -0.081],
    [0.037, -0.070], [0.037, -0.040], [0.036, -0.020], [0.034, 0.000], [0.031, 0.020],
    [0.029, 0.040], [0.028, 0.050], [0.025, 0.057], [0.018, 0.060], [0.0, 0.061],
])
_CHUCK_PROFILE = np.array([
    [0.0, 0.057], [0.019, 0.057], [0.020, 0.062], [0.020, 0.085], [0.018, 0.092],
    [0.014, 0.098], [0.010, 0.101], [0.005, 0.1035], [0.0, 0.1045],
])
_BODY_SCALE = (1.0, 0.86, 1.0)
_GRIP_BOTTOM = np.array([-0.045, 0.0, 0.03])
_GRIP_TOP = np.array([-0.03, 0.0, 0.185])
_GRIP_RADII = (0.016, 0.0135)
_BATTERY_CENTRE = (-0.026, 0.0, 0.021)
_BATTERY_SIZE = (0.095, 0.072, 0.042)
_YELLOW = (236, 186, 24)
_BLACK = (34, 34, 38)


def _body_texture(lathe: Lathe, shape: tuple[int, int]) -> np.ndarray:
    texels = lathe.texels(*shape)
    image = tx.plastic_texture(601, shape, _YELLOW)
    rubber = tx.rubber_texture(602, shape, _BLACK, 6.0)
    x = texels[..., 0]
    image = tx.blend(image, rubber, ((x < -0.082) | (x > 0.042)).astype(float))
    for side in (-1.0, 1.0):
        for k in range(6):
            xk = -0.075 + 0.0045 * k
            a = (xk, side * 0.032, _AXIS_Z - 0.012)
            b = (xk, side * 0.032, _AXIS_Z + 0.012)
            image = tx.paint_segment(image, texels, a, b, 0.0012, (20, 20, 20))
        logo = tx.label_decal("VOLTRA", (320, 110), _BLACK, (245, 245, 240), "rounded",
                              subtitle="18V  BRUSHLESS")
        right = (-side, 0.0, 0.0)
        image = tx.project_decal(image, texels, logo, (-0.012, side * 0.032, _AXIS_Z), right,
                                 (0.0, 0.0, 1.0), (0.07, 0.024))
    stripe = (0.02, 0.0, _AXIS_Z + 0.035), (-0.07, 0.0, _AXIS_Z + 0.037)
    image = tx.paint_segment(image, texels, *stripe, 0.004, (200, 40, 30))
    return tx.to_uint8(image)


def _body_parts() -> tuple[list[VisualPart], list[CollisionShape]]:
    body = Lathe(_BODY_PROFILE, scale=_BODY_SCALE, rotation=_TO_X, translation=(0, 0, _AXIS_Z))
    chuck = Lathe(_CHUCK_PROFILE, rotation=_TO_X, translation=(0, 0, _AXIS_Z))
    chuck_tex = tx.metal_texture(603, (128, 384), (150, 150, 156), grooves=14)
    chuck_tex = tx.blend(chuck_tex, tx.rubber_texture(604, (128, 384), _BLACK, 5.0),
                         np.broadcast_to((np.arange(128) > 80)[:, None], (128, 384)).astype(float))
    visuals = [visual("body", body.mesh(48), _body_texture(body, (384, 512))),
               visual("chuck", chuck.mesh(32), tx.to_uint8(chuck_tex))]
    coarse = Lathe(_BODY_PROFILE[::2], scale=_BODY_SCALE, rotation=_TO_X,
                   translation=(0, 0, _AXIS_Z)).mesh(16)
    chuck_shape = CollisionShape("cylinder", (0.02, 0.0235), (0.0805, 0.0, _AXIS_Z),
                                 tuple(matrix_to_quat_np(_TO_X, trace_first=True).tolist()))
    return visuals, [hull_shape(coarse.vertices), chuck_shape]


def _handle_parts() -> tuple[list[VisualPart], list[CollisionShape]]:
    axis = _GRIP_TOP - _GRIP_BOTTOM
    length = float(np.linalg.norm(axis))
    rotation = rotation_between_np((0.0, 0.0, 1.0), axis)
    centre = 0.5 * (_GRIP_TOP + _GRIP_BOTTOM)
    grip = Lathe(capsule_profile(_GRIP_RADII[0], length - 2 * _GRIP_RADII[0], 5),
                 scale=(1.0, _GRIP_RADII[1] / _GRIP_RADII[0], 1.0), rotation=rotation,
                 translation=tuple(centre))
    shape = (256, 256)
    texels = grip.texels(*shape)
    grip_image = tx.rubber_texture(605, shape, _BLACK, 5.0)
    back = np.array([-_GRIP_RADII[0], 0.0, 0.0])
    grip_image = tx.paint_segment(grip_image, texels, _GRIP_BOTTOM + back + [0, 0, 0.02],
                                  _GRIP_TOP + back - [0, 0, 0.04], 0.007, _YELLOW)
    trigger_image = tx.plastic_texture(606, shape, (190, 30, 30))
    unit = axis / length
    trigger_centre = _GRIP_BOTTOM + unit * 0.128 + np.array([0.019, 0.0, 0.0])
    trigger = Mesh.concat(list(cuboid_faces((0, 0, 0), (0.012, 0.011, 0.026)).values()))
    trigger = trigger.transformed(rotation, trigger_centre)
    mesh = Mesh.concat([atlas_uv(grip.mesh(24), 0, 2), atlas_uv(trigger, 1, 2)])
    texture = tx.to_uint8(np.concatenate([grip_image, trigger_image], axis=1))
    shapes = [box_shape(centre, (1.8 * _GRIP_RADII[0], 1.8 * _GRIP_RADII[1], length), rotation),
              box_shape(trigger_centre, (0.012, 0.011, 0.026), rotation)]
    return [visual("handle", mesh, texture)], shapes


def _battery_parts() -> tuple[list[VisualPart], list[CollisionShape]]:
    faces = cuboid_faces(_BATTERY_CENTRE, _BATTERY_SIZE, cuts=2)
    order = ("+x", "-x", "+y", "-y", "+z", "-z")
    tiles = []
    rng = np.random.default_rng(607)
    for k, key in enumerate(order):
        tile = tx.plastic_texture(608 + k, (128, 192), (48, 48, 52))
        if key in ("+y", "-y"):
            label = tx.label_decal("18V MAX", (192, 72), _YELLOW, _BLACK, "rounded",
                                   subtitle=f"{rng.integers(2, 6)}.0Ah  Li-ion")
            tile[20:92] = tx.blend(tile[20:92], label[..., :3], label[..., 3])
        elif key == "+x":
            for j in range(3):
                tile[30:42, 60 + 26 * j:72 + 26 * j] = tx.rgb((60, 220, 90))
            tile[70:100, 40:150] = tx.rgb((160, 160, 165))
        tiles.append(tile)
    mesh = Mesh.concat([atlas_uv(faces[key], k, len(order)) for k, key in enumerate(order)])
    texture = tx.to_uint8(tx.grain(np.concatenate(tiles, axis=1), rng, 0.03))
    return [visual("battery", mesh, texture)], [box_shape(_BATTERY_CENTRE, _BATTERY_SIZE)]


def make_drill() -> ObjectAsset:
    """The yellow and black "VOLTRA" drill, 1.0 kg."""
    visuals: list[VisualPart] = []
    shapes: list[CollisionShape] = []
    for build in (_body_parts, _handle_parts, _battery_parts):
        v, s = build()
        visuals += v
        shapes += s
    body = BodySpec("body", None, 1.0, tuple(visuals), tuple(shapes))
    return ObjectAsset("drill", "drill", (body,))
