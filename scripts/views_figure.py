"""Tile the four views of a scene directory (colour over depth) into one PNG for the docs.

Usage: .venv/bin/python scripts/views_figure.py SCENE_DIR OUT.png [SCALE]

SCALE (default 0.5) resizes the tiled image.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from PIL import Image

from sparsedff.scene.io import read_scene


def depth_image(depth: np.ndarray) -> np.ndarray:
    """(H, W) metres → (H, W, 3) uint8, histogram-equalised (near = yellow), no reading black."""
    valid = depth > 0
    out = np.zeros((*depth.shape, 3), dtype=np.uint8)
    if valid.any():
        t = np.zeros(depth.shape)
        t[valid] = 1.0 - np.argsort(np.argsort(depth[valid])) / max(int(valid.sum()) - 1, 1)
        out[valid] = (np.stack([t, t**0.5 * 0.8, 1 - t], -1)[valid] * 255).astype(np.uint8)
    return out


def main(scene_dir: str, out: str, scale: str = "0.5") -> None:
    scene = read_scene(Path(scene_dir))
    columns = [np.concatenate([v.color, depth_image(v.depth_m)], axis=0) for v in scene.views]
    image = Image.fromarray(np.concatenate(columns, axis=1))
    size = (round(image.width * float(scale)), round(image.height * float(scale)))
    image.resize(size, Image.Resampling.LANCZOS).save(out, optimize=True)


if __name__ == "__main__":
    main(*sys.argv[1:])
