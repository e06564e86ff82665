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


def _monkey_scene() -> ObjectAsset:
    return dataclasses.replace(make_monkey(), name="monkey_scene")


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
}

#: Library object names (part of the CLI contract, DESIGN §5).
LIBRARY_NAMES: tuple[str, ...] = tuple(_BUILDERS)

#: Default number of clutter objects the scene builder scatters around each library object
#: (objects not listed get none).
DEFAULT_CLUTTER: dict[str, int] = {"monkey_scene": 4}


def make_object(name: str) -> ObjectAsset:
    """Build the library object ``name`` (see :data:`LIBRARY_NAMES`).

    ``monkey_scene`` is the monkey (renamed); the scene builder adds
    ``DEFAULT_CLUTTER["monkey_scene"]`` distractors from :func:`make_clutter` around it.

    Raises:
        ValueError: for an unknown name; the message lists the valid ones.
    """
    try:
        builder = _BUILDERS[name]
    except KeyError:
        valid = ", ".join(LIBRARY_NAMES)
        raise ValueError(f"unknown object {name!r}; valid names: {valid}") from None
    return builder()


__all__ = ["DEFAULT_CLUTTER", "LIBRARY_NAMES", "make_clutter", "make_object"]
