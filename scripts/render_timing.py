"""Time the renderer: start-up and each pass per view, medians over repeated renders.

Usage: .venv/bin/python scripts/render_timing.py [OBJECT] [REPEATS]
"""

from __future__ import annotations

import sys
import time

import numpy as np

import sparsedff  # noqa: F401  (selects the headless EGL backend before mujoco loads)
import mujoco
from sparsedff.sim.cameras import CameraRig
from sparsedff.sim.render import ViewRenderer
from sparsedff.sim.tabletop import SceneRequest, simulate


def main(name: str = "mug", repeats: str = "10") -> None:
    rig = CameraRig()
    table = simulate(SceneRequest(object=name), rig)
    t = time.perf_counter()
    renderer = ViewRenderer(table.model, rig.width, rig.height)
    startup = time.perf_counter() - t
    raw = renderer._renderer
    passes: dict[str, list[float]] = {"colour (shadows)": [], "depth": [], "segmentation": [], "all three": []}
    for _ in range(int(repeats)):
        for cam in range(rig.count):
            name_ = f"cam{cam}"
            t = time.perf_counter()
            renderer.render(table.data, name_)
            passes["all three"].append(time.perf_counter() - t)
            for label, enable, disable in (
                ("colour (shadows)", None, None),
                ("depth", raw.enable_depth_rendering, raw.disable_depth_rendering),
                ("segmentation", raw.enable_segmentation_rendering, raw.disable_segmentation_rendering),
            ):
                if enable:
                    enable()
                t = time.perf_counter()
                raw.update_scene(table.data, camera=name_, scene_option=renderer._option)
                raw.render()
                passes[label].append(time.perf_counter() - t)
                if disable:
                    disable()
    renderer.close()
    print(f"renderer start-up: {1000 * startup:.0f} ms ({mujoco.__version__}, {rig.width}x{rig.height})")
    for label, times in passes.items():
        print(f"{label}: median {1000 * np.median(times):.1f} ms/view over {len(times)} renders")


if __name__ == "__main__":
    main(*sys.argv[1:])
