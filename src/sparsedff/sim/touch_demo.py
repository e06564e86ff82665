"""The touch demo search (paper §4.2): a flat hand laid on a body part, the fingers curled
until they touch, judged by the touch test (:func:`~sparsedff.sim.touch.run_touch`).

The pieces it shares with the grasp search (aim, palm sampling, the closing sweep,
perturbations) are in :mod:`sparsedff.sim.demo_search`; its settings are
:class:`~sparsedff.sim.demo_config.TouchDemoConfig`.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sparsedff.errors import InputError
from sparsedff.hand.hands import load_hand
from sparsedff.hand.model import HandModel
from sparsedff.hand.pose import HandPose
from sparsedff.sim.demo_config import TouchDemoConfig, hand_search_config
from sparsedff.sim.demo_search import (
    HandChains,
    close_until_contact,
    hand_fits,
    oriented,
    SceneJudge,
    perturb,
    trials_until_hopeless,
    world_triangles,
)
from sparsedff.sim.grasp_config import GraspConfig
from sparsedff.sim.handsim import GraspSim, load_gt, open_joints, pregrasp_position, sample_triangles
from sparsedff.sim.touch import TouchOutcome, on_region, region_of, run_touch
from sparsedff.transforms import matrix_to_quat_np

FloatArray = npt.NDArray[np.float64]


def _region_aim_points(sim: GraspSim, part: str, rng: np.random.Generator, n: int = 4000) -> tuple[FloatArray, FloatArray]:
    """Samples (N, 3) on body part ``part``'s visual surface with outward normals (N, 3), world
    frame, current state, area-uniform."""
    region = region_of(sim, part)
    tris, nrms, owner = [], [], []
    for body, found in world_triangles(sim, lambda body, visual: region.bodies is None or body in region.bodies):
        tri, nrm, _ = oriented(found)
        tris.append(tri)
        nrms.append(nrm)
        owner += [body] * len(tri)
    if not tris:
        raise InputError(sim.asset.name, f"body part {part!r} has no surface")
    tri, nrm = np.concatenate(tris), np.concatenate(nrms)
    points, face = sample_triangles(tri, 4 * n, rng)
    inside = np.asarray([on_region(sim, region, owner[f], x) for f, x in zip(face, points, strict=True)])
    if not inside.any():
        raise InputError(sim.asset.name, f"body part {part!r} has no surface in its ball")
    return points[inside][:n], nrm[face[inside]][:n]


def _pretouch_clear(sim: GraspSim, pose: HandPose, config: TouchDemoConfig) -> bool:
    """Whether the hand, shaped as the pose, fits at the pre-touch and half-way in."""
    q = np.asarray([pose.joints[n] for n in sim.hand.joint_names])
    backs = (config.touch.backoff_m, 0.5 * config.touch.backoff_m)
    return hand_fits(sim, (pregrasp_position(pose, b, sim.hand) for b in backs), pose.rotation, q, config.clearance_m)


def _land_palm(sim: GraspSim, position: FloatArray, R: FloatArray, config: TouchDemoConfig) -> FloatArray | None:
    """Lower the flat hand along the palm normal from the pre-touch until it first touches
    the object; the palm position there, or ``None`` if the table or nothing comes first."""
    q_open = open_joints(sim.hand)
    back = config.touch.backoff_m
    for k in range(int(2 * back / config.landing_step_m) + 1):
        p = position + (back - k * config.landing_step_m) * sim.hand.back_world(R)
        sim.reset()
        sim.place_hand(p, R, q_open)
        obj, table = sim.penetration()
        if table > 0:
            return None
        if obj > 0:
            return p
    return None


def synthesize_touch_demo(
    scene: str | Path | dict[str, Any],
    part: str,
    seed: int = 0,
    config: TouchDemoConfig | None = None,
    hand: HandModel | None = None,
    progress: Callable[[dict[str, int]], None] | None = None,
    workers: int = 1,
) -> HandPose:
    """Search a demonstration touch of body part ``part`` that passes the touch test robustly.

    The palm is aimed at a random point of the part (:func:`sample_palm`, pressed in by
    ``standoff_m``), the fingers curl toward a random shape of the hand's touch synergy until they
    touch something (:func:`close_until_contact`), and the pose must pass
    :func:`~sparsedff.sim.touch.run_touch` and its perturbed copies. The best robust candidate
    (most perturbation passes, then most fingers on the part, then the shallowest contact) among
    the first ``keep`` is the demo; ``extra["demo"]`` records the search. The candidates are
    judged in ``workers`` processes (:mod:`sparsedff.sim.candidates`: the same demo).

    Raises:
        InputError: the object has no such part, or no robust touch within ``max_candidates``.
    """
    from sparsedff.sim.candidates import search_candidates

    hand = hand or load_hand()
    config = config or hand_search_config(hand, touch=True)
    t0 = time.perf_counter()
    gt = load_gt(scene)
    judge = TouchJudge(gt, part, config, hand, seed)
    sim = judge.sim
    counts = {"candidates": 0, "clear": 0, "touched": 0, "robust": 0}
    found = search_candidates(judge, functools.partial(TouchJudge, gt, part, config, hand, seed), seed, counts,
                              progress, workers)
    if not found:
        raise InputError(
            gt.get("request", {}).get("object", "scene"),
            f"no robust touch of its {part} found after {counts['candidates']} candidates "
            f"({counts['touched']} touched it alone, none robust to {config.perturbations} perturbations)",
        )
    _, best, outcome, passes = max(found, key=lambda c: c[0])
    record = {
        "seed": seed,
        "object": sim.asset.name,
        "action": "touch",
        "part": part,
        "request": sim.request.model_dump(mode="json"),
        "counts": counts,
        "perturbation_passes": f"{passes}/{config.perturbations}",
        "fingers_on_part": outcome.fingers_on_part,
        "max_depth_m": outcome.max_depth_m,
        "search_s": time.perf_counter() - t0,
    }
    return HandPose(position=best.position, quaternion_wxyz=best.quaternion_wxyz, joints=best.joints,
                    hand=hand.name, extra={"demo": record})


#: A robust touch candidate: (score, pose, outcome, perturbation passes).
_Touch = tuple[tuple[int, int, float], HandPose, TouchOutcome, int]


class TouchJudge(SceneJudge):
    """The touch search's candidate test (a :class:`~sparsedff.sim.candidates.Judge`:
    :func:`_judge_touch`); its aim points on ``part`` are drawn with the search's ``seed``."""

    config: TouchDemoConfig

    def __init__(self, gt: dict[str, Any], part: str, config: TouchDemoConfig, hand: HandModel, seed: int) -> None:
        super().__init__(gt, GraspConfig(), config, hand, "touch")
        self.part = part
        self.aims = _region_aim_points(self.sim, part, np.random.default_rng(seed))

    def judge(self, palm: tuple[FloatArray, FloatArray], q: FloatArray, rng: np.random.Generator,
              counts: dict[str, int]) -> _Touch | None:
        return _judge_touch(self.sim, palm, q, self.chains, self.part, rng, self.config, self.need, counts)


def _judge_touch(
    sim: GraspSim,
    palm: tuple[FloatArray, FloatArray],
    q_shape: FloatArray,
    chains: HandChains,
    part: str,
    rng: np.random.Generator,
    config: TouchDemoConfig,
    need: int,
    counts: dict[str, int],
) -> _Touch | None:
    """One aimed palm pose ``(position, R)`` of :func:`synthesize_touch_demo`: the landing, the
    press, the fingers curled toward ``q_shape``, the pre-touch check, the touch test and the
    robustness test; the robust candidate, else ``None``. ``counts`` is updated in place."""
    hand = sim.hand
    position, R = palm
    landed = _land_palm(sim, position, R, config)
    if landed is None:
        return None
    position = landed - rng.uniform(*config.press_m) * hand.back_world(R)
    q, _ = close_until_contact(sim, position, R, q_shape, config.sweep_s, chains)
    pose = HandPose(position=position, quaternion_wxyz=matrix_to_quat_np(R),
                    joints={n: float(v) for n, v in zip(hand.joint_names, q, strict=True)}, hand=hand.name)
    if not _pretouch_clear(sim, pose, config):
        return None
    counts["clear"] += 1
    outcome = run_touch(sim, pose, part, config.touch)
    if not outcome.success:
        return None
    counts["touched"] += 1
    perturbed = [perturb(pose, rng, config.perturb_translation_m, config.perturb_rotation_deg)
                 for _ in range(config.perturbations)]
    trials = trials_until_hopeless(lambda p: run_touch(sim, p, part, config.touch), perturbed, need)
    passes = sum(t.success for t in trials)
    if passes < need:  # (a round stops once it cannot pass: the same verdict)
        return None
    counts["robust"] += 1
    return (passes, len(outcome.fingers_on_part), -float(outcome.max_depth_m or 0.0)), pose, outcome, passes
