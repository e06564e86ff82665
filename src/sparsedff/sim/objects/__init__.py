"""The simulated object library (DESIGN §5): procedural, textured, deterministic objects.

Every object is built by our own code (no downloaded assets) with procedural textures, as an
:class:`~sparsedff.sim.assets.ObjectAsset` in its object frame: +z up, resting on z = 0 with
the identity pose, roughly centred on the z axis. The same name always gives identical arrays.

Example:
    >>> from sparsedff.sim.objects import LIBRARY_NAMES, make_object
    >>> asset = make_object("mug")
    >>> sorted({part.label for part in asset.bodies[0].visuals})
    ['bottom', 'handle', 'inner_wall', 'outer_wall', 'rim']
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

from sparsedff.sim.assets import ObjectAsset
from sparsedff.sim.objects.boxes import make_box1, make_box2
from sparsedff.sim.objects.clutter import make_clutter
from sparsedff.sim.objects.drill import make_drill
from sparsedff.sim.objects.toys import make_big_bear, make_monkey, make_small_bear
from sparsedff.sim.objects.vessels import (
    make_beer_barrel,
    make_bowl1,
    make_bowl2,
    make_catbowl,
    make_floating_mug,
    make_mug,
)


#: Library names that are another library object, renamed, in a scene of their own (with
#: clutter or a companion): the name → the object it is.
ALIASES: dict[str, str] = {"monkey_scene": "monkey", "monkey_hug": "monkey"}


def base_object(name: str) -> str:
    """The object a library name (or a mesh path) is: itself, or what an alias renames."""
    return ALIASES.get(name, name)


def _monkey_scene() -> ObjectAsset:
    return dataclasses.replace(make_monkey(), name="monkey_scene")


def _monkey_hug() -> ObjectAsset:
    return dataclasses.replace(make_monkey(), name="monkey_hug")


_BUILDERS: dict[str, Callable[[], ObjectAsset]] = {
    "box1": make_box1,
    "box2": make_box2,
    "drill": make_drill,
    "bowl1": make_bowl1,
    "bowl2": make_bowl2,
    "catbowl": make_catbowl,
    "mug": make_mug,
    "floating_mug": make_floating_mug,
    "beer_barrel": make_beer_barrel,
    "monkey": make_monkey,
    "small_bear": make_small_bear,
    "big_bear": make_big_bear,
    "monkey_scene": _monkey_scene,
    "monkey_hug": _monkey_hug,
}

#: Library object names (part of the CLI contract, DESIGN §5).
LIBRARY_NAMES: tuple[str, ...] = tuple(_BUILDERS)

#: Default number of clutter objects the scene builder scatters around each library object
#: (objects not listed get none).
DEFAULT_CLUTTER: dict[str, int] = {"monkey_scene": 4}


@dataclass(frozen=True)
class Companion:
    """Another library object that a scene places with its object (not the target: a prop).

    Attributes:
        object: its library name.
        offset: (x, y) of its origin in the object's frame (turned with the object's yaw), metres.
        yaw_deg: its yaw relative to the object's.
    """

    object: str
    offset: tuple[float, float]
    yaw_deg: float = 0.0


@dataclass(frozen=True)
class Composition:
    """A scene of several objects built around one library object.

    Attributes:
        companions: the other objects, placed first (``clutter0``, ``clutter1``, ...).
        lift_m: how far above its resting height the object starts, metres, so that it
            settles onto the companions rather than into them.
    """

    companions: tuple[Companion, ...] = ()
    lift_m: float = 0.0


#: Multi-object scenes: ``monkey_hug`` is the paper's "Monkey hugging the BigBear" (§4.2): the
#: big bear sits facing the lying monkey, whose head and arms are dropped onto its stretched legs.
COMPOSITIONS: dict[str, Composition] = {
    "monkey_hug": Composition((Companion("big_bear", (0.16, 0.0), 180.0),), lift_m=0.085),
}


def make_object(name: str) -> ObjectAsset:
    """Build the library object ``name`` (see :data:`LIBRARY_NAMES`).

    ``monkey_scene`` is the monkey (renamed); the scene builder adds
    ``DEFAULT_CLUTTER["monkey_scene"]`` distractors from :func:`make_clutter` around it.
    ``monkey_hug`` is the monkey too; the builder adds its :data:`COMPOSITIONS` companion.

    Raises:
        ValueError: for an unknown name; the message lists the valid ones.
    """
    try:
        builder = _BUILDERS[name]
    except KeyError:
        valid = ", ".join(LIBRARY_NAMES)
        raise ValueError(f"unknown object {name!r}; valid names: {valid}") from None
    return builder()


__all__ = ["ALIASES", "COMPOSITIONS", "DEFAULT_CLUTTER", "LIBRARY_NAMES", "Companion", "Composition", "base_object", "make_clutter", "make_object"]
