"""The stored demos: the benchmark's source objects whose demos ship as package data, the
canonical source scene each was made on, and a demo moved with its re-placed object.

The stored files are made by ``python -m sparsedff.sim.demo`` (:mod:`sparsedff.sim.demo`).
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sparsedff.errors import InputError
from sparsedff.hand.description import DEFAULT_HAND
from sparsedff.hand.hands import load_hand
from sparsedff.hand.model import HandModel
from sparsedff.hand.pose import HandPose, read_pose
from sparsedff.sim.grasp import GraspOutcome, run_trial
from sparsedff.sim.grasp_config import GraspConfig
from sparsedff.sim.handsim import build_grasp_sim, settled_gt
from sparsedff.sim.objects import LIBRARY_NAMES, make_object
from sparsedff.sim.tabletop import SceneRequest
from sparsedff.sim.touch import TouchOutcome, run_touch
from sparsedff.transforms import matrix_to_quat_np

FloatArray = npt.NDArray[np.float64]

#: The objects whose demos ship as package data (the benchmark's source objects).
DEMO_OBJECTS: tuple[str, ...] = ("box1", "drill", "bowl1", "mug", "monkey", "small_bear", "big_bear")
#: The stored touch demos (paper §4.2), as (object, body part): the monkey's head and rear.
TOUCH_DEMOS: tuple[tuple[str, str], ...] = (("monkey", "head"), ("monkey", "rear"))


def canonical_source_request(name: str) -> SceneRequest:
    """The benchmark's source scene of a library object: at the table centre, yaw 0, seed 0,
    articulation seed 0 for the toys, default image size and depth noise."""
    if name not in LIBRARY_NAMES:
        raise InputError(name, f"not a library object ({', '.join(LIBRARY_NAMES)})")
    return SceneRequest(object=name, articulation=0 if make_object(name).articulated else None)


def demo_path(name: str, part: str | None = None, hand: str = DEFAULT_HAND) -> Path:
    """Where the stored demo of library object ``name`` for hand ``hand`` (a hand name) lives
    (package data): its grasp, or with ``part`` its touch of that body part
    (``<name>.touch-<part>.json``); the default hand's in ``data/demos/``, another's in
    ``data/demos/<hand>/``."""
    stem = name if part is None else f"{name}.touch-{part}"
    folder = ("data", "demos") if hand == DEFAULT_HAND else ("data", "demos", hand)
    return Path(str(importlib.resources.files("sparsedff").joinpath(*folder, f"{stem}.json")))


def stored_demo(name: str, hand: HandModel | None = None, part: str | None = None) -> HandPose:
    """The stored demo of a library object (its grasp, or its touch of ``part``) for ``hand``
    (default: the default hand), on its :func:`canonical_source_request` scene."""
    hand = hand or load_hand()
    path = demo_path(name, part, hand.name)
    if not path.is_file():
        known = ", ".join(DEMO_OBJECTS) if part is None else ", ".join(f"{o} {p}" for o, p in TOUCH_DEMOS)
        what = "demo" if part is None else f"touch demo of the {part}"
        raise InputError(name, f"no stored {what} for hand {hand.name!r} (the default hand's exist for {known})")
    return read_pose(path, hand)[0]


def replace_demo(demo: HandPose, T_world_old: FloatArray, T_world_new: FloatArray) -> HandPose:
    """Move a demo rigidly with its object: ``T_world_palm' = T_world_new · T_world_old⁻¹ · T_world_palm``."""
    T = T_world_new @ np.linalg.inv(T_world_old)
    return HandPose(
        position=T[:3, :3] @ demo.position + T[:3, 3],
        quaternion_wxyz=matrix_to_quat_np(T[:3, :3] @ demo.rotation),
        joints=dict(demo.joints),
        hand=demo.hand,
    )


def replacement_trials(
    request: SceneRequest,
    demo: HandPose,
    trials: int = 10,
    seed: int = 0,
    xy_m: float = 0.08,
    config: GraspConfig | None = None,
    part: str | None = None,
    hand: HandModel | None = None,
) -> list[GraspOutcome] | list[TouchOutcome]:
    """Execute a demo after re-placing its source object: random x/y in ±``xy_m`` and yaw.

    Each trial settles the object at the new placement (same articulation), moves the demo
    with the object's settled pose, and runs the lift test (or, with ``part``, the touch test
    of that body part) with ``hand`` (default: the default hand).
    """
    config = config or GraspConfig()
    T_old = np.asarray(settled_gt(request)["object"]["world_from_object"])
    rng = np.random.default_rng(seed)
    out: list[Any] = []
    for _ in range(trials):
        x, y = rng.uniform(-xy_m, xy_m, size=2)
        moved = request.model_copy(update={"position": (float(x), float(y), 0.0), "yaw_deg": float(rng.uniform(0, 360))})
        gt = settled_gt(moved)
        pose = replace_demo(demo, T_old, np.asarray(gt["object"]["world_from_object"]))
        sim = build_grasp_sim(gt, config, hand)
        out.append(run_trial(sim, pose, config) if part is None else run_touch(sim, pose, part))
    return out
