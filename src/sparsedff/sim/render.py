"""Offscreen RGB, depth and geom-id rendering with MuJoCo, and a Kinect-like depth noise model.

Importing :mod:`sparsedff` selects ``MUJOCO_GL=egl`` so this renders without a display.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt
from scipy.ndimage import gaussian_filter, maximum_filter, minimum_filter

from sparsedff.sim.builder import VISUAL_GROUP


@dataclass(frozen=True)
class RenderedView:
    """One camera's images.

    Attributes:
        color: (H, W, 3) uint8 RGB.
        depth_m: (H, W) float64 depth along the optical axis, metres; 0 where no geom is hit.
        geom: (H, W) int32 id of the visual geom seen at each pixel, −1 for none.
    """

    color: npt.NDArray[np.uint8]
    depth_m: npt.NDArray[np.float64]
    geom: npt.NDArray[np.int32]


class ViewRenderer:
    """Renders named cameras of a model; only visual geoms (group 1) and the table are drawn."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, shadows: bool = True) -> None:
        try:
            self._renderer = mujoco.Renderer(model, height=height, width=width)
        except mujoco.FatalError as exc:
            raise RuntimeError(
                f"MuJoCo could not create an OpenGL context ({exc}); without a display, set "
                "MUJOCO_GL=egl before mujoco is first imported (importing sparsedff first does)"
            ) from None
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = 0
        self._option.geomgroup[0] = 1
        self._option.geomgroup[VISUAL_GROUP] = 1
        self._shadows = shadows

    def render(self, data: mujoco.MjData, camera: str) -> RenderedView:
        r = self._renderer
        r.update_scene(data, camera=camera, scene_option=self._option)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self._shadows
        color = r.render().copy()
        r.enable_depth_rendering()
        r.update_scene(data, camera=camera, scene_option=self._option)
        depth = r.render().astype(np.float64)
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        r.update_scene(data, camera=camera, scene_option=self._option)
        seg = r.render()
        r.disable_segmentation_rendering()
        geom = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1).astype(np.int32)
        depth[geom < 0] = 0.0
        return RenderedView(color=color, depth_m=depth, geom=geom)

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> ViewRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class DepthNoise:
    """A time-of-flight sensor's depth errors, in the spirit of the Azure Kinect.

    * axial noise: Gaussian with σ(z) = ``sigma_at_1m`` · z², slightly spatially correlated
      (a 1-pixel Gaussian blur of white noise, rescaled to keep σ);
    * missing readings at depth discontinuities: where the 3×3 depth range exceeds
      ``edge_jump_m``, readings drop out with probability ``edge_dropout``;
    * random dropout of ``dropout`` of the remaining pixels;
    * a per-image depth offset, Gaussian with σ = ``bias_per_sigma`` · ``sigma_at_1m``: the
      residual of each sensor's calibration, which makes overlapping views disagree slightly,
      as real multi-camera captures do.

    ``sigma_at_1m == 0`` turns every effect off and returns the depth unchanged.
    """

    sigma_at_1m: float = 0.0015
    edge_jump_m: float = 0.03
    edge_dropout: float = 0.5
    dropout: float = 0.002
    bias_per_sigma: float = 1.0

    def apply(self, depth_m: npt.NDArray[np.float64], rng: np.random.Generator) -> npt.NDArray[np.float64]:
        """(H, W) clean depth (0 = none) → (H, W) noisy depth (0 = none)."""
        if self.sigma_at_1m <= 0.0:
            return depth_m.copy()
        valid = depth_m > 0
        white = gaussian_filter(rng.standard_normal(depth_m.shape), sigma=1.0)
        white /= white.std() + 1e-12
        bias = rng.normal(0.0, self.bias_per_sigma * self.sigma_at_1m)
        noisy = depth_m + bias + white * self.sigma_at_1m * depth_m**2
        filled = np.where(valid, depth_m, 0.0)
        far = np.where(valid, depth_m, np.inf)
        jump = maximum_filter(filled, size=3) - minimum_filter(far, size=3)
        edge = valid & (jump > self.edge_jump_m)
        drop = (edge & (rng.random(depth_m.shape) < self.edge_dropout)) | (rng.random(depth_m.shape) < self.dropout)
        return np.where(valid & ~drop, noisy, 0.0)
