"""The settings models of ``fit`` and ``transfer``: each command's options, checked once (issue 15).

A command builds its model from its options and turns a ``ValidationError`` into the one-line
error with :func:`settings_of`; the model then gives the library's configs
(:class:`~sparsedff.pipeline.FitConfig`, :class:`~sparsedff.hand.optimize.OptimizeConfig`,
:class:`~sparsedff.hand.init.InitConfig`). Range checks live here, not in typer's ``min=``.
The other commands have theirs beside the code they drive:
:class:`~sparsedff.end_to_end.DemoSettings` (``demo``),
:class:`~sparsedff.bench.run_config.RunSettings` (``bench run``),
:class:`~sparsedff.bench.corr.CorrScope` (``bench corr``),
:class:`~sparsedff.sim.tabletop.SceneRequest` (``sim scene``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from sparsedff.methods import DEFAULT_METHOD, get_method, method_from_switches, registered_method
from sparsedff.validation import option_error

if TYPE_CHECKING:
    from sparsedff.hand.init import InitConfig
    from sparsedff.hand.optimize import OptimizeConfig
    from sparsedff.pipeline import FitConfig

_Model = TypeVar("_Model", bound=BaseModel)


def settings_of(model: type[_Model], flags: Mapping[str, str] | None = None, **options: Any) -> _Model:
    """``model(**options)``, a ``ValidationError`` becoming ``InputError`` naming the flag
    (:func:`~sparsedff.validation.option_error`; ``flags`` maps the fields not named after their
    flag)."""
    try:
        return model(**options)
    except ValidationError as exc:
        raise option_error(exc, flags) from None


class FitSettings(BaseModel):
    """``sparsedff fit``'s options that choose the fit (the paths are checked by their readers)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    method: str = DEFAULT_METHOD
    """The named method (:data:`sparsedff.methods.METHODS`) whose switches the fit starts from."""
    refine: bool = True
    """Train the refinement network φ (``--no-refine`` turns it off whatever the method)."""
    prune: bool = True
    """Feature-voting pruning (``--no-prune`` turns it off whatever the method)."""
    backbone: str | None = None
    """2D backbone name or a local DINOv2 directory (``None``: the configured default)."""
    weights: str | None = None
    """The torch.hub weights file of a ``dinov2-vit*14`` backbone (``DinoV2Config.weights``)."""
    iterations: int | None = Field(None, ge=1)
    """φ training iterations (``None``: :class:`~sparsedff.field.refine.RefineConfig`'s)."""
    seed: int | None = None
    """φ training seed (``None``: :class:`~sparsedff.field.refine.RefineConfig`'s)."""
    align_views: bool = False
    """Refine the views' calibration by multi-view ICP before fusing (``CloudConfig.align_views``)."""

    _method = field_validator("method")(registered_method)

    def fit_config(self) -> FitConfig:
        """The :class:`~sparsedff.pipeline.FitConfig` of these settings."""
        chosen = get_method(self.method)
        config = method_from_switches(chosen.refine and self.refine, chosen.prune and self.prune).fit_config()
        updates: dict[str, object] = {}
        if self.backbone is not None:
            updates["backbone"] = self.backbone
        if self.weights is not None:  # absolute: the model records it, and transfer reads it from anywhere
            updates["backbone_options"] = {**config.backbone_options, "weights": str(Path(self.weights).expanduser().resolve())}
        refine_updates = {k: v for k, v in (("iterations", self.iterations), ("seed", self.seed)) if v is not None}
        if config.refine is not None and refine_updates:
            updates["refine"] = config.refine.model_copy(update=refine_updates)
        if self.align_views:
            updates["cloud"] = config.cloud.model_copy(update={"align_views": True})
        return config.model_copy(update=updates)


class TransferSettings(BaseModel):
    """``sparsedff transfer``'s options that choose the optimisation (``None``: the default of
    :class:`~sparsedff.hand.optimize.OptimizeConfig` or :class:`~sparsedff.hand.init.InitConfig`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    restarts: int | None = Field(None, ge=1)
    """B, restarts optimised as one batch."""
    iterations: int | None = Field(None, ge=0)
    """Adam iterations (paper §4: 300)."""
    seed: int | None = None
    """Seed of the initialisation and of the penetration subset."""
    feature_init: bool = True
    """The feature-guided rigid initial guess (``--no-feature-init``: around-the-cloud only)."""
    surface_distance: float | None = Field(None, ge=0)
    """λdist of the surface-distance term, per metre (0: the paper's energy)."""
    joint_prior: float | None = Field(None, ge=0)
    """λprior of the joint-prior term, per radian (0: off)."""
    inside: float | None = Field(None, ge=0)
    """λin of the inside term, per metre (0: off; ``EnergyWeights.inside``)."""
    contact_weight: float | None = Field(None, gt=0)
    """Weight of the demo's contact points in the surface-distance term (1: every point alike)."""
    record: bool = False
    """Keep the optimisation's history in the result (``record_terms``; for ``viz``)."""
    threads: int | None = Field(None, ge=1)
    """Threads of the optimiser (``None``: torch's, one per core)."""
    halving: bool = True
    """Successive halving of the restarts (``--no-halving``: every restart to the end)."""
    halve_by: Literal["estimate", "exact"] | None = None
    """What the halving ranks the restarts by (``OptimizeConfig.halve_by``; ``None``: its default).
    The values of :data:`~sparsedff.hand.optimize.HalvingRank`, spelt out so that this module
    does not import the optimiser (tested to agree)."""

    def optimize_config(self) -> OptimizeConfig:
        """The :class:`~sparsedff.hand.optimize.OptimizeConfig` of these settings."""
        from sparsedff.hand.optimize import OptimizeConfig

        base = OptimizeConfig()
        updates: dict[str, object] = {
            k: v for k, v in (("restarts", self.restarts), ("iterations", self.iterations), ("seed", self.seed),
                              ("threads", self.threads)) if v is not None
        }
        updates["weights"] = base.weights.overridden(
            surface_distance=self.surface_distance, joint_prior=self.joint_prior, contact_weight=self.contact_weight,
            inside=self.inside)
        if self.record:
            updates["record_terms"] = True
        if not self.halving:
            updates["halve_at"] = ()
        if self.halve_by is not None:
            updates["halve_by"] = self.halve_by
        return base.model_copy(update=updates)

    def init_config(self) -> InitConfig:
        """The :class:`~sparsedff.hand.init.InitConfig` of these settings."""
        from sparsedff.hand.init import InitConfig

        updates: dict[str, object] = {"feature_guided": self.feature_init}
        if self.seed is not None:
            updates["seed"] = self.seed
        return InitConfig().model_copy(update=updates)


#: ``transfer``'s flags of the :class:`TransferSettings` fields not named after them.
TRANSFER_FLAGS = {
    "surface_distance": "--surface-distance-weight", "joint_prior": "--joint-prior-weight", "inside": "--inside-weight",
    "feature_init": "--no-feature-init", "halving": "--no-halving",
}
#: ``fit``'s flags of the :class:`FitSettings` fields not named after them.
FIT_FLAGS = {"refine": "--no-refine", "prune": "--no-prune"}
