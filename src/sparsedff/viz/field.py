"""``sparsedff viz field``: what the field looks like, for a fitted model and optionally a target.

Pictures (PNG, under ``out``):

* ``source_raw.png`` / ``source_refined.png`` — the source cloud coloured by a PCA of the raw
  backbone features and of the refined features (each PCA fitted jointly on source and target,
  so colours compare across scenes);
* ``source_pruning.png`` — the refined colours of the kept points, the pruned points in red;
* ``target_raw.png`` / ``target_refined.png`` — the same for the target;
* ``similarity.png`` — every source and target point coloured by the L1 difference of its
  feature to the demo region's (the mean feature of the source points within
  ``region_radius_m`` of the demo's fingertips): yellow = low difference, as the paper's
  energy fields;
* ``field.png`` — all of them in one picture.

With ``ply=True`` the coloured clouds are also written as PLY (``*_raw.ply``, ``*_refined.ply``)
for MeshLab or Open3D. The pictures read the source scene (``model.info["scene"]`` unless
given) to show the raw features and the pruned points, which the model does not store.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from sparsedff.errors import InputError
from sparsedff.model import FieldModel
from sparsedff.scene.geometry import PointCloud
from sparsedff.scene.types import Scene
from sparsedff.viz.colors import PRUNED_RGB, pca_colors, similarity_colors
from sparsedff.viz.html import field_html
from sparsedff.viz.render import cloud_image, grid, save_png


@dataclass(frozen=True)
class _Side:
    """One scene's cleaned cloud, raw and refined features, and pruning mask."""

    cloud: PointCloud
    raw: npt.NDArray[np.float32]
    refined: npt.NDArray[np.float32]
    kept: npt.NDArray[np.bool_]


def _side(model: FieldModel, scene: Scene) -> _Side:
    from sparsedff.pipeline import pruning_mask, raw_features

    cloud, raw, _, _ = raw_features(scene, model.config)
    if raw.shape[1] != model.feature_dim:
        raise InputError(scene.label, f"backbone gives {raw.shape[1]} features, the model expects {model.feature_dim}")
    refined = raw if model.refiner is None else model.refiner.apply(raw)
    return _Side(cloud, raw, refined, pruning_mask(model, cloud, refined))


def demo_region_feature(model: FieldModel, radius_m: float = 0.04) -> npt.NDArray[np.float64]:
    """(D,) mean refined feature of the source points within ``radius_m`` of the demo hand's
    fingertips (:meth:`HandModel.fingertip_indices`; the nearest 50 points if none is that close)."""
    import torch

    from sparsedff.hand.hands import recorded_hand

    hand = recorded_hand(model.info)
    p, R, q = model.demo.to_arrays(hand)
    with torch.no_grad():
        T = hand.forward(torch.as_tensor(p)[None], torch.as_tensor(R)[None], torch.as_tensor(q)[None])[0]
    tips = T[hand.fingertip_indices(), :3, 3].numpy()
    d = np.linalg.norm(model.source.points[:, None, :] - tips[None], axis=-1).min(1)
    near = d < radius_m
    if not near.any():
        near = np.argsort(d)[:50]
    return model.source.features[near].astype(np.float64).mean(0)


@dataclass(frozen=True)
class FieldViews:
    """What the field pictures show: per scene (``source``, ``target``) the cleaned cloud with
    its raw and refined features and pruning mask, their joint-PCA colours, and the demo
    region's reference feature."""

    sides: dict[str, _Side]
    raw_colors: dict[str, npt.NDArray[np.float64]]
    refined_colors: dict[str, npt.NDArray[np.float64]]
    reference: npt.NDArray[np.float64]


def field_views(model: FieldModel, source: Scene, target: Scene | None = None) -> FieldViews:
    """Compute :class:`FieldViews` for a model, its source scene and an optional target."""
    sides = {"source": _side(model, source)}
    if target is not None:
        sides["target"] = _side(model, target)
    names = list(sides)
    raw = dict(zip(names, pca_colors([sides[n].raw for n in names]), strict=True))
    refined = dict(zip(names, pca_colors([sides[n].refined for n in names]), strict=True))
    return FieldViews(sides, raw, refined, demo_region_feature(model))


def field_pictures(
    model: FieldModel,
    out: Path,
    source: Scene,
    target: Scene | None = None,
    ply: bool = False,
    size: tuple[int, int] = (480, 400),
    html: bool = False,
) -> list[Path]:
    """Write the pictures of the module docstring into ``out`` (created; other files in it are
    left alone); returns their paths. ``html`` adds ``field.html``, the interactive report
    (:func:`sparsedff.viz.html.field_html`)."""
    from sparsedff.outputs import output_folder
    from sparsedff.scene.export import write_cloud_ply

    out = output_folder(Path(out))
    views = field_views(model, source, target)
    sides, raw_colors, refined_colors, reference = views.sides, views.raw_colors, views.refined_colors, views.reference

    written: list[Path] = []
    panels = []

    def save(name: str, image: np.ndarray) -> None:
        written.append(save_png(image, out / f"{name}.png"))
        panels.append(image)

    for name, side in sides.items():
        save(f"{name}_raw", cloud_image(side.cloud.points, raw_colors[name], f"{name}: raw features (PCA)", size))
        save(f"{name}_refined", cloud_image(side.cloud.points, refined_colors[name], f"{name}: refined features (PCA)", size))
        if name == "source":
            kept = side.kept
            pruned = side.cloud.points[~kept]
            save("source_pruning", cloud_image(
                side.cloud.points[kept], refined_colors[name][kept],
                f"source: pruned {int((~kept).sum())} of {len(kept)} points (red)", size,
                overlay=(pruned, np.tile(PRUNED_RGB, (len(pruned), 1)))))
        if ply:
            for kind, colours in (("raw", raw_colors[name]), ("refined", refined_colors[name])):
                path = out / f"{name}_{kind}.ply"
                write_cloud_ply(replace(side.cloud, colors=(255 * colours).round().astype(np.uint8)), path)
                written.append(path)
    sim_images = []
    for name, side in sides.items():
        colours, _ = similarity_colors(side.refined[side.kept], reference)
        sim_images.append(cloud_image(side.cloud.points[side.kept], colours,
                                      f"{name}: similarity to the demo region (yellow = close)", size))
    similarity = np.concatenate(sim_images, axis=1)
    written.append(save_png(similarity, out / "similarity.png"))
    panels.extend(sim_images)
    written.append(save_png(grid(panels, 3), out / "field.png"))
    if html:
        written.append(field_html(model, views, out / "field.html"))
    return written
