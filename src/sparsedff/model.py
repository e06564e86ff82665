"""The trained SparseDFF model: its configuration and its directory format (DESIGN §3.5).

A model directory holds::

    MODEL/
      config.json           FitConfig, the resolved pruning δ, dimensions, software versions
      refine.safetensors    φ's weights (absent with --no-refine)
      source/cloud.safetensors   the pruned source cloud: points (N,3) float64, features (N,D)
                                 float32, view_id (N,) int64
      demo.json             the demo hand pose (DESIGN §3.3)

Everything is JSON or safetensors: nothing is ever unpickled.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from safetensors import SafetensorError, safe_open
from safetensors.numpy import save as safetensors_bytes

from sparsedff._version import __version__
from sparsedff.atomic import atomic_directory
from sparsedff.errors import InputError
from sparsedff.outputs import OutputKind, format_is
from sparsedff.field.refine import RefineConfig, TrainedRefiner, load_refiner, save_refiner
from sparsedff.hand.pose import HandPose, read_pose
from sparsedff.scene.clean import CloudConfig

MODEL_FORMAT = "sparsedff-model/1"
CONFIG_FILE = "config.json"
REFINE_FILE = "refine.safetensors"
CLOUD_FILE = "source/cloud.safetensors"
DEMO_FILE = "demo.json"

MODEL_OUTPUT = OutputKind(
    "model", "model directory", CONFIG_FILE, format_is(MODEL_FORMAT),
    files=frozenset({CONFIG_FILE, REFINE_FILE, CLOUD_FILE, DEMO_FILE}),
)
"""A model directory as an output (``fit --out``): its fixed files, so that models written
before the manifest existed are recognised too."""


class PruneConfig(BaseModel):
    """Feature-voting point pruning (paper §3.2)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = True
    """Prune at all (``--no-prune`` turns it off)."""
    keep_fraction: float = Field(0.8, gt=0.0, le=1.0)
    """Fraction of points kept: the paper drops the 20 % with the fewest votes."""
    radius_m: float = Field(0.01, gt=0.0)
    """Vote radius r, metres."""
    delta_quantile: float = Field(0.5, gt=0.0, lt=1.0)
    """δ is this quantile of the source's neighbour feature distances (so it follows the
    feature scale); the same δ is then used on every target scene."""
    mode: str = Field("feature", pattern="^(feature|geometric)$")
    """``feature`` votes as in the paper; ``geometric`` counts all neighbours, as the paper's
    released code does."""
    max_neighbors: int | None = Field(64, ge=1)
    """In a cloud denser than this many neighbours within r per point (no voxel down-sampling),
    only a random subset of the points votes (``sparsedff.field.prune.vote_pairs``): O(N) instead
    of O(N²) time and memory. The default 4 mm voxel clouds have 25–42 (the paper benchmark's
    156) and are voted exactly."""


class FieldConfig(BaseModel):
    """The kNN inverse-squared-distance field (DESIGN §1)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    k: int = Field(8, ge=1)
    """Nearest points that a query averages over."""
    cutoff_m: float = Field(0.05, gt=0.0)
    """Queries farther than this from every point blend toward a zero feature."""


class FitConfig(BaseModel):
    """Everything ``sparsedff fit`` needs to build a field; saved in ``config.json``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    backbone: str = "combined"
    """2D backbone name (``sparsedff.features.registry.BACKBONE_NAMES``) or a local DINOv2 directory."""
    backbone_options: dict[str, Any] = Field(default_factory=dict)
    """Options of the backbone's config (see ``sparsedff.features.registry.make_backbone``)."""
    cloud: CloudConfig = CloudConfig(use_mask=True, normals_radius_m=0.015)
    """Fusion and cleaning of the views. The object mask is used when the views have one, as
    the paper segments the object (SAM) in single-object scenes. The cloud's camera-facing
    normals (1.5 cm) are what the optimiser's optional inside term reads (``--inside-weight``);
    the features and the field do not use them."""
    refine: RefineConfig | None = RefineConfig()
    """The refinement network φ; ``None`` for ``--no-refine``."""
    prune: PruneConfig = PruneConfig()
    field: FieldConfig = FieldConfig()

    def with_iterations(self, iterations: int | None) -> FitConfig:
        """The same settings with ``iterations`` φ training iterations (``None``, or no φ:
        unchanged)."""
        if iterations is None or self.refine is None:
            return self
        return self.model_copy(update={"refine": self.refine.model_copy(update={"iterations": iterations})})


@dataclass(frozen=True)
class SourceCloud:
    """The pruned source cloud with its (refined) features.

    Attributes:
        points: (N, 3) float64 world points of the source scene, metres.
        features: (N, D) float32 features (refined when the model has φ).
        view_id: (N,) int64 view each point came from.
    """

    points: npt.NDArray[np.float64]
    features: npt.NDArray[np.float32]
    view_id: npt.NDArray[np.int64]


@dataclass(frozen=True)
class FieldModel:
    """A fitted model: what ``fit`` writes and ``transfer``/``corr`` read.

    Attributes:
        config: the fit configuration.
        feature_dim: C, the backbone's feature dimension.
        delta: the pruning δ resolved on the source (``None`` when pruning is off).
        refiner: φ, or ``None`` (``--no-refine``).
        source: the pruned source cloud.
        demo: the demonstrated hand pose on the source scene.
        info: provenance: scene path, timings, number of points, software versions.
    """

    config: FitConfig
    feature_dim: int
    delta: float | None
    refiner: TrainedRefiner | None
    source: SourceCloud
    demo: HandPose
    info: dict[str, Any]


def save_model(model: FieldModel, path: Path) -> None:
    """Write the model directory atomically (the previous one survives any failure).

    An existing ``path`` is replaced only if it is empty or a model directory and nothing
    else (:data:`MODEL_OUTPUT`); otherwise :class:`InputError` and nothing is touched.
    """
    meta = {
        "format": MODEL_FORMAT,
        "config": model.config.model_dump(mode="json"),
        "feature_dim": model.feature_dim,
        "delta": model.delta,
        "refined_dim": int(model.source.features.shape[1]),
        "info": {**model.info, "sparsedff": __version__},
    }
    with atomic_directory(Path(path), MODEL_OUTPUT) as tmp:
        (tmp / "source").mkdir()
        (tmp / CONFIG_FILE).write_text(json.dumps(meta, indent=2))
        if model.refiner is not None:
            save_refiner(model.refiner, tmp / REFINE_FILE)
        # serialised in memory, written by Python: a full disk is an OSError naming the output
        (tmp / CLOUD_FILE).write_bytes(safetensors_bytes({
            "points": np.ascontiguousarray(model.source.points, dtype=np.float64),
            "features": np.ascontiguousarray(model.source.features, dtype=np.float32),
            "view_id": np.ascontiguousarray(model.source.view_id, dtype=np.int64),
        }))
        model.demo.write(tmp / DEMO_FILE)


def load_model(path: Path) -> FieldModel:
    """Read and validate a model directory.

    Raises:
        InputError: naming the offending file for a missing or corrupt part, an unknown format,
            or parts that do not fit together (dimensions, architecture).
    """
    root = Path(path)
    if not root.is_dir():
        raise InputError(root, "model directory not found")
    config_path = root / CONFIG_FILE
    try:
        meta = json.loads(config_path.read_text())
    except FileNotFoundError:
        raise InputError(config_path, "missing (not a model directory?)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(config_path, f"malformed JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != MODEL_FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise InputError(config_path, f"unknown format {found!r}, expected {MODEL_FORMAT!r}")
    try:
        config = FitConfig.model_validate(meta["config"])
        feature_dim = int(meta["feature_dim"])
        refined_dim = int(meta["refined_dim"])
        delta = None if meta["delta"] is None else float(meta["delta"])
    except (KeyError, TypeError, ValueError, ValidationError) as exc:
        raise InputError(config_path, f"invalid model configuration ({_first_line(exc)})") from None
    if not _known_backbone(config.backbone):
        raise InputError(config_path, f"unknown backbone {config.backbone!r} (not a backbone name or an existing directory)")

    refiner = None
    if config.refine is not None:
        refiner = load_refiner(root / REFINE_FILE, config.refine)
        if refiner.in_dim != feature_dim or refiner.out_dim != refined_dim:
            raise InputError(
                root / REFINE_FILE,
                f"φ maps {refiner.in_dim} → {refiner.out_dim} features but the model expects "
                f"{feature_dim} → {refined_dim}",
            )
    elif refined_dim != feature_dim:
        raise InputError(config_path, "refined_dim differs from feature_dim without a refiner")

    source = _load_cloud(root / CLOUD_FILE, refined_dim)
    demo, _ = read_pose(root / DEMO_FILE)
    return FieldModel(config, feature_dim, delta, refiner, source, demo, dict(meta.get("info", {})))


def _load_cloud(path: Path, dim: int) -> SourceCloud:
    if not path.is_file():
        raise InputError(path, "missing")
    try:
        with safe_open(str(path), framework="numpy") as fh:
            arrays = {k: fh.get_tensor(k) for k in fh.keys()}
    except (SafetensorError, OSError, ValueError) as exc:
        raise InputError(path, f"not a valid safetensors file ({_first_line(exc)})") from None
    try:
        points = np.asarray(arrays["points"], dtype=np.float64)
        features = np.asarray(arrays["features"], dtype=np.float32)
        view_id = np.asarray(arrays["view_id"], dtype=np.int64)
    except KeyError as exc:
        raise InputError(path, f"missing tensor {exc}") from None
    n = len(points)
    if points.shape != (n, 3) or features.shape != (n, dim) or view_id.shape != (n,) or n == 0:
        raise InputError(
            path,
            f"inconsistent shapes: points {points.shape}, features {features.shape} "
            f"(expected (N, {dim})), view_id {view_id.shape}",
        )
    if not (np.isfinite(points).all() and np.isfinite(features).all()):
        raise InputError(path, "non-finite values")
    return SourceCloud(points, features, view_id)


def _known_backbone(name: str) -> bool:
    """Whether ``name`` is a registered backbone, a DINOv2 hub id or an existing directory."""
    from sparsedff.features.registry import BACKBONE_NAMES

    return name in BACKBONE_NAMES or name.startswith("facebook/dinov2") or Path(name).is_dir()


def _first_line(exc: Exception) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
