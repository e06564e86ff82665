"""The named methods: one registry, as nerfstudio keeps its ``method_configs.py``.

A *method* is a name for a way of building the feature field and optimising on it: which of the
paper's two additions (the refinement network φ, feature-voting pruning) it uses, and which
optimiser settings it overrides. Every command that names methods reads them here and nowhere
else: ``fit --method``, ``bench corr --methods`` and ``bench run --methods`` (where the
benchmark-only oracles, registered apart in :mod:`sparsedff.bench.oracles`, join them; ``fit``
and ``transfer`` cannot reach those).

Adding a method is adding one :class:`Method` to :data:`METHODS` (and its docstring there).

Example:
    >>> from sparsedff.methods import get_method
    >>> config = get_method("dff").fit_config()
    >>> config.refine is None, config.prune.enabled
    (True, False)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from sparsedff.errors import InputError

if TYPE_CHECKING:  # imported where used: the CLI reads the names without loading torch
    from sparsedff.hand.optimize import OptimizeConfig
    from sparsedff.model import FitConfig


@dataclass(frozen=True)
class Method:
    """One named method.

    Attributes:
        name: the name the CLI and the benchmark tables use.
        summary: one line on what it is (shown in ``--help`` texts and reports).
        refine: whether the field is refined by φ (``FitConfig.refine``; off: ``None``).
        prune: whether feature-voting pruning runs (``FitConfig.prune.enabled``).
        optimize: overrides of :class:`~sparsedff.hand.optimize.OptimizeConfig` fields (none of
            today's methods has any; a variant of the optimiser is registered here, not coded
            at the call sites).
    """

    name: str
    summary: str
    refine: bool = True
    prune: bool = True
    optimize: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    def fit_config(self, base: FitConfig | None = None) -> FitConfig:
        """``base`` (default: :class:`~sparsedff.model.FitConfig`'s defaults) with this method's
        φ and pruning switches applied; every other field of ``base`` is kept."""
        from sparsedff.model import FitConfig

        base = base or FitConfig()
        update: dict[str, Any] = {}
        if not self.refine:
            update["refine"] = None
        if not self.prune:
            update["prune"] = base.prune.model_copy(update={"enabled": False})
        return base.model_copy(update=update)

    def optimize_config(self, base: OptimizeConfig | None = None) -> OptimizeConfig:
        """``base`` (default: the optimiser's defaults) with this method's overrides."""
        from sparsedff.hand.optimize import OptimizeConfig

        base = base or OptimizeConfig()
        return base.model_copy(update=dict(self.optimize)) if self.optimize else base


#: The methods, by name. ``sparsedff`` is the default of every command.
METHODS: Mapping[str, Method] = MappingProxyType({m.name: m for m in (
    Method("sparsedff", "the paper's method: lifted features refined by φ, pruned by feature voting"),
    Method("dff", "the paper's naive distilled feature field: lifted features, no φ, no pruning",
           refine=False, prune=False),
    Method("no-refine", "ablation: pruning without φ", refine=False),
    Method("no-prune", "ablation: φ without pruning", prune=False),
)})

#: The names ``bench corr --variants`` used before the registry (kept as aliases of
#: ``--variants``; they are recorded under the registry's names).
LEGACY_VARIANTS: Mapping[str, str] = MappingProxyType(
    {"full": "sparsedff", "neither": "dff", "no-refine": "no-refine", "no-prune": "no-prune"}
)

DEFAULT_METHOD = "sparsedff"


def get_method(name: str, option: str = "--method", extra: tuple[str, ...] = ()) -> Method:
    """The method called ``name``.

    Args:
        name: a key of :data:`METHODS`.
        option: the CLI flag named in the error.
        extra: further valid names the caller accepts (listed in the error; e.g. the oracles).

    Raises:
        InputError: ``<option>: unknown method '<name>'; valid: …``.
    """
    try:
        return METHODS[name]
    except KeyError:
        raise InputError(option, _unknown(name, extra)) from None


def registered_method(name: str) -> str:
    """``name`` if it names a registered method: the validator of the settings models' ``method``
    fields (a ``ValueError`` with :func:`get_method`'s wording otherwise)."""
    if name not in METHODS:
        raise ValueError(_unknown(name))
    return name


def _unknown(name: str, extra: tuple[str, ...] = ()) -> str:
    return f"unknown method {name!r}; valid: {', '.join([*METHODS, *extra])}"


def method_from_switches(refine: bool, prune: bool) -> Method:
    """The registered method with these φ and pruning switches (``fit --no-refine --no-prune``
    is ``dff``)."""
    return next(m for m in METHODS.values() if (m.refine, m.prune) == (refine, prune) and not m.optimize)


def method_of(config: FitConfig) -> str:
    """The name of the method whose switches ``config`` has (``sparsedff`` for the defaults)."""
    return method_from_switches(config.refine is not None, config.prune.enabled).name
