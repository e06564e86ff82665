"""Render every library object at 640×480 and measure render time and back-projection accuracy.

Usage: .venv/bin/python scripts/measure_sim.py OUT_DIR > table.md

For each object, noise-free and with the default depth noise: per-view render time (colour,
depth and segmentation passes together, mean over the 4 views), and the distance of the
masked, fused points to the true visual surface (median and 90th percentile, mm).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from sparsedff.scene.geometry import fuse
from sparsedff.scene.io import read_scene
from sparsedff.sim.groundtruth import distance_to_surface, load_ground_truth, object_surface
from sparsedff.sim.objects import LIBRARY_NAMES, make_object
from sparsedff.sim.render import DepthNoise
from sparsedff.sim.tabletop import SceneRequest, render_scene


def main(out: str) -> None:
    root = Path(out)
    print("| object | render ms/view | settle s (sim) | points | median mm (no noise) | p90 mm (no noise) | median mm (noise) | p90 mm (noise) |")
    print("|---|---|---|---|---|---|---|---|")
    for i, name in enumerate(LIBRARY_NAMES):
        cells = []
        for noise in (0.0, DepthNoise().sigma_at_1m):
            art = 0 if make_object(name).articulated else None
            request = SceneRequest(object=name, yaw_deg=37.0 * i, articulation=art, depth_noise_m=noise)
            path = root / f"{name}_{noise}"
            gt = render_scene(request, path)
            cloud = fuse(read_scene(path), use_mask=True)
            dist = distance_to_surface(object_surface(load_ground_truth(path)), cloud.points) * 1000
            if noise == 0.0:
                cells += [f"{1000 * np.mean(gt['timing_s']['render_per_view']):.0f}", f"{gt['settle_s']:.2f}", f"{len(cloud)}"]
            cells += [f"{np.median(dist):.2f}", f"{np.quantile(dist, 0.9):.2f}"]
        print(f"| {name} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1])
