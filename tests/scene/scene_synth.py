"""Analytic synthetic scenes shared by the scene tests.

A bounded table plane z = 0 and a floating sphere, ray-cast with numpy from random cameras at
the table corners (OpenCV convention, exact float64 depth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparsedff.scene import PointCloud, RGBDView, Scene, Workspace

TABLE_HALF_M = 0.25
WORKSPACE = Workspace(min=(-0.15, -0.15, -0.02), max=(0.15, 0.15, 0.25))


@dataclass(frozen=True)
class SynthScene:
    """A synthetic scene and the analytic geometry it was rendered from."""

    scene: Scene
    center: np.ndarray
    radius: float


def look_at(eye: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """(4, 4) OpenCV cam_to_world for a camera at ``eye`` looking at ``target``, world z up."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def random_K(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    fx = width * rng.uniform(0.9, 1.3)
    return np.array(
        [
            [fx, 0.0, width / 2 + rng.uniform(-3, 3)],
            [0.0, fx * rng.uniform(0.95, 1.05), height / 2 + rng.uniform(-3, 3)],
            [0.0, 0.0, 1.0],
        ]
    )


def random_rigid(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation (QR of a Gaussian, det +1) and translation in ±1 m."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    T = np.eye(4)
    T[:3, :3] = q
    T[:3, 3] = rng.uniform(-1, 1, 3)
    return T


def render(
    K: np.ndarray, cam_to_world: np.ndarray, width: int, height: int, center: np.ndarray,
    radius: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast the table and sphere → (colour uint8 RGB, depth float64 m, sphere mask)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    d_cam = np.stack([x, y, np.ones_like(x)], axis=-1)
    R, o = cam_to_world[:3, :3], cam_to_world[:3, 3]
    d = d_cam @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t_plane = np.where(d[..., 2] < 0, -o[2] / d[..., 2], np.inf)
    hit = o + t_plane[..., None] * d
    t_plane = np.where(np.all(np.abs(hit[..., :2]) <= TABLE_HALF_M, axis=-1), t_plane, np.inf)
    oc = o - center
    a = np.sum(d * d, axis=-1)
    b = d @ oc
    c = oc @ oc - radius**2
    disc = b * b - a * c
    with np.errstate(invalid="ignore"):
        t_sphere = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
    t_sphere = np.where(t_sphere > 0, t_sphere, np.inf)
    on_sphere = t_sphere < t_plane
    t = np.minimum(t_sphere, t_plane)
    valid = np.isfinite(t)
    depth = np.where(valid, t, 0.0)
    point = o + np.where(valid, t, 0.0)[..., None] * d
    checker = (np.floor(point[..., 0] / 0.02) + np.floor(point[..., 1] / 0.02)) % 2
    table_rgb = np.where(checker[..., None] > 0, [200, 180, 150], [90, 70, 40])
    normal = (point - center) / radius
    sphere_rgb = np.clip((normal + 1.0) * 127.5, 0, 255)
    color = np.where(on_sphere[..., None], sphere_rgb, table_rgb)
    color = np.where(valid[..., None], color, 0).astype(np.uint8)
    return color, depth, on_sphere & valid


def make_synth(
    rng: np.random.Generator,
    *,
    n_views: int = 4,
    width: int = 80,
    height: int = 60,
    masks: bool = True,
    workspace: Workspace | None = WORKSPACE,
) -> SynthScene:
    """Cameras at the four table corners (jittered azimuth, elevation, distance and roll)."""
    radius = 0.04
    center = np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), 0.05])
    views = []
    for i in range(n_views):
        azimuth = np.radians(45.0 + 90.0 * i + rng.uniform(-15, 15))
        elevation = np.radians(rng.uniform(35, 60))
        dist = rng.uniform(0.45, 0.7)
        eye = dist * np.array(
            [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
             np.sin(elevation)]
        )
        target = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), 0.03])
        T = look_at(eye, target, rng.uniform(-0.2, 0.2))
        K = random_K(rng, width, height)
        color, depth, mask = render(K, T, width, height, center, radius)
        views.append(
            RGBDView(
                name=f"cam{i}", color=color, depth_m=depth, K=K, cam_to_world=T,
                mask=mask if masks else None,
            )
        )
    return SynthScene(
        scene=Scene(views=tuple(views), workspace=workspace, depth_unit_m=0.001),
        center=center,
        radius=radius,
    )


def expected_points(cloud: PointCloud, scene: Scene) -> np.ndarray:
    """World points recomputed from each point's (view_id, pixel): the correspondence."""
    out = np.empty_like(cloud.points)
    for i, view in enumerate(scene.views):
        sel = cloud.view_id == i
        u, v = cloud.pixel[sel, 0], cloud.pixel[sel, 1]
        z = view.depth_m[v, u]
        K = view.K
        y = (v - K[1, 2]) / K[1, 1]
        x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
        cam = np.stack([x * z, y * z, z], axis=1)
        out[sel] = cam @ view.cam_to_world[:3, :3].T + view.cam_to_world[:3, 3]
    return out
