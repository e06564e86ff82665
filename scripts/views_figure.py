"""Tile the four views of a scene directory (colour over depth) into one PNG for the docs.

Usage: .venv/bin/python scripts/views_figure.py SCENE_DIR OUT.png
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from PIL import Image

from sparsedff.scene.io import read_scene


def depth_image(depth: np.ndarray) -> np.ndarray:
    """(H, W) metres → (H, W, 3) uint8, near bright, no reading black."""
    valid = depth > 0
    out = np.zeros((*depth.shape, 3), dtype=np.uint8)
    if valid.any():
        lo, hi = np.quantile(depth[valid], [0.01, 0.99])
        t = np.clip((hi - depth) / max(hi - lo, 1e-6), 0, 1)
        out[valid] = (np.stack([t, t**0.5 * 0.8, 1 - t], -1)[valid] * 255).astype(np.uint8)
    return out


def main(scene_dir: str, out: str) -> None:
    scene = read_scene(Path(scene_dir))
    columns = [np.concatenate([v.color, depth_image(v.depth_m)], axis=0) for v in scene.views]
    Image.fromarray(np.concatenate(columns, axis=1)).save(out)


if __name__ == "__main__":
    main(*sys.argv[1:])
