"""Settings of the refinement network φ and its contrastive training (paper §3.1):
:class:`RefineConfig`, one field per choice, each with its docstring (the network and trainer
are :mod:`sparsedff.field.refine`)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, PositiveInt

#: Configuration fields that change φ's computation (checked when loading weights).
ARCHITECTURE_FIELDS = ("hidden", "out_dim", "residual", "residual_scale", "input_norm")

PositiveFloat = Annotated[float, Field(gt=0)]


class RefineConfig(BaseModel):
    """Network sizes and training parameters of the refinement network φ (paper §3.1).

    The defaults are this implementation's (a CPU-sized residual network); the paper's released
    code uses the sizes in :meth:`paper_reference`.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)

    hidden: tuple[PositiveInt, ...] = (256,)
    """Hidden layer widths of φ's MLP, input side first (paper's released code: ``(3072,)``)."""

    out_dim: PositiveInt | None = None
    """Dimension D of the refined features; ``None`` = the input dimension C (paper: 768 = C)."""

    head_dim: PositiveInt = 64
    """Output dimension of the projection head g (a single linear layer; paper's code: 64)."""

    residual: bool = True
    """``True``: φ(f) = normalize(ẑPᵀ + α·MLP(ẑ)), the identity at initialisation (see the module
    docstring). ``False``: φ(f) = normalize(MLP(ẑ)), the paper's plain MLP."""

    residual_scale: PositiveFloat = 1.0
    """α, the weight of the MLP branch of the residual φ."""

    input_norm: Literal["none", "center", "scene-center", "standardize"] = "none"
    """Normalisation ẑ = (f − μ)/s of the input, with statistics of the training features:
    ``"none"`` (μ = 0, s = 1), ``"center"`` (μ = mean feature, s = one global RMS of the centred
    entries, which keeps the relative weight of the channels) or ``"standardize"`` (per-channel
    mean and standard deviation). ``"scene-center"`` is ``"center"`` with μ taken from each scene
    that :meth:`TrainedRefiner.apply` refines (its mean feature) instead of the source's; s stays
    the training one. ``"none"`` by measurement on the validation split (docs/correspondence.md):
    centring by the *source's* mean made φ lose 10–17 points of part accuracy against the naive
    field on cross-instance bowls (a target of another instance has another mean, which the
    centred, normalised features exaggerate); ``"none"`` loses at most 5 and keeps most of φ's
    re-posing gain; per-scene centring lost 21 on bowl1 → mug."""

    temperature: PositiveFloat = 0.02
    """τ of the contrastive loss (SimCLR: 0.07; the paper's released code: 0.007). 0.02 by
    measurement (module docstring): it generalised better to unseen features than 0.07."""

    learning_rate: PositiveFloat = 1e-3
    """Adam step size (paper's released code: 1e-4 for 20 000 iterations)."""

    iterations: PositiveInt = 2000
    """Training iterations (minibatches). The paper trains 20 000 on a GPU (≈ 300 s)."""

    batch_pairs: PositiveInt = 256
    """N, positive pairs per minibatch (2N items, 2(N − 1) negatives per anchor; paper §3.1). Fewer
    when the scene has fewer pairs."""

    positive_radius: PositiveFloat | Literal["auto"] = 0.01
    """Cross-view point pairs closer than this (metres) are positives (paper: 1 cm). ``"auto"``:
    ``auto_radius_factor`` × the median within-view nearest-neighbour spacing pooled over all
    views, capped at ``max_positive_radius`` (see :func:`resolve_positive_radius`)."""

    auto_radius_factor: PositiveFloat = 1.5
    """Multiple of the point spacing used by ``positive_radius="auto"``."""

    max_positive_radius: PositiveFloat = 0.01
    """Upper bound of the ``"auto"`` positive radius, metres (the paper's 1 cm)."""

    max_neighbors: PositiveInt | None = None
    """Keep at most this many nearest other-view points per point and view pair when finding
    positives (bounds memory on dense clouds); ``None`` = every pair within the radius."""

    max_pair_density: PositiveInt | None = 64
    """In a cloud with on average more than this many points within the positive radius of a
    point (no voxel down-sampling), positive pairs are searched among a random subset of the
    points, a fraction ``max_pair_density / mean`` of them (:func:`pair_candidates`): the search
    is O(N²) in a dense cloud (143 s for 200 k points on a 25 cm patch) while training draws only
    ``iterations × batch_pairs`` pairs. The default 4 mm voxel clouds have 25–42 and use every
    point. ``None`` = never."""

    exclude_radius_factor: Annotated[float, Field(ge=0)] | None = 2.0
    """Items whose points lie within this multiple of the positive radius of the anchor's point
    (other than its positive) are left out of the anchor's denominator: they are near-duplicates
    of the positive, not negatives. ``None`` or 0 = plain NT-Xent (only exact duplicates of the
    anchor's point are left out)."""

    min_pairs: PositiveInt = 32
    """Fewer cross-view positive pairs than this means the views do not overlap: an input error."""

    seed: int = 0
    """Seed of the weight initialisation and of the minibatch sampling (training is
    deterministic for a seed and thread count)."""

    threads: PositiveInt | None = 1
    """PyTorch intra-op threads for training and :meth:`TrainedRefiner.apply` (``None`` = leave the
    process setting). 1 by default, measured on the 2-core development machine (table in
    :mod:`sparsedff.field.threads`): a step (256 pairs, C = 220) takes 7.9 ms with 1 thread and
    5.4 ms with 2 on an idle machine, but 8.9 ms vs 69 ms while another process keeps a core
    busy; the whole trainer ran 110 iterations/s with 1 thread (165 with 2, idle). Choose 2
    only when the process has the machine to itself."""

    apply_batch: PositiveInt = 16384
    """Rows per forward pass in :meth:`TrainedRefiner.apply`."""

    @classmethod
    def paper_reference(cls, **overrides: object) -> RefineConfig:
        """The configuration of the paper's released code (C = 768 DINOv2 features): plain MLP
        768 → 3072 → 768, head 64, τ = 0.007, Adam 1e-4, 20 000 iterations, no input
        normalisation."""
        values: dict[str, object] = {
            "hidden": (3072,),
            "out_dim": 768,
            "head_dim": 64,
            "residual": False,
            "input_norm": "none",
            "temperature": 0.007,
            "learning_rate": 1e-4,
            "iterations": 20000,
        }
        values.update(overrides)
        return cls.model_validate(values)

    def architecture(self) -> dict[str, object]:
        """The fields that determine φ's computation, JSON-compatible."""
        dumped = self.model_dump(mode="json")
        return {name: dumped[name] for name in ARCHITECTURE_FIELDS}
