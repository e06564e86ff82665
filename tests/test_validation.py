"""One validation path (sparsedff.validation): a ValidationError becomes one line naming the
file and field, or the command-line flag, nested fields included."""

from __future__ import annotations

import pytest
import typer
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from sparsedff.bench.run_config import RunSettings
from sparsedff.bench.perturb import SensorPerturbation
from sparsedff.cli import app
from sparsedff.cli.bench import RUN_FLAGS
from sparsedff.validation import file_error, option_error, option_flag


class _Inner(BaseModel):
    model_config = ConfigDict(extra="forbid")
    missing_depth: float = Field(0.0, ge=0, lt=1)
    drop_views: int = Field(0, ge=0)


class _Outer(BaseModel):
    model_config = ConfigDict(extra="forbid")
    width: int = Field(640, ge=16)
    sensor: _Inner = _Inner()


def _error(**fields) -> ValidationError:
    with pytest.raises(ValidationError) as info:
        _Outer(**fields)
    return info.value


def test_a_top_level_field_names_its_own_flag():
    err = option_error(_error(width=3))
    assert err.source == "--width" and "greater than or equal to 16" in err.problem


def test_a_nested_field_names_its_flag_not_its_parent():
    assert option_error(_error(sensor={"drop_views": -1})).source == "--drop-views"
    err = option_error(_error(sensor={"missing_depth": 1.0}), {"sensor.missing_depth": "--missing-depth-fraction"})
    assert err.source == "--missing-depth-fraction" and "less than 1" in err.problem


def test_overrides_name_the_flag_and_the_key():
    with pytest.raises(ValidationError) as info:
        _Inner(missing_depth=-1)
    err = option_error(info.value, override="--refine")
    assert err.source == "--refine" and err.problem.startswith("invalid override missing_depth: ")


def test_file_errors_name_the_file_and_the_field(tmp_path):
    err = file_error(tmp_path / "suite.yaml", _error(sensor={"drop_views": "x"}))
    assert err.source == str(tmp_path / "suite.yaml") and err.problem.startswith("sensor.drop_views: input should be a valid integer")


def test_option_flag_rules():
    assert option_flag(("a", 0, "b_c")) == "--b-c"
    assert option_flag(("closing", "step_m"), {"closing": "--closing"}) == "--closing"
    assert option_flag(()) == "--options"


def _bench_run_flags() -> set[str]:
    command = typer.main.get_command(app).commands["bench"].commands["run"]
    return {opt for p in command.params for opt in p.opts}


def _fields(model: type[BaseModel], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for name, info in model.model_fields.items():
        if info.annotation is SensorPerturbation:
            out += _fields(SensorPerturbation, (*prefix, name))
        else:
            out.append((*prefix, name))
    return out


def test_every_run_setting_maps_to_a_real_bench_run_flag():
    flags = _bench_run_flags()
    for loc in _fields(RunSettings):
        assert option_flag(loc, RUN_FLAGS) in flags, loc


def test_overrides_of_two_kinds_name_the_flag_of_their_kind():
    with pytest.raises(ValidationError) as info:
        _Outer(sensor={"drop_views": -1})
    err = option_error(info.value, override={"sensor": "--sensor", "width": "--width"})
    assert err.source == "--sensor" and err.problem.startswith("invalid override drop_views: ")
