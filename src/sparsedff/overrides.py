"""``KEY=VALUE`` overrides of configuration fields, as the command line gives them
(``--refine``, ``--prune``, ``--closing``)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from typing import Any

from sparsedff.errors import InputError


def parse_overrides(items: Iterable[str], option: str = "--refine") -> dict[str, Any]:
    """``["temperature=0.1", "hidden=[128]", "positive_radius=auto"]`` → a dict of config
    overrides; values are JSON where they parse as JSON, else strings.

    Raises:
        InputError: for an item without ``=``.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(option, f"expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out
