"""The method registry (sparsedff.methods): one vocabulary for fit, bench corr, bench run, demo."""

from __future__ import annotations

import pytest

from sparsedff.bench.oracles import ORACLES
from sparsedff.bench.run_config import method_config
from sparsedff.errors import InputError
from sparsedff.hand.optimize import OptimizeConfig
from sparsedff.methods import LEGACY_VARIANTS, METHODS, Method, get_method, method_from_switches, method_of
from sparsedff.model import FitConfig


def test_the_four_methods_and_their_switches():
    assert list(METHODS) == ["sparsedff", "dff", "no-refine", "no-prune"]
    full = FitConfig()
    for name, (refine, prune) in {"sparsedff": (True, True), "dff": (False, False), "no-refine": (False, True), "no-prune": (True, False)}.items():
        config = get_method(name).fit_config()
        assert (config.refine is not None, config.prune.enabled) == (refine, prune)
        assert config.refine in (None, full.refine) and config.prune.model_copy(update={"enabled": True}) == full.prune
        assert method_of(config) == name and method_from_switches(refine, prune).name == name
        assert get_method(name).summary and get_method(name).optimize_config() == OptimizeConfig()


def test_fit_config_keeps_the_other_fields_of_the_base():
    base = FitConfig(backbone="rgb")
    base = base.model_copy(update={"cloud": base.cloud.model_copy(update={"align_views": True})})
    config = get_method("no-prune").fit_config(base)
    assert config.backbone == "rgb" and config.cloud.align_views and not config.prune.enabled
    assert get_method("sparsedff").fit_config(base) == base


def test_optimiser_overrides_of_a_method_apply():
    variant = Method("few-restarts", "test", optimize={"restarts": 2})
    assert variant.optimize_config().restarts == 2 and variant.optimize_config(OptimizeConfig(iterations=7)).iterations == 7


def test_unknown_names_are_one_input_error_naming_the_flag():
    with pytest.raises(InputError) as info:
        get_method("full", "--methods")
    assert str(info.value).startswith("--methods: unknown method 'full'; valid: sparsedff, dff, no-refine, no-prune")


def test_oracles_are_registered_apart_and_reach_the_benchmark_only():
    assert not set(ORACLES) & set(METHODS)
    with pytest.raises(InputError):
        get_method("oracle-features")
    assert method_config("oracle-features") == get_method("sparsedff").fit_config()
    with pytest.raises(InputError, match="oracle-pose"):  # the benchmark's error lists them
        method_config("nope")


def test_legacy_variant_names_map_onto_the_registry():
    assert set(LEGACY_VARIANTS.values()) == set(METHODS)
    assert LEGACY_VARIANTS["full"] == "sparsedff" and LEGACY_VARIANTS["neither"] == "dff"


def test_bench_corr_variants_is_a_deprecated_spelling(capsys):
    from sparsedff.cli.bench import _corr_methods

    assert _corr_methods("sparsedff,dff", None) == ["sparsedff", "dff"]
    assert _corr_methods(None, "full,neither") == ["sparsedff", "dff"]
    assert "deprecated" in capsys.readouterr().err
    with pytest.raises(InputError, match="--variants: unknown variant"):
        _corr_methods(None, "everything")
    with pytest.raises(InputError, match="give only --methods"):
        _corr_methods("dff", "full")
