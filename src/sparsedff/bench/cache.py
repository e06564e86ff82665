"""The on-disk cache of the benchmarks: rendered scenes, cleaned clouds, raw backbone features
and trained φ (:class:`SceneCache`; used by ``bench corr``, ``bench run``, ``bench perf`` and
``bench scaling``).

Every scene is rendered once into two sibling directories: ``scene/`` (what a robot would
have: ``scene.json`` and the images) and ``eval/`` (``gt.json`` and the label images, moved out
of the scene directory). The method code only ever reads ``scene/``; only the evaluation reads
``eval/`` (:meth:`CachedScene.ground_truth`). Entries are keyed by a hash of everything that
determines them, so a sweep of settings renders and extracts nothing twice, and several
workers may share one cache.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sparsedff.atomic import atomic_file, write_bytes
from sparsedff.model import FitConfig
from sparsedff.scene.geometry import PointCloud
from sparsedff.sim.tabletop import SceneRequest


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:20]


@dataclass(frozen=True)
class CachedScene:
    """A rendered scene in the cache: ``scene_dir`` for the method, ``eval_dir`` for scoring."""

    key: str
    request: SceneRequest
    scene_dir: Path
    eval_dir: Path

    def ground_truth(self) -> dict[str, Any]:
        """The scene's parsed ``gt.json`` (evaluation side; :func:`sparsedff.sim.handsim.load_gt`)."""
        from sparsedff.sim.handsim import load_gt

        return load_gt(self.eval_dir)


class SceneCache:
    """Scenes, cleaned clouds and raw features under ``root`` (created on demand).

    Layout: ``scenes/<key>/{scene,eval}/`` (and ``request.json``), ``clouds/<scene key>-<cloud
    key>.npz``, ``features/<scene key>-<cloud key>-<backbone key>.npz`` (no pickles),
    ``refiners/<key>.{safetensors,json}``. Files are written atomically; a scene is rendered
    into a private temporary directory that is renamed into place when complete (not
    :func:`sparsedff.atomic.atomic_directory`, which would replace an entry that another worker
    finished meanwhile and may be reading: here the first one stays).
    """

    def __init__(self, root: Path, log: Callable[[str], None] | None = None) -> None:
        self.root = Path(root)
        self.log = log or (lambda _msg: None)

    # scenes --------------------------------------------------------------------------------
    def scene(self, request: SceneRequest, masks: bool = True, perturbation: Any = None) -> CachedScene:
        """Render the request once; later calls return the cached directories.

        ``masks=False`` gives the method a scene without object masks (what a cluttered
        scene offers a robot without segmentation); the masks stay in ``eval/`` as labels.
        ``perturbation`` (a :class:`~sparsedff.bench.perturb.SensorPerturbation`) damages the
        method's copy (dropped views, calibration error); ``eval/`` keeps the truth.
        """
        from sparsedff.sim.tabletop import render_scene

        faults = perturbation.model_dump() if perturbation is not None and perturbation.active else None
        key = _digest({**request.model_dump(mode="json"), **({} if masks else {"masks": False}),
                       **({"perturbation": faults} if faults else {})})
        final = self.root / "scenes" / key
        entry = CachedScene(key, request, final / "scene", final / "eval")
        if (final / "scene" / "scene.json").is_file() and (final / "eval" / "gt.json").is_file():
            return entry
        tmp = self.root / "scenes" / f"{key}.tmp-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        self.log(f"render {request.object} yaw {request.yaw_deg:.0f}° noise {request.depth_noise_m:g}")
        render_scene(request, tmp / "scene")
        (tmp / "eval").mkdir()
        shutil.move(str(tmp / "scene" / "gt.json"), str(tmp / "eval" / "gt.json"))
        shutil.move(str(tmp / "scene" / "gt"), str(tmp / "eval" / "gt"))
        if not masks:
            _drop_masks(tmp / "scene")
        if faults:
            _perturb(tmp / "scene", perturbation, request.seed)
        write_bytes(tmp / "request.json", json.dumps(request.model_dump(mode="json"), indent=1).encode())
        if (final / "scene" / "scene.json").is_file() and (final / "eval" / "gt.json").is_file():
            shutil.rmtree(tmp, ignore_errors=True)  # another process finished the same scene meanwhile
            return entry
        shutil.rmtree(final, ignore_errors=True)  # an incomplete leftover
        try:
            tmp.rename(final)
        except OSError:  # another process finished the same scene first: keep theirs
            shutil.rmtree(tmp, ignore_errors=True)
            if not (final / "eval" / "gt.json").is_file():
                raise
        return entry

    # clouds --------------------------------------------------------------------------------
    def cloud(self, entry: CachedScene, config: FitConfig) -> tuple[PointCloud, tuple[str, ...]]:
        """The method's cleaned cloud of a scene (as :func:`sparsedff.pipeline.fit` builds it)
        and the scene's view names."""
        ckey = _digest(config.cloud.model_dump(mode="json"))
        path = self.root / "clouds" / f"{entry.key}-{ckey}.npz"
        if path.is_file():
            with np.load(path, allow_pickle=False) as z:
                normals = z["normals"] if "normals" in z.files else None
                cloud = PointCloud(z["points"], z["colors"], z["view_id"], z["pixel"], normals)
                return cloud, tuple(str(n) for n in z["view_names"])
        from sparsedff.pipeline import cleaned_cloud
        from sparsedff.scene.io import read_scene

        scene = read_scene(entry.scene_dir)
        cloud = cleaned_cloud(scene, config)
        names = tuple(v.name for v in scene.views)
        arrays = {"points": cloud.points, "colors": cloud.colors, "view_id": cloud.view_id, "pixel": cloud.pixel, "view_names": np.array(names)}
        if cloud.normals is not None:
            arrays["normals"] = cloud.normals
        _save_npz(path, arrays)
        return cloud, names

    # raw features --------------------------------------------------------------------------
    def features(self, entry: CachedScene, config: FitConfig, device: Any = "cpu") -> tuple[PointCloud, npt.NDArray[np.float32], dict[str, Any]]:
        """(cloud, raw backbone features, resolved backbone options) of a scene for a config (a
        network backbone computes them on ``device``; the cache does not tell the devices apart)."""
        from sparsedff.features.registry import backbone_options
        from sparsedff.pipeline import backbone_on

        backbone = backbone_on(config, device)
        options = backbone_options(backbone)
        cloud, _ = self.cloud(entry, config)
        ckey = _digest(config.cloud.model_dump(mode="json"))
        bkey = _digest({"backbone": config.backbone, "options": options})
        path = self.root / "features" / f"{entry.key}-{ckey}-{bkey}.npz"
        if path.is_file():
            with np.load(path, allow_pickle=False) as z:
                return cloud, np.ascontiguousarray(z["features"], dtype=np.float32), options
        from sparsedff.features.base import lift
        from sparsedff.scene.io import read_scene

        self.log(f"features {config.backbone} on {entry.request.object}")
        raw = lift(read_scene(entry.scene_dir), cloud, backbone)
        _save_npz(path, {"features": raw})
        return cloud, np.ascontiguousarray(raw, dtype=np.float32), options

    # trained φ ---------------------------------------------------------------------------
    def load_refiner(self, key: str, config: Any) -> tuple[Any, float] | None:
        """A φ trained earlier under ``key`` (and its training seconds), or ``None``."""
        from sparsedff.field.refine import load_refiner

        path = self.root / "refiners" / f"{key}.safetensors"
        meta = path.with_suffix(".json")
        if not (path.is_file() and meta.is_file()):
            return None
        return load_refiner(path, config), float(json.loads(meta.read_text())["train_s"])

    def save_refiner(self, key: str, refiner: Any, train_s: float) -> None:
        """Keep a trained φ (safetensors) with its training time, for later runs."""
        from sparsedff.field.refine import save_refiner

        path = self.root / "refiners" / f"{key}.safetensors"
        path.parent.mkdir(parents=True, exist_ok=True)
        save_refiner(refiner, path)
        write_bytes(path.with_suffix(".json"), json.dumps({"train_s": train_s, "config": refiner.config.model_dump(mode="json")}).encode())


def _drop_masks(scene_dir: Path) -> None:
    """Rewrite a scene directory without its views' object masks."""
    from dataclasses import replace

    from sparsedff.scene.io import read_scene, write_scene

    scene = read_scene(scene_dir)
    bare = replace(scene, views=tuple(replace(v, mask=None) for v in scene.views))
    shutil.rmtree(scene_dir)
    write_scene(bare, scene_dir)


def _perturb(scene_dir: Path, perturbation: Any, seed: int) -> None:
    """Rewrite a scene directory with sensor faults (:func:`sparsedff.bench.perturb.perturb_scene`)."""
    from sparsedff.bench.perturb import perturb_scene
    from sparsedff.scene.io import read_scene, write_scene

    damaged = perturb_scene(read_scene(scene_dir), perturbation, seed)
    shutil.rmtree(scene_dir)
    write_scene(damaged, scene_dir)


def _save_npz(path: Path, arrays: dict[str, Any]) -> None:
    with atomic_file(path) as tmp:  # a unique temporary name per call: workers may share a cache
        np.savez(tmp, **arrays)
