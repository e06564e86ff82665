"""Pictures of hands on point clouds, rendered by MuJoCo offscreen (``MUJOCO_GL=egl``).

The pictures of ``viz transfer`` (and the demo's report) draw the hand as its shaded visual
meshes, posed by our forward kinematics, and the cloud as small coloured spheres, from the same
viewpoint as the matplotlib pictures (:data:`~sparsedff.viz.render.ELEVATION_DEG`,
:data:`~sparsedff.viz.render.AZIMUTH_DEG`) and the interactive HTML reports
(:func:`view_direction`). Everything is in the scene's world frame, metres.

A picture is built from :class:`Surface` (a triangle mesh with one colour) and :class:`Dots`
(points drawn as spheres): the surfaces become static mesh geoms of a small MuJoCo model that
exists only for the picture, the dots are added to the rendered scene as extra geoms, so a
cloud of any size needs no model change.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from sparsedff.raster import caption
from sparsedff.viz.render import AZIMUTH_DEG, ELEVATION_DEG

#: MuJoCo's free-camera vertical field of view, degrees (``visual/global/fovy``'s default).
FOVY_DEG = 45.0


@dataclass(frozen=True)
class Surface:
    """A triangle mesh in the world frame: (V, 3) ``vertices`` (m), (F, 3) ``faces`` (vertex
    indices) and one ``rgb`` colour in [0, 1]."""

    vertices: npt.NDArray[np.float64]
    faces: npt.NDArray[np.int64]
    rgb: tuple[float, float, float]


@dataclass(frozen=True)
class Dots:
    """(N, 3) world ``points`` (m) drawn as spheres of ``radius_m`` with (N, 3) ``colors`` in [0, 1]."""

    points: npt.NDArray[np.float64]
    colors: npt.NDArray[np.float64]
    radius_m: float

    @classmethod
    def uniform(cls, points: npt.ArrayLike, rgb: Sequence[float], radius_m: float) -> Dots:
        """Dots of one colour."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return cls(p, np.tile(np.asarray(rgb, dtype=np.float64), (len(p), 1)), radius_m)


def posed_hand_mesh(hand: Any, pose: Any) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """The hand's visual meshes (:meth:`HandModel.surface_meshes`) at ``pose``, posed by our FK,
    as one mesh: (V, 3) world vertices and (F, 3) faces."""
    import torch

    p, R, q = pose.to_arrays(hand)
    with torch.no_grad():
        T = hand.forward(torch.as_tensor(p)[None], torch.as_tensor(R)[None], torch.as_tensor(q)[None])[0].numpy()
    vertices, faces, offset = [], [], 0
    for mesh in hand.surface_meshes():
        Tl = T[mesh.link]
        vertices.append(np.asarray(mesh.vertices, dtype=np.float64) @ Tl[:3, :3].T + Tl[:3, 3])
        faces.append(np.asarray(mesh.faces, dtype=np.int64) + offset)
        offset += len(mesh.vertices)
    if not vertices:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(vertices), np.concatenate(faces)


def hand_surface(hand: Any, pose: Any, rgb: tuple[float, float, float]) -> Surface:
    """The hand at ``pose`` as one :class:`Surface` of colour ``rgb``."""
    vertices, faces = posed_hand_mesh(hand, pose)
    return Surface(vertices, faces, rgb)


def view_direction(elevation_deg: float = ELEVATION_DEG, azimuth_deg: float = AZIMUTH_DEG) -> npt.NDArray[np.float64]:
    """(3,) unit vector from the point looked at toward the viewer, world frame: azimuth about
    +z from +x, elevation above the table (matplotlib's ``view_init`` convention)."""
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def dot_radius(points: npt.ArrayLike, scale: float = 0.9, floor_m: float = 0.0015) -> float:
    """A sphere radius that closes the gaps of a cloud: ``scale`` × the median distance of a
    point to its nearest neighbour, at least ``floor_m`` metres."""
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) < 2:
        return floor_m
    d, _ = cKDTree(p).query(p, k=2)
    return max(floor_m, scale * float(np.median(d[:, 1])))


def _model(surfaces: Sequence[Surface], size: tuple[int, int]) -> Any:
    """A MuJoCo model holding ``surfaces`` as static mesh geoms, a white sky and two lights."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.visual.global_.offwidth, spec.visual.global_.offheight = size
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT,
                     rgb1=[1, 1, 1], rgb2=[1, 1, 1], width=8, height=8)
    spec.worldbody.add_light(pos=[0, 0, 3], dir=[0.3, 0.2, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                             diffuse=[0.5, 0.5, 0.5], castshadow=False)
    for i, surface in enumerate(s for s in surfaces if len(s.faces)):
        mesh = spec.add_mesh(name=f"surface{i}", uservert=surface.vertices.ravel().tolist(),
                             userface=surface.faces.ravel().tolist())
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL  # open meshes are fine
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"surface{i}", rgba=[*surface.rgb, 1.0],
                                contype=0, conaffinity=0)
    return spec.compile()


def _add_dots(scene: Any, dots: Sequence[Dots]) -> None:
    """Append every dot to a rendered ``mujoco.MjvScene`` as a sphere geom (lit, slightly emissive)."""
    import mujoco

    eye = np.eye(3).ravel()
    for group in dots:
        size = np.array([group.radius_m, 0.0, 0.0])
        rgba = np.ones(4, dtype=np.float32)
        for point, colour in zip(group.points, group.colors, strict=True):
            geom = scene.geoms[scene.ngeom]
            rgba[:3] = colour
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_SPHERE, size, point, eye, rgba)
            geom.emission = 0.25
            scene.ngeom += 1


def render_view(
    surfaces: Sequence[Surface],
    dots: Sequence[Dots] = (),
    title: str = "",
    size: tuple[int, int] = (480, 400),
    elevation_deg: float = ELEVATION_DEG,
    azimuth_deg: float = AZIMUTH_DEG,
    fill: float = 0.9,
) -> npt.NDArray[np.uint8]:
    """An (H, W, 3) uint8 picture of ``surfaces`` and ``dots`` (world frame) seen from
    ``elevation_deg`` / ``azimuth_deg`` (:func:`view_direction`), framed so that the bounding
    sphere of everything fills ``fill`` of the picture's height; ``title`` on a band at the top."""
    import mujoco

    width, height = size
    model = _model(surfaces, size)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    parts = [s.vertices for s in surfaces if len(s.vertices)] + [d.points for d in dots if len(d.points)]
    everything = np.concatenate(parts) if parts else np.zeros((1, 3))
    lo, hi = everything.min(0), everything.max(0)
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
    camera = mujoco.MjvCamera()
    camera.lookat[:] = (lo + hi) / 2
    camera.distance = radius / np.sin(np.radians(FOVY_DEG) / 2) / fill
    # MuJoCo's free camera: azimuth/elevation of the viewing direction (toward the point), so
    # the viewer sits at the opposite azimuth and, looking down, at a negative elevation.
    camera.azimuth, camera.elevation = azimuth_deg + 180.0, -elevation_deg
    renderer = mujoco.Renderer(model, height=height, width=width,
                               max_geom=model.ngeom + sum(len(d.points) for d in dots) + 16)
    try:
        renderer.update_scene(data, camera=camera)
        _add_dots(renderer.scene, dots)
        image = renderer.render().copy()
    finally:
        renderer.close()
    return caption(image, title, background=(255, 255, 255), ink=(0, 0, 0)) if title else image
