"""The hands by name: the built-in descriptions (``sparsedff/data/hands/``) and the loader that
turns a name or a ``sparsedff-hand/1`` file into a :class:`~sparsedff.hand.model.HandModel`."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sparsedff.errors import InputError
from sparsedff.hand.description import DEFAULT_HAND, read_description
from sparsedff.hand.model import HandModel

#: Built-in hand names → their description files in ``sparsedff/data/hands/``.
BUILTIN_HANDS: dict[str, str] = {
    "shadow": "shadow.yaml",
    "inspire": "inspire.yaml",
    "panda-gripper": "panda_gripper.yaml",
}


def description_file(spec: str | Path) -> Path:
    """A built-in name (``shadow``, ``inspire``, ``panda-gripper``) or a description file →
    the description file."""
    text = str(spec)
    if text in BUILTIN_HANDS:
        return Path(__file__).resolve().parent.parent / "data" / "hands" / BUILTIN_HANDS[text]
    if text.endswith((".yaml", ".yml")) or Path(text).is_file():
        return Path(text)
    known = ", ".join(BUILTIN_HANDS)
    raise InputError("--hand", f"unknown hand {text!r}: a built-in name ({known}) or a sparsedff-hand/1 .yaml file")


@functools.lru_cache(maxsize=8)
def _load(path: Path, spec: str) -> HandModel:
    return HandModel.from_description(read_description(path), base=path.parent, spec=spec)


def load_hand(spec: str | Path = DEFAULT_HAND) -> HandModel:
    """The :class:`~sparsedff.hand.model.HandModel` of a built-in name or a description file
    (one model per file and process; its ``spec`` is the name, or the file's absolute path)."""
    path = description_file(spec).resolve()
    return _load(path, str(spec) if str(spec) in BUILTIN_HANDS else str(path))


def recorded_hand(info: Mapping[str, Any], spec: str | Path | None = None) -> HandModel:
    """The hand ``spec`` names, else the one a model's ``info`` (or a run's record) names under
    ``hand.spec`` (:meth:`HandModel.record`), else the default hand."""
    hand = info.get("hand")
    recorded = hand.get("spec") if isinstance(hand, Mapping) else None
    return load_hand(spec or recorded or DEFAULT_HAND)


def shadow_hand() -> HandModel:
    """The default hand: the Shadow Hand of gymnasium-robotics, rooted at ``palm``
    (``sparsedff/data/hands/shadow.yaml``)."""
    return load_hand(DEFAULT_HAND)
