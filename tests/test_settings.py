"""The per-command settings models of ``fit`` and ``transfer`` (sparsedff.cli.settings): they
give the configs the commands built by hand before, every field maps to a real flag, and no
typer option keeps a range check of its own (issue 15)."""

from __future__ import annotations

import pytest
import typer
from pydantic import BaseModel

from sparsedff.cli import app
from sparsedff.cli.settings import FIT_FLAGS, TRANSFER_FLAGS, FitSettings, TransferSettings, settings_of
from sparsedff.errors import InputError
from sparsedff.hand.init import InitConfig
from sparsedff.hand.optimize import OptimizeConfig
from sparsedff.methods import METHODS
from sparsedff.validation import option_flag


def _command(*path: str):
    command = typer.main.get_command(app)
    for name in path:
        command = command.commands[name]
    return command


def _flags(*path: str) -> set[str]:
    return {opt for p in _command(*path).params for opt in p.opts}


@pytest.mark.parametrize(("model", "flags", "path"), [
    (FitSettings, FIT_FLAGS, ("fit",)), (TransferSettings, TRANSFER_FLAGS, ("transfer",)),
])
def test_every_setting_maps_to_a_real_flag(model: type[BaseModel], flags, path):
    real = _flags(*path)
    for name in model.model_fields:
        assert option_flag((name,), flags) in real, name


def _walk(command):
    yield command
    for sub in getattr(command, "commands", {}).values():
        yield from _walk(sub)


def test_no_typer_option_checks_a_range_itself():
    """Ranges are the settings models' job: a click range type would print click's own
    multi-line usage error instead of the one line."""
    commands = list(_walk(typer.main.get_command(app)))
    assert len(commands) > 10
    for command in commands:
        for param in command.params:
            assert getattr(param, "min", None) is None and getattr(param, "max", None) is None, (command.name, param.name)


@pytest.mark.parametrize("name", list(METHODS))
def test_fit_settings_give_each_methods_config(name):
    assert FitSettings(method=name).fit_config() == METHODS[name].fit_config()


def test_fit_switches_turn_parts_off_whatever_the_method():
    assert FitSettings(refine=False, prune=False).fit_config() == METHODS["dff"].fit_config()
    assert FitSettings(method="no-prune", refine=False).fit_config() == METHODS["dff"].fit_config()
    assert FitSettings(method="dff").fit_config() == FitSettings(method="dff", iterations=7, seed=3).fit_config()


def test_fit_settings_override_the_refinement_backbone_and_cloud():
    config = FitSettings(iterations=7, seed=3, backbone="offline-small", align_views=True).fit_config()
    base = METHODS["sparsedff"].fit_config()
    assert (config.refine.iterations, config.refine.seed) == (7, 3)
    assert config.refine.model_dump(exclude={"iterations", "seed"}) == base.refine.model_dump(exclude={"iterations", "seed"})
    assert config.backbone == "offline-small" and config.cloud.align_views and not base.cloud.align_views


def test_transfer_settings_default_to_the_library_defaults():
    settings = TransferSettings()
    assert settings.optimize_config() == OptimizeConfig() and settings.init_config() == InitConfig()


def test_transfer_settings_change_only_what_they_name():
    settings = TransferSettings(restarts=3, iterations=0, seed=5, feature_init=False, surface_distance=0.0,
                                record=True, threads=1, halving=False)
    config, init = settings.optimize_config(), settings.init_config()
    default = OptimizeConfig()
    assert (config.restarts, config.iterations, config.seed, config.threads) == (3, 0, 5, 1)
    assert config.halve_at == () and config.record_terms
    assert config.weights.surface_distance == 0.0 and config.weights.joint_prior == default.weights.joint_prior
    assert not init.feature_guided and init.seed == 5
    assert init.model_dump(exclude={"feature_guided", "seed"}) == InitConfig().model_dump(exclude={"feature_guided", "seed"})


def test_halve_by_reaches_the_optimiser_from_transfer_and_bench_run():
    from sparsedff.bench.run_config import RunSettings

    from typing import get_args

    from sparsedff.hand.optimize import HalvingRank

    assert OptimizeConfig().halve_by == "estimate"
    for model in (TransferSettings, RunSettings):  # the same values as the optimiser's
        assert get_args(get_args(model.model_fields["halve_by"].annotation)[0]) == get_args(HalvingRank)
    for settings in (TransferSettings(halve_by="exact"), RunSettings(halve_by="exact")):
        config = settings.optimize_config()
        assert config.halve_by == "exact" and config.model_copy(update={"halve_by": "estimate"}) == OptimizeConfig()
    assert RunSettings().optimize_config().halve_by == "estimate"
    with pytest.raises(InputError) as info:
        settings_of(TransferSettings, TRANSFER_FLAGS, halve_by="best")
    assert info.value.source == "--halve-by" and "'estimate' or 'exact'" in info.value.problem


def test_settings_of_names_the_flag_and_the_value():
    with pytest.raises(InputError) as info:
        settings_of(TransferSettings, TRANSFER_FLAGS, surface_distance=-1.0)
    assert info.value.source == "--surface-distance-weight"
    assert info.value.problem == "input should be greater than or equal to 0, got -1.0"
    with pytest.raises(InputError) as info:
        settings_of(FitSettings, FIT_FLAGS, method="nope")
    assert info.value.source == "--method" and "unknown method 'nope'" in info.value.problem
