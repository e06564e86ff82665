"""Synthetic RGBD views for the feature tests: a textured ball on a textured table, ray-cast.

World: metres, z up, table top z = 0 (a 0.8 m square), ball of radius 5 cm resting on it at the
origin. Cameras: OpenCV pinhole, looking at the ball from ~0.45 m. Colours are a function of
the world point, so every view sees the same texture.
"""

from __future__ import annotations

import numpy as np

from sparsedff.scene.types import RGBDView

BALL_CENTER = np.array([0.0, 0.0, 0.05])
BALL_RADIUS = 0.05


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4, 4) cam_to_world of an OpenCV camera at ``eye`` looking at ``target`` (world z up)."""
    f = (target - eye) / np.linalg.norm(target - eye)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    T = np.eye(4)
    T[:3, :3] = np.stack([r, d, f], axis=1)
    T[:3, 3] = eye
    return T


def _texture(p: np.ndarray, on_ball: np.ndarray) -> np.ndarray:
    ball = np.stack(
        [
            180 + 60 * np.sin(90 * p[:, 0]) * np.cos(70 * p[:, 2]),
            60 + 50 * np.sin(110 * p[:, 1] + 40 * p[:, 2]),
            40 + 30 * np.cos(130 * p[:, 2]),
        ],
        axis=1,
    )
    checker = ((np.floor(p[:, 0] / 0.04) + np.floor(p[:, 1] / 0.04)) % 2)[:, None]
    table = 90 + 80 * checker + np.array([[10.0, 20.0, 0.0]])
    return np.clip(np.where(on_ball[:, None], ball, table), 0, 255).astype(np.uint8)


def render_view(
    name: str,
    cam_to_world: np.ndarray,
    height: int = 96,
    width: int = 128,
    focal: float = 120.0,
) -> RGBDView:
    """Ray-cast the ball-on-table scene; depth 0 off the table; mask = ball pixels."""
    K = np.array([[focal, 0.0, (width - 1) / 2], [0.0, focal, (height - 1) / 2], [0.0, 0.0, 1.0]])
    vv, uu = np.mgrid[0:height, 0:width]
    ones = np.ones_like(uu, dtype=float)
    rays_cam = np.stack([(uu - K[0, 2]) / focal, (vv - K[1, 2]) / focal, ones], -1)
    rays = rays_cam.reshape(-1, 3) @ cam_to_world[:3, :3].T
    c = cam_to_world[:3, 3]
    oc = c - BALL_CENTER
    b = rays @ oc
    a = np.sum(rays * rays, axis=1)
    disc = b * b - a * (oc @ oc - BALL_RADIUS**2)
    with np.errstate(invalid="ignore"):
        t_ball = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
        t_plane = np.where(rays[:, 2] < 0, -c[2] / rays[:, 2], np.inf)
    p_plane = c + t_plane[:, None] * rays
    t_plane = np.where(np.all(np.abs(p_plane[:, :2]) < 0.4, axis=1), t_plane, np.inf)
    on_ball = t_ball < t_plane
    t = np.minimum(t_ball, t_plane)
    hit = np.isfinite(t)
    depth = np.where(hit, t, 0.0)
    p = c + np.where(hit, t, 0.0)[:, None] * rays
    color = _texture(p, on_ball)
    color[~hit] = 0
    return RGBDView(
        name=name,
        color=color.reshape(height, width, 3),
        depth_m=depth.reshape(height, width),
        K=K,
        cam_to_world=cam_to_world,
        mask=(on_ball & hit).reshape(height, width),
    )


CAMERA_EYES = (
    np.array([0.35, 0.25, 0.25]),
    np.array([-0.3, 0.3, 0.3]),
    np.array([-0.1, -0.4, 0.2]),
)
