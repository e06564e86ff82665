"""One path from a pydantic ``ValidationError`` to the one-line error (issue 15).

Every input is validated by a pydantic model: a file's content (a scene's ``scene.json``, a
suite YAML, a calibration) or a command's options (``RunSettings``, ``SceneRequest``,
``ClosingConfig``, …). Its first problem becomes an :class:`~sparsedff.errors.InputError`, which
the CLI prints as ``sparsedff: error: <file or --flag>: <problem>`` and exits 2:

- :func:`file_error` names the file and the field inside it (``views[0].K[1]: must be a number``);
- :func:`option_error` names the command-line flag of the field, nested fields included
  (``RunSettings.sensor.missing_depth`` is ``--missing-depth-fraction``), or, for a model built
  from ``--refine KEY=VALUE``-style overrides, the flag and the key.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence

from pydantic import ValidationError

from sparsedff.errors import InputError


_PYDANTIC_MESSAGES = {
    "model_type": "must be a JSON object",
    "dict_type": "must be a JSON object",
    "list_type": "must be a JSON array",
    "float_type": "must be a number",
    "int_type": "must be an integer",
    "string_type": "must be a string",
    "bool_type": "must be true or false",
}


def _loc(parts: Sequence[int | str]) -> str:
    """A pydantic error location as ``views[0].K[1]``."""
    out = ""
    for part in parts:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _with_input(error: Mapping[str, object], problem: str) -> str:
    """``problem`` and, when it is short, the value that caused it (``…, got 1.0``)."""
    if "input" in error and error.get("type") != "missing":
        shown = json.dumps(error["input"], default=str)
        if len(shown) <= 40:
            return f"{problem}, got {shown}"
    return problem


def validation_problem(error: ValidationError) -> str:
    """A pydantic error as one lower-case line: the first problem and a count of the others."""
    errors = error.errors()
    first = errors[0]
    where = _loc(first["loc"])
    if first["type"] == "missing":
        problem = f"missing required key '{where}'"
    else:
        msg = _PYDANTIC_MESSAGES.get(first["type"], first["msg"])
        problem = _with_input(first, f"{where}: {msg[:1].lower()}{msg[1:]}")
    if len(errors) > 1:
        problem += f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})"
    return problem



def file_error(path: str | os.PathLike[str], error: ValidationError) -> InputError:
    """A file's content failed its model: the :class:`InputError` naming the file (and, in the
    message, the field: :func:`validation_problem`)."""
    return InputError(path, validation_problem(error))


def option_flag(loc: Sequence[int | str], flags: Mapping[str, str] | None = None) -> str:
    """The command-line flag of a settings field at pydantic location ``loc``.

    ``flags`` maps a dotted field path (``sensor.missing_depth``) or its first component to the
    flag; otherwise the flag is the last named component, ``--`` and dashes for underscores
    (``drop_views`` and ``sensor.drop_views`` both give ``--drop-views``).
    """
    names = [str(p) for p in loc if not isinstance(p, int)]
    flags = flags or {}
    dotted = ".".join(names)
    if dotted in flags:
        return flags[dotted]
    if names and names[0] in flags:
        return flags[names[0]]
    return "--" + (names[-1] if names else "options").replace("_", "-")


def option_error(error: ValidationError, flags: Mapping[str, str] | None = None, *,
                 override: str | Mapping[str, str] | None = None) -> InputError:
    """A command's options failed their model: the :class:`InputError` naming the flag.

    Args:
        error: the validation error of the settings model.
        flags: field path → flag, for the fields whose flag is not their own name
            (:func:`option_flag`).
        override: the model was built from ``KEY=VALUE`` overrides given with this flag
            (``--refine``): the error names the flag and the key
            (``--refine: invalid override temperature: …``). A mapping picks the flag by the
            location's first component, which the key then leaves out (``{"refine": "--refine",
            "prune": "--prune"}`` for a model with both kinds of overrides).
    """
    first = error.errors()[0]
    if first["type"] == "value_error":  # a validator's own message, which names the value itself
        msg = str(first["ctx"]["error"])
    else:
        msg = _with_input(first, first["msg"].lower())
    loc = [str(p) for p in first["loc"]]
    if isinstance(override, Mapping) and loc and loc[0] in override:
        return InputError(override[loc[0]], f"invalid override {'.'.join(loc[1:])}: {msg}")
    if isinstance(override, str):
        return InputError(override, f"invalid override {'.'.join(loc)}: {msg}")
    return InputError(option_flag(first["loc"], flags), msg)
