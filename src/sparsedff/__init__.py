"""sparsedff: sparse-view distilled feature fields for one-shot dexterous manipulation.

An implementation of SparseDFF (Wang et al., ICLR 2024). The data flow runs one way:
scene → features → field → hand optimisation → execution → report.

The names below are the public API, the promise to notebooks and other programs
(``docs/api.md``); everything else stays importable from its module but may change::

    import sparsedff as sd

    model = sd.fit(sd.read_scene("source"), sd.read_pose("demo.json")[0])
    result = sd.transfer(model, sd.read_scene("target"))
    print(sd.execute_grasp("target", result.pose).success)

They are loaded on first use, so ``import sparsedff`` stays light (the CLI starts without torch).
Importing the package selects MuJoCo's headless EGL renderer (``MUJOCO_GL=egl``) unless the
environment already chose a backend, because MuJoCo fixes its GL backend at first import.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

from sparsedff._version import __version__

os.environ.setdefault("MUJOCO_GL", "egl")

#: Public name → the module that defines it.
_EXPORTS: dict[str, str] = {
    # scenes
    "Scene": "sparsedff.scene.types",
    "read_scene": "sparsedff.scene.io",
    # hands and poses
    "HandPose": "sparsedff.hand.pose",
    "read_pose": "sparsedff.hand.pose",
    "shadow_hand": "sparsedff.hand.hands",
    "load_hand": "sparsedff.hand.hands",
    # the method
    "METHODS": "sparsedff.methods",
    "get_method": "sparsedff.methods",
    "FitConfig": "sparsedff.model",
    "FieldModel": "sparsedff.model",
    "save_model": "sparsedff.model",
    "load_model": "sparsedff.model",
    "fit": "sparsedff.pipeline",
    "transfer": "sparsedff.grasp_transfer",
    "TransferResult": "sparsedff.grasp_transfer",
    "resolve_device": "sparsedff.device",
    # the simulated tabletop
    "SceneRequest": "sparsedff.sim.tabletop",
    "render_scene": "sparsedff.sim.tabletop",
    "stored_demo": "sparsedff.sim.demo_store",
    "canonical_source_request": "sparsedff.sim.demo_store",
    "execute_grasp": "sparsedff.sim.grasp",
    "GraspOutcome": "sparsedff.sim.grasp",
    "execute_touch": "sparsedff.sim.touch",
    "TouchOutcome": "sparsedff.sim.touch",
    # errors
    "InputError": "sparsedff.errors",
}

__all__ = [
    "__version__",
    "Scene",
    "read_scene",
    "HandPose",
    "read_pose",
    "shadow_hand",
    "load_hand",
    "METHODS",
    "get_method",
    "FitConfig",
    "FieldModel",
    "save_model",
    "load_model",
    "fit",
    "transfer",
    "TransferResult",
    "resolve_device",
    "SceneRequest",
    "render_scene",
    "stored_demo",
    "canonical_source_request",
    "execute_grasp",
    "GraspOutcome",
    "execute_touch",
    "TouchOutcome",
    "InputError",
]

if TYPE_CHECKING:  # for type checkers and IDEs; at run time the names load lazily
    from sparsedff.device import resolve_device
    from sparsedff.errors import InputError
    from sparsedff.grasp_transfer import TransferResult, transfer
    from sparsedff.hand.hands import load_hand, shadow_hand
    from sparsedff.hand.pose import HandPose, read_pose
    from sparsedff.methods import METHODS, get_method
    from sparsedff.model import FieldModel, FitConfig, load_model, save_model
    from sparsedff.pipeline import fit
    from sparsedff.scene.io import read_scene
    from sparsedff.scene.types import Scene
    from sparsedff.sim.demo_store import canonical_source_request, stored_demo
    from sparsedff.sim.grasp import GraspOutcome, execute_grasp
    from sparsedff.sim.tabletop import SceneRequest, render_scene
    from sparsedff.sim.touch import TouchOutcome, execute_touch


def __getattr__(name: str) -> Any:
    """Load a public name from its module on first use (PEP 562)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'sparsedff' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
