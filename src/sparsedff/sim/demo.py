"""Demo synthesis: the simulator makes the demonstration grasp on a source scene.

In the paper a person placed each demo on the source point cloud. Here a search does it, on the
simulator side (it reads ``gt.json``; the method never does):

1. sample an aim point on the object's preferred region (:data:`REGION_PRIORS`: a bowl by its
   rim, the drill by its handle, a box by its sides, ...) and a palm pose facing it: the palm
   normal (−y) within ``approach_tilt_deg`` of the inward surface normal, a random roll, and
   the aim point at a random spot in front of the palm (``offset_x_m``, ``standoff_m``,
   ``along_m`` in the palm frame);
2. reject poses where the open hand at the grasp pose or at the pre-grasp penetrates the
   object or the table;
3. close the fingers in simulation, the hand held still, from the open hand toward a random
   closing synergy (:data:`SHADOW_SYNERGY`); when a link touches anything, the joints from the
   finger's base to that link stop where they are (the rest of the finger goes on curling), so
   the recorded joints are the angles at contact;
4. run the lift test (:func:`~sparsedff.sim.grasp.run_trial`, the protocol every method is
   judged by, whose squeeze adds the grip force) and check that the fingers touch the
   preferred region;
5. re-run it under ``perturbations`` random pose errors of ``perturb_translation_m`` and
   ``perturb_rotation_deg`` of the palm and ``perturb_joint_rad`` of every free joint (the
   errors a transfer makes); a candidate that fails at most ``allowed_failures`` of them is
   robust. One that passes at least ``refine_min_passes`` is re-centred on the perturbed
   poses it passed (their mean palm pose) and tested again with fresh perturbations, up to
   ``refine_steps`` times.

The best robust candidate (most perturbation passes, then least slip, then most lift) among
the first ``keep`` found is the demo. None within ``max_candidates`` is an :class:`InputError`.

Frames as in :mod:`sparsedff.sim.grasp`: the demo pose is ``T_world_palm`` in the source scene.
"""

from __future__ import annotations

import argparse
import importlib.resources
import json
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt
import torch
from pydantic import BaseModel, ConfigDict, Field

from sparsedff.errors import InputError
from sparsedff.hand.model import HandModel, shadow_hand
from sparsedff.hand.pose import HandPose, read_pose
from sparsedff.sim.assets import VisualPart
from sparsedff.sim.grasp import GraspOutcome, run_trial
from sparsedff.sim.grasp_config import GraspConfig
from sparsedff.sim.handsim import Contact, GraspSim, HAND_PREFIX, build_grasp_sim, couple_joints, load_gt, open_joints, pregrasp_position, sample_triangles, settled_gt
from sparsedff.sim.objects import LIBRARY_NAMES, make_object
from sparsedff.sim.tabletop import SceneRequest
from sparsedff.sim.touch import TouchConfig, TouchOutcome, on_region, region_of, run_touch
from sparsedff.transforms import matrix_to_quat_np, mean_rotation_np, rotvec_to_matrix_np

FloatArray = npt.NDArray[np.float64]

#: The objects whose demos ship as package data (the benchmark's source objects).
DEMO_OBJECTS: tuple[str, ...] = ("box1", "drill", "bowl1", "mug", "monkey", "small_bear", "big_bear")
#: The stored touch demos (paper §4.2), as (object, body part): the monkey's head and rear.
TOUCH_DEMOS: tuple[tuple[str, str], ...] = (("monkey", "head"), ("monkey", "rear"))

#: Finger shapes of a touch (a caress, a pat): the range of each joint's target, as
#: :data:`SHADOW_SYNERGY`: slightly curled fingers, the thumb along the palm.
TOUCH_SYNERGY: dict[str, tuple[float, float]] = {
    "J3": (-0.2, 0.2),
    "J2": (0.0, 0.8),
    "J1": (0.0, 0.8),
    "LFJ4": (0.0, 0.3),
    "THJ4": (0.0, 0.8),
    "THJ3": (0.0, 0.6),
    "THJ2": (-0.2, 0.2),
    "THJ1": (-0.3, 0.3),
    "THJ0": (-0.5, 0.0),
}

#: Closing synergy of the Shadow Hand: the range each joint's closed target is drawn from,
#: radians, keyed by full joint name or by the finger joint suffix (``J3``: spread, ``J2``
#: proximal, ``J1`` middle flexion; J0 follows J1 through the coupling). The thumb rotates
#: into opposition (THJ4, THJ3) and curls (THJ1, THJ0 toward −).
SHADOW_SYNERGY: dict[str, tuple[float, float]] = {
    "J3": (-0.2, 0.2),
    "J2": (0.9, 1.5),
    "J1": (0.6, 1.4),
    "LFJ4": (0.0, 0.5),
    "THJ4": (0.6, 1.047),
    "THJ3": (0.6, 1.3),
    "THJ2": (-0.26, 0.26),
    "THJ1": (-0.5, 0.5),
    "THJ0": (-1.0, 0.0),
}


class RegionPrior(BaseModel):
    """Where on an object a demo grasp should be.

    Attributes:
        target_parts: part labels the aim point is sampled on.
        allowed_parts: part labels the fingers (every link but the root) may touch.
        min_allowed_fraction: share of the fingers' normal force on the object that must be
            on ``allowed_parts``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    target_parts: tuple[str, ...]
    allowed_parts: tuple[str, ...]
    min_allowed_fraction: float = Field(0.7, ge=0.0, le=1.0)


#: Region priors by object name, then by category (:mod:`sparsedff.sim.objects`).
REGION_PRIORS: dict[str, RegionPrior] = {
    "box": RegionPrior(target_parts=("large_face", "narrow_side"), allowed_parts=("large_face", "narrow_side")),
    "bowl": RegionPrior(target_parts=("rim",), allowed_parts=("rim", "inner_wall", "outer_wall")),
    "mug": RegionPrior(target_parts=("outer_wall", "rim"), allowed_parts=("outer_wall", "rim", "inner_wall")),
    "drill": RegionPrior(target_parts=("handle",), allowed_parts=("handle",), min_allowed_fraction=0.6),
    "toy": RegionPrior(target_parts=("body", "head"), allowed_parts=("body", "head", "ears", "nose", "arms")),
    "big_bear": RegionPrior(target_parts=("head", "nose"), allowed_parts=("head", "nose", "ears")),
    "mesh": RegionPrior(target_parts=("object",), allowed_parts=("object",)),
}


class DemoConfig(BaseModel):
    """Settings of the demo search (one setting for every object)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_candidates: int = Field(4000, ge=1)
    """Palm poses sampled before giving up."""
    keep: int = Field(3, ge=1)
    """Robust candidates to find before choosing the best."""
    perturbations: int = Field(8, ge=0)
    """Pose perturbations each candidate that lifts is re-tested under."""
    allowed_failures: int = Field(1, ge=0)
    """Perturbed trials that may fail in a robust candidate (each perturbation is the full
    5 mm and 5°, so one of eight failing still leaves a wide basin)."""
    perturb_translation_m: float = Field(0.005, ge=0.0)
    """Size of each perturbation's translation (random direction), metres."""
    perturb_rotation_deg: float = Field(5.0, ge=0.0)
    """Size of each perturbation's rotation (random axis through the palm origin), degrees."""
    perturb_joint_rad: float = Field(0.05, ge=0.0)
    """σ of the Gaussian error added to each free joint in every perturbation, radians: the
    size of the joint errors transfers make (0.03–0.07 rad rms on the drill, docs/benchmark.md).
    A demo that holds only at its own joints fails transfers that land within millimetres."""
    refine_steps: int = Field(2, ge=0)
    """Times a candidate that fails some perturbations is re-centred on the ones it passed
    (the mean palm pose) and re-tested with fresh perturbations."""
    refine_min_passes: int = Field(4, ge=0)
    """Perturbation passes a candidate needs to be re-centred rather than dropped."""
    approach_tilt_deg: float = Field(25.0, ge=0.0)
    """Spread of the palm normal around the inward surface normal, degrees (Gaussian σ)."""
    max_approach_up: float = Field(0.2, ge=-1.0, le=1.0)
    """Largest world-z component of the approach direction (the palm normal): no grasps from
    below."""
    offset_x_m: tuple[float, float] = (-0.01, 0.04)
    """Range of the aim point's palm-frame x (across the palm, + toward the thumb), metres."""
    standoff_m: tuple[float, float] = (0.0, 0.04)
    """Range of the gap between the palm face and the aim point, metres."""
    along_m: tuple[float, float] = (0.04, 0.12)
    """Range of the aim point's palm-frame z (along the fingers), metres."""
    clearance_m: float = Field(0.002, ge=0.0)
    """Deepest penetration the open hand may have at the grasp pose and the pre-grasp, metres."""
    sweep_s: float = Field(0.8, gt=0.0)
    """Duration of the closing sweep, seconds."""
    min_fingers: int = Field(3, ge=1)
    """Fingers (thumb included) that must touch the object after the sweep."""
    require_thumb: bool = True
    """Whether the thumb must be one of them (an opposing grasp)."""
    grasp: GraspConfig = GraspConfig()
    """The execution protocol the candidates are judged by (the benchmark's)."""


class TouchDemoConfig(BaseModel):
    """Settings of the touch demo search (:func:`synthesize_touch_demo`; one setting for every toy).

    The palm is aimed as in :class:`DemoConfig` (the aim point in front of it), then the flat
    hand is lowered along the palm normal from the pre-touch until it first touches the object
    and pressed ``press_m`` further (a palm laid on the part, not sunk into a bulge beside it);
    the fingers curl from the flat hand toward a random :data:`TOUCH_SYNERGY` shape until they
    touch, and the pose must pass the touch test (:func:`~sparsedff.sim.touch.run_touch`) and
    ``perturbations`` perturbed copies of it with at most ``allowed_failures`` failures.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_candidates: int = Field(3000, ge=1)
    """Palm poses sampled before giving up."""
    keep: int = Field(3, ge=1)
    """Robust candidates to find before choosing the best."""
    perturbations: int = Field(8, ge=0)
    """Pose perturbations each touching candidate is re-tested under."""
    allowed_failures: int = Field(2, ge=0)
    """Perturbed trials that may fail in a robust candidate."""
    perturb_translation_m: float = Field(0.003, ge=0.0)
    """Size of each perturbation's translation (random direction), metres (smaller than a
    grasp's: a touch has no closing to absorb a pose error along the palm normal)."""
    perturb_rotation_deg: float = Field(3.0, ge=0.0)
    """Size of each perturbation's rotation (random axis through the palm origin), degrees."""
    approach_tilt_deg: float = Field(15.0, ge=0.0)
    """Spread of the palm normal around the inward surface normal, degrees (Gaussian σ)."""
    max_approach_up: float = Field(-0.3, ge=-1.0, le=1.0)
    """Largest world-z component of the approach direction (the palm normal): a touch comes
    from above (a pat on a toy's rear, a caress of its head)."""
    offset_x_m: tuple[float, float] = (-0.01, 0.03)
    """Range of the aim point's palm-frame x (across the palm), metres."""
    standoff_m: tuple[float, float] = (0.0, 0.0)
    """Gap between the palm face and the aim point before the landing (which then sets the
    depth), metres."""
    along_m: tuple[float, float] = (0.01, 0.07)
    """Range of the aim point's palm-frame z (along the fingers; the palm is about 0–9 cm), metres."""
    press_m: tuple[float, float] = (0.002, 0.006)
    """Range of how far the palm is pressed in beyond its first contact, metres."""
    landing_step_m: float = Field(0.002, gt=0.0)
    """Step of the palm's landing search, metres."""
    clearance_m: float = Field(0.002, ge=0.0)
    """Deepest penetration the hand may have at the pre-touch, metres."""
    sweep_s: float = Field(0.8, gt=0.0)
    """Duration of the fingers' curling sweep, seconds."""
    touch: TouchConfig = TouchConfig()
    """The protocol and criterion the candidates are judged by (the benchmark's)."""


@dataclass(frozen=True)
class _HandChains:
    """The hand's fingers: for each joint and collision geom, its finger and link.

    ``finger`` indexes the root's child links (the Shadow Hand's knuckles, ``lfmetacarpal`` and
    ``thbase``); ``stop[l]`` lists the joints to freeze when link ``l`` touches something (the
    joints from the finger's base down to ``l``). The thumb is the finger whose base lies
    farthest toward the root frame's +x (the thumb side of the Shadow Hand's palm).
    """

    fingers: tuple[str, ...]
    joint_finger: npt.NDArray[np.int64]
    geom_link: dict[int, int]
    stop: dict[int, npt.NDArray[np.int64]]
    thumb: int


def _chains(sim: GraspSim) -> _HandChains:
    hand, m = sim.hand, sim.model
    parents = hand.link_parents
    base = np.zeros(hand.num_links, dtype=np.int64)
    for link in range(1, hand.num_links):
        a = link
        while parents[a] != 0:
            a = int(parents[a])
        base[link] = a
    fingers = tuple(hand.link_names[b] for b in sorted(set(base[1:].tolist())))
    joint_link = np.asarray([j.link for j in hand.joints], dtype=np.int64)
    joint_finger = np.asarray([fingers.index(hand.link_names[base[lk]]) for lk in joint_link], dtype=np.int64)
    stop: dict[int, npt.NDArray[np.int64]] = {}
    for link in range(1, hand.num_links):
        path = set()
        a = link
        while a != 0:
            path.add(a)
            a = int(parents[a])
        stop[link] = np.flatnonzero(np.isin(joint_link, list(path)))
    names = {n: i for i, n in enumerate(hand.link_names)}
    geom_link = {int(g): names[m.body(m.geom_bodyid[g]).name.removeprefix(HAND_PREFIX)] for g in sim.hand_geoms}
    identity = torch.eye(3, dtype=torch.float64)[None]
    T = hand.forward(torch.zeros(1, 3, dtype=torch.float64), identity, torch.as_tensor(hand.default_q())[None])[0]
    thumb = max(range(len(fingers)), key=lambda f: float(T[names[fingers[f]], 0, 3]))
    return _HandChains(fingers, joint_finger, geom_link, stop, thumb)


def _synergy_ranges(hand: HandModel, synergy: dict[str, tuple[float, float]] = SHADOW_SYNERGY) -> FloatArray:
    """(J, 2) range of each joint's closed target (:data:`SHADOW_SYNERGY` or another synergy)."""
    out = np.zeros((hand.num_joints, 2))
    coupled = {c.joint for c in hand.couplings}
    for i, name in enumerate(hand.joint_names):
        key = name if name in synergy else name[-2:]
        if key in synergy:
            out[i] = synergy[key]
        elif name not in coupled:
            raise InputError(name, "demo synthesis knows the closing synergy of the Shadow Hand only")
    return out


def region_prior(name: str, category: str) -> RegionPrior:
    """The region prior of an object (by library name, else by category)."""
    return REGION_PRIORS.get(name) or REGION_PRIORS.get(category) or REGION_PRIORS["mesh"]


# ---------------------------------------------------------------------- search pieces


def _world_triangles(sim: GraspSim, keep: Callable[[str, VisualPart], bool]) -> list[tuple[str, FloatArray]]:
    """(body name, (F, 3, 3) world-frame triangles) of every object visual ``keep(body, visual)``
    accepts, in the current state, bodies in asset order."""
    out = []
    for body in sim.asset.bodies:
        bid = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, f"object/{body.name}")
        R, p = sim.data.xmat[bid].reshape(3, 3), sim.data.xpos[bid]
        out += [(body.name, part.vertices[part.faces] @ R.T + p) for part in body.visuals if keep(body.name, part)]
    return out


def _oriented(tri: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(F, 3, 3) triangles → the non-degenerate ones (F', 3, 3), their outward unit normals
    (F', 3) and areas (F',)."""
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    keep = area > 1e-12
    return tri[keep], cross[keep] / (2 * area[keep, None]), area[keep]


def _aim_points(sim: GraspSim, parts: Sequence[str], rng: np.random.Generator, n: int = 4000) -> tuple[FloatArray, FloatArray]:
    """Samples (N, 3) on the object's visual parts ``parts`` with outward normals (N, 3), world
    frame, in the current (settled) state: each part label equally likely, area-uniform within
    it (so a small nose is aimed at as often as a large head)."""
    tris, nrms, weights = [], [], []
    for label in parts:
        found = [t for _, t in _world_triangles(sim, lambda body, part: part.label == label)]
        if not found:
            continue
        tri, nrm, area = _oriented(np.concatenate(found))
        tris.append(tri)
        nrms.append(nrm)
        weights.append(area / area.sum())
    if not tris:
        raise InputError(sim.asset.name, f"the object has no part labelled {', '.join(parts)}")
    tri, nrm = np.concatenate(tris), np.concatenate(nrms)
    points, face = sample_triangles(tri, n, rng, np.concatenate(weights))
    return points, nrm[face]


def _sample_palm(
    point: FloatArray, normal: FloatArray, rng: np.random.Generator, config: DemoConfig | TouchDemoConfig,
    palm_face_y: float,
) -> tuple[FloatArray, FloatArray] | None:
    """A palm pose ``(position, R_world_palm)`` aiming at ``point`` on a surface of ``normal``."""
    tilt = np.deg2rad(config.approach_tilt_deg)
    a = -normal + rng.normal(size=3) * tilt
    a /= np.linalg.norm(a)
    if a[2] > config.max_approach_up:
        return None
    y = -a
    z = rng.normal(size=3)
    z -= z.dot(y) * y
    z /= np.linalg.norm(z)
    R = np.stack([np.cross(y, z), y, z], axis=1)
    aim = np.array(
        [rng.uniform(*config.offset_x_m), palm_face_y - rng.uniform(*config.standoff_m), rng.uniform(*config.along_m)]
    )
    return point - R @ aim, R


def _palm_face_y(hand: HandModel) -> float:
    """Palm-frame y of the root link's collision face on the palm side (its most negative y)."""
    prims = hand.primitives
    lows = [
        prims.T_link_geom[i, 1, 3] - float(np.abs(prims.T_link_geom[i, 1, :3]) @ prims.half_extents[i])
        for i in range(len(prims)) if prims.links[i] == 0
    ]
    return float(min(lows)) if lows else 0.0


def _hand_fits(sim: GraspSim, positions: Iterable[FloatArray], R: FloatArray, q: FloatArray, clearance_m: float) -> bool:
    """Whether the hand (joints ``q``, rotation ``R``) penetrates neither the object nor the
    table by more than ``clearance_m`` at any of the palm ``positions``, checked in order."""
    for p in positions:
        sim.reset()
        sim.place_hand(p, R, q)
        if max(sim.penetration()) > clearance_m:
            return False
    return True


def _open_hand_clear(sim: GraspSim, position: FloatArray, R: FloatArray, config: DemoConfig) -> bool:
    """Whether the open hand fits at the grasp pose and at its pre-grasp."""
    pre = position + config.grasp.backoff_m * R[:, 1]
    return _hand_fits(sim, (position, 0.5 * (position + pre), pre), R, open_joints(sim.hand), config.clearance_m)


def close_until_contact(
    sim: GraspSim,
    position: FloatArray,
    R: FloatArray,
    q_closed: FloatArray,
    sweep_s: float,
    chains: _HandChains | None = None,
) -> tuple[FloatArray, set[int]]:
    """Close the hand held at ``T_world_palm`` from open toward ``q_closed``, link by link.

    Each servo target moves linearly from the open hand to ``q_closed`` over ``sweep_s``; when a
    link touches anything but the hand, the joints from its finger's base to it keep the angles
    they have. Returns the joint angles at the end (J,) and the fingers that touched the object
    (indices into the root's child links). ``chains`` caches :func:`_chains` of ``sim``.
    """
    chains = chains or _chains(sim)
    m, d = sim.model, sim.data
    q_open = open_joints(sim.hand)
    sim.reset()
    sim.place_hand(position, R, q_open)
    frozen = np.zeros(sim.hand.num_joints, dtype=bool)
    target = q_open.copy()
    objects = set(sim.object_geoms.tolist())
    touched: set[int] = set()
    n = max(1, int(round(sweep_s / m.opt.timestep)))
    for k in range(n):
        s = (k + 1) / n
        target = np.where(frozen, target, q_open + s * (q_closed - q_open))
        sim.set_targets(target)
        mujoco.mj_step(m, d)
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            for hg, og in ((g1, g2), (g2, g1)):
                link = chains.geom_link.get(hg)
                if link is None or og in chains.geom_link or link == 0:
                    continue
                stop = chains.stop[link]
                newly = stop[~frozen[stop]]
                if newly.size:
                    target[newly] = d.qpos[sim.joint_qpos[newly]]
                    frozen[newly] = True
                if og in objects:
                    touched.add(int(chains.joint_finger[stop[-1]]) if stop.size else -1)
    return sim.hand_joints(), touched


def _finger_fraction(contacts: Iterable[Contact], prior: RegionPrior, root: str) -> tuple[float, float]:
    """(share of the fingers' normal force on the object that is on allowed parts, total force)."""
    total, good = 0.0, 0.0
    for c in contacts:
        if c.other != "object" or c.hand_link == root:
            continue
        total += c.normal_force_n
        if c.part in prior.allowed_parts:
            good += c.normal_force_n
    return (good / total if total > 0 else 0.0), total


def perturb(pose: HandPose, rng: np.random.Generator, translation_m: float, rotation_deg: float,
            joint_rad: float = 0.0, hand: HandModel | None = None) -> HandPose:
    """The pose with its palm moved by ``translation_m`` in a random direction and turned by
    ``rotation_deg`` about a random axis through the palm origin; with ``joint_rad``, each of
    ``hand``'s free joints moved by a Gaussian error of that σ (the coupled joints follow in
    the execution, which drives them from the joints they follow)."""
    d = rng.normal(size=3)
    w = rng.normal(size=3)
    dR = rotvec_to_matrix_np(np.deg2rad(rotation_deg) * w / np.linalg.norm(w))
    joints = dict(pose.joints)
    if joint_rad > 0:
        hand = hand or shadow_hand()
        for name in hand.free_joint_names:
            joints[name] = joints[name] + float(rng.normal(0.0, joint_rad))
    return HandPose(
        position=pose.position + translation_m * d / np.linalg.norm(d),
        quaternion_wxyz=matrix_to_quat_np(pose.rotation @ dR),
        joints=joints,
        hand=pose.hand,
    )


@dataclass(frozen=True)
class _Candidate:
    pose: HandPose
    outcome: GraspOutcome
    passes: int
    slip_m: float
    lift_m: float
    region_fraction: float

    @property
    def score(self) -> tuple[int, float, float]:
        return (self.passes, -self.slip_m, self.lift_m)


def recentre(pose: HandPose, passing: Sequence[HandPose]) -> HandPose:
    """The mean palm pose and mean joints of ``pose`` and the perturbed poses that passed."""
    group = [pose, *passing]
    rotation = mean_rotation_np(np.stack([p.rotation for p in group]))
    return HandPose(
        position=np.mean([p.position for p in group], axis=0),
        quaternion_wxyz=matrix_to_quat_np(rotation),
        joints={name: pose.joints[name] if all(p.joints[name] == pose.joints[name] for p in group)
                else float(np.mean([p.joints[name] for p in group])) for name in pose.joints},
        hand=pose.hand,
    )


def _robustness(
    sim: GraspSim, pose: HandPose, outcome: GraspOutcome, rng: np.random.Generator, config: DemoConfig, need: int
) -> tuple[HandPose, GraspOutcome, int, float, float] | None:
    """Test a lifting candidate under perturbations, re-centring it on the passing ones up to
    ``refine_steps`` times. Returns (pose, outcome, passes, mean slip, least lift) once it is
    robust, else ``None``."""
    for step in range(config.refine_steps + 1):
        perturbed = [
            perturb(pose, rng, config.perturb_translation_m, config.perturb_rotation_deg, config.perturb_joint_rad,
                    sim.hand)
            for _ in range(config.perturbations)
        ]
        trials = [run_trial(sim, p, config.grasp) for p in perturbed]
        passes = sum(t.success for t in trials)
        if passes >= need:
            good = [t for t in (outcome, *trials) if t.success]
            slips = [t.slip_m for t in good if t.slip_m is not None]
            return pose, outcome, passes, float(np.mean(slips)), min(t.lift_m for t in good)
        if step == config.refine_steps or passes < config.refine_min_passes:
            return None
        pose = recentre(pose, [p for p, t in zip(perturbed, trials, strict=True) if t.success])
        outcome = run_trial(sim, pose, config.grasp)
        if not outcome.success:
            return None
    return None


def synthesize_demo(
    scene: str | Path | dict[str, Any],
    seed: int = 0,
    config: DemoConfig | None = None,
    hand: HandModel | None = None,
    progress: Callable[[dict[str, int]], None] | None = None,
) -> HandPose:
    """Search a demonstration grasp on a simulated scene's object that passes the lift test robustly.

    Args:
        scene: the scene directory (its ``gt.json`` is read), or the parsed ``gt.json``.
        seed: seed of the search.
        config: search settings.
        hand: the hand (default: the Shadow Hand; the closing synergy is the Shadow Hand's).
        progress: called after every candidate with the running counts (``candidates``,
            ``clear``, ``swept``, ``lifted``, ``in_region``, ``robust``).

    Returns:
        The demo pose (``T_world_palm`` and joints at contact); ``extra["demo"]`` records the
        search (seed, counts, the chosen candidate's outcome figures and contact parts).

    Raises:
        InputError: no robust grasp within ``config.max_candidates`` candidates.
    """
    config = config or DemoConfig()
    hand = hand or shadow_hand()
    t0 = time.perf_counter()
    gt = load_gt(scene)
    sim = build_grasp_sim(gt, config.grasp, hand)
    prior = region_prior(sim.request.object if not sim.request.is_mesh else "", sim.asset.category)
    rng = np.random.default_rng(seed)
    sim.reset()
    mujoco.mj_forward(sim.model, sim.data)
    points, normals = _aim_points(sim, prior.target_parts, rng)
    ranges = _synergy_ranges(hand)
    chains = _chains(sim)
    face_y = _palm_face_y(hand)
    need = max(0, config.perturbations - config.allowed_failures)
    counts = {"candidates": 0, "clear": 0, "swept": 0, "lifted": 0, "in_region": 0, "robust": 0}
    found: list[_Candidate] = []

    for _ in range(config.max_candidates):
        if progress is not None and counts["candidates"]:
            progress(dict(counts))
        counts["candidates"] += 1
        i = int(rng.integers(len(points)))
        sampled = _sample_palm(points[i], normals[i], rng, config, face_y)
        q_closed = couple_joints(hand, rng.uniform(ranges[:, 0], ranges[:, 1]))
        if sampled is None or not _open_hand_clear(sim, *sampled, config):
            continue
        counts["clear"] += 1
        position, R = sampled
        q, touched = close_until_contact(sim, position, R, q_closed, config.sweep_s, chains)
        if len(touched) < config.min_fingers or (config.require_thumb and chains.thumb not in touched):
            continue
        counts["swept"] += 1
        pose = HandPose(position=position, quaternion_wxyz=matrix_to_quat_np(R),
                        joints={n: float(v) for n, v in zip(hand.joint_names, q, strict=True)}, hand=hand.name)
        outcome = run_trial(sim, pose, config.grasp)
        if not outcome.success:
            continue
        counts["lifted"] += 1
        fraction, _ = _finger_fraction(outcome.contacts_grasped, prior, hand.root_body)
        if fraction < prior.min_allowed_fraction:
            continue
        counts["in_region"] += 1
        robust = _robustness(sim, pose, outcome, rng, config, need)
        if robust is None:
            continue
        pose, outcome, passes, slip, lift = robust
        fraction, _ = _finger_fraction(outcome.contacts_grasped, prior, hand.root_body)
        if fraction < prior.min_allowed_fraction:
            continue
        counts["robust"] += 1
        found.append(_Candidate(pose, outcome, passes, slip, lift, fraction))
        if len(found) >= config.keep:
            break

    if not found:
        raise InputError(
            gt.get("request", {}).get("object", "scene"),
            f"no stable grasp found after {counts['candidates']} candidates "
            f"({counts['lifted']} lifted, {counts['in_region']} in the {'/'.join(prior.target_parts)} region, "
            f"none robust to {config.perturbations} perturbations)",
        )
    best = max(found, key=lambda c: c.score)
    parts = sorted({c.part for c in best.outcome.contacts_grasped if c.other == "object" and c.part})
    record = {
        "seed": seed,
        "object": sim.asset.name,
        "request": sim.request.model_dump(mode="json"),
        "counts": counts,
        "perturbation_passes": f"{best.passes}/{config.perturbations}",
        "perturbation": {"translation_m": config.perturb_translation_m, "rotation_deg": config.perturb_rotation_deg,
                         "joint_rad": config.perturb_joint_rad},
        "lift_m": best.outcome.lift_m,
        "slip_m": best.outcome.slip_m,
        "region_fraction": best.region_fraction,
        "contact_parts": parts,
        "search_s": time.perf_counter() - t0,
    }
    return HandPose(position=best.pose.position, quaternion_wxyz=best.pose.quaternion_wxyz, joints=best.pose.joints,
                    hand=hand.name, extra={"demo": record})


def _region_aim_points(sim: GraspSim, part: str, rng: np.random.Generator, n: int = 4000) -> tuple[FloatArray, FloatArray]:
    """Samples (N, 3) on body part ``part``'s visual surface with outward normals (N, 3), world
    frame, current state, area-uniform."""
    region = region_of(sim, part)
    tris, nrms, owner = [], [], []
    for body, found in _world_triangles(sim, lambda body, visual: region.bodies is None or body in region.bodies):
        tri, nrm, _ = _oriented(found)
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
    return _hand_fits(sim, (pregrasp_position(pose, b) for b in backs), pose.rotation, q, config.clearance_m)


def _land_palm(sim: GraspSim, position: FloatArray, R: FloatArray, config: TouchDemoConfig) -> FloatArray | None:
    """Lower the flat hand along the palm normal (−y) from the pre-touch until it first touches
    the object; the palm position there, or ``None`` if the table or nothing comes first."""
    q_open = open_joints(sim.hand)
    back = config.touch.backoff_m
    for k in range(int(2 * back / config.landing_step_m) + 1):
        p = position + (back - k * config.landing_step_m) * R[:, 1]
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
) -> HandPose:
    """Search a demonstration touch of body part ``part`` that passes the touch test robustly.

    The palm is aimed at a random point of the part (:func:`_sample_palm`, pressed in by
    ``standoff_m``), the fingers curl toward a random :data:`TOUCH_SYNERGY` shape until they
    touch something (:func:`close_until_contact`), and the pose must pass
    :func:`~sparsedff.sim.touch.run_touch` and its perturbed copies. The best robust candidate
    (most perturbation passes, then most fingers on the part, then the shallowest contact) among
    the first ``keep`` is the demo; ``extra["demo"]`` records the search.

    Raises:
        InputError: the object has no such part, or no robust touch within ``max_candidates``.
    """
    config = config or TouchDemoConfig()
    hand = hand or shadow_hand()
    t0 = time.perf_counter()
    gt = load_gt(scene)
    sim = build_grasp_sim(gt, GraspConfig(), hand)
    rng = np.random.default_rng(seed)
    sim.reset()
    mujoco.mj_forward(sim.model, sim.data)
    points, normals = _region_aim_points(sim, part, rng)
    ranges = _synergy_ranges(hand, TOUCH_SYNERGY)
    chains = _chains(sim)
    face_y = _palm_face_y(hand)
    need = max(0, config.perturbations - config.allowed_failures)
    counts = {"candidates": 0, "clear": 0, "touched": 0, "robust": 0}
    found: list[tuple[tuple[int, int, float], HandPose, TouchOutcome, int]] = []
    for _ in range(config.max_candidates):
        if progress is not None and counts["candidates"]:
            progress(dict(counts))
        counts["candidates"] += 1
        i = int(rng.integers(len(points)))
        sampled = _sample_palm(points[i], normals[i], rng, config, face_y)
        q_shape = couple_joints(hand, rng.uniform(ranges[:, 0], ranges[:, 1]))
        if sampled is None:
            continue
        position, R = sampled
        landed = _land_palm(sim, position, R, config)
        if landed is None:
            continue
        position = landed - rng.uniform(*config.press_m) * R[:, 1]
        q, _ = close_until_contact(sim, position, R, q_shape, config.sweep_s, chains)
        pose = HandPose(position=position, quaternion_wxyz=matrix_to_quat_np(R),
                        joints={n: float(v) for n, v in zip(hand.joint_names, q, strict=True)}, hand=hand.name)
        if not _pretouch_clear(sim, pose, config):
            continue
        counts["clear"] += 1
        outcome = run_touch(sim, pose, part, config.touch)
        if not outcome.success:
            continue
        counts["touched"] += 1
        trials = [run_touch(sim, perturb(pose, rng, config.perturb_translation_m, config.perturb_rotation_deg), part,
                            config.touch) for _ in range(config.perturbations)]
        passes = sum(t.success for t in trials)
        if passes < need:
            continue
        counts["robust"] += 1
        found.append(((passes, len(outcome.fingers_on_part), -float(outcome.max_depth_m or 0.0)), pose, outcome, passes))
        if len(found) >= config.keep:
            break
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


# ---------------------------------------------------------------------- stored demos


def canonical_source_request(name: str) -> SceneRequest:
    """The benchmark's source scene of a library object: at the table centre, yaw 0, seed 0,
    articulation seed 0 for the toys, default image size and depth noise."""
    if name not in LIBRARY_NAMES:
        raise InputError(name, f"not a library object ({', '.join(LIBRARY_NAMES)})")
    return SceneRequest(object=name, articulation=0 if make_object(name).articulated else None)


def demo_path(name: str, part: str | None = None) -> Path:
    """Where the stored demo of library object ``name`` lives (package data): its grasp, or
    with ``part`` its touch of that body part (``<name>.touch-<part>.json``)."""
    stem = name if part is None else f"{name}.touch-{part}"
    return Path(str(importlib.resources.files("sparsedff").joinpath("data", "demos", f"{stem}.json")))


def stored_demo(name: str, hand: HandModel | None = None, part: str | None = None) -> HandPose:
    """The stored demo of a library object (its grasp, or its touch of ``part``), on its
    :func:`canonical_source_request` scene."""
    path = demo_path(name, part)
    if not path.is_file():
        known = ", ".join(DEMO_OBJECTS) if part is None else ", ".join(f"{o} {p}" for o, p in TOUCH_DEMOS)
        raise InputError(name, f"no stored {'demo' if part is None else f'touch demo of the {part}'} (they exist for {known})")
    return read_pose(path, hand or shadow_hand())[0]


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
) -> list[GraspOutcome] | list[TouchOutcome]:
    """Execute a demo after re-placing its source object: random x/y in ±``xy_m`` and yaw.

    Each trial settles the object at the new placement (same articulation), moves the demo
    with the object's settled pose, and runs the lift test (or, with ``part``, the touch test
    of that body part).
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
        sim = build_grasp_sim(gt, config)
        out.append(run_trial(sim, pose, config) if part is None else run_touch(sim, pose, part))
    return out


def regenerate_demos(
    names: Sequence[str] = DEMO_OBJECTS,
    out_dir: str | Path | None = None,
    seed: int = 0,
    config: DemoConfig | None = None,
    check_trials: int = 10,
    attempts: int = 3,
    workers: int = 1,
    log: Callable[[str], None] | None = None,
) -> dict[str, dict[str, Any]]:
    """Re-make the stored demos: search each object's demo on its canonical source scene,
    keep it only if it passes ``check_trials`` re-placements, and write ``<name>.json``. A name
    ``object:part`` is a touch demo of that body part (:data:`TOUCH_DEMOS`;
    :func:`synthesize_touch_demo`, re-placements judged by the touch test), written to
    ``<object>.touch-<part>.json``.

    A search that finds nothing, or a demo that fails a re-placement, moves on to the next
    seed (at most ``attempts`` seeds; the last demo found is kept whatever its re-placement
    score, which its record shows; none found at all is an :class:`InputError`). Objects run in ``workers`` processes. Returns per object the search record with
    the re-placement successes; ``log`` gets one line per finished object. ``out_dir``
    defaults to the package's ``data/demos``.
    """
    out = Path(out_dir) if out_dir is not None else demo_path(DEMO_OBJECTS[0]).parent
    jobs = [(name, out, seed, config if ":" not in name else None, check_trials, attempts) for name in names]
    summary: dict[str, dict[str, Any]] = {}
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(_regenerate_one, jobs))
    else:
        results = [_regenerate_one(job) for job in jobs]
    failed = [f"{name}: {error}" for name, record, error in results if record is None]
    if failed:
        raise InputError("regenerate_demos", "; ".join(failed))
    for name, record, _ in results:
        assert record is not None
        summary[name] = record
        if log is not None:
            keys = ("seed", "counts", "perturbation_passes", "contact_parts", "fingers_on_part", "replacement", "search_s")
            log(json.dumps({name: {k: record[k] for k in keys if k in record}}))
    return summary


#: The command that regenerates the stored demos (recorded in each file).
REGENERATE_COMMAND = "python -m sparsedff.sim.demo --workers 2"
#: The command that regenerates the stored touch demos.
REGENERATE_TOUCH_COMMAND = "python -m sparsedff.sim.demo --workers 2 " + " ".join(f"{o}:{p}" for o, p in TOUCH_DEMOS)


def _regenerate_one(
    job: tuple[str, Path, int, DemoConfig | None, int, int],
) -> tuple[str, dict[str, Any] | None, str | None]:
    """One object of :func:`regenerate_demos` → (name, record, None) or (name, None, error)."""
    name, out, seed, config, check_trials, attempts = job
    obj, _, part = name.partition(":")
    request = canonical_source_request(obj)
    gt = settled_gt(request)
    demo, outcomes, wins, error = None, [], 0, None
    for attempt in range(attempts):
        try:
            found = synthesize_demo(gt, seed + attempt, config) if not part else synthesize_touch_demo(gt, part, seed + attempt)
        except InputError as exc:
            error = exc.problem
            continue
        demo = found
        outcomes = replacement_trials(request, demo, check_trials, seed=seed, part=part or None)
        wins = sum(o.success for o in outcomes)
        if wins == check_trials:
            break
    if demo is None:
        return name, None, error
    record = dict(demo.extra["demo"])
    record["replacement"] = {
        "trials": check_trials,
        "successes": wins,
        "xy_m": [-0.08, 0.08],
        "yaw_deg": [0, 360],
        **({"lift_m": [round(o.lift_m, 4) for o in outcomes]} if not part else
           {"reasons": [o.reason for o in outcomes]}),
    }
    if part:
        record["regenerate"] = REGENERATE_TOUCH_COMMAND
    else:
        joint = (config or DemoConfig()).perturb_joint_rad
        record["regenerate"] = f"{REGENERATE_COMMAND} {name}" + (
            f" --perturb-joint-rad {joint:g}" if joint != DemoConfig().perturb_joint_rad else "")
    final = HandPose(position=demo.position, quaternion_wxyz=demo.quaternion_wxyz, joints=demo.joints,
                     hand=demo.hand, extra={"demo": record})
    final.write(out / demo_path(obj, part or None).name)
    return name, record, None


def perturbation_check(name: str, trials: int = 16, seed: int = 123, config: DemoConfig | None = None,
                       demo: HandPose | None = None) -> int:
    """How many of ``trials`` perturbed copies of a demo (the stored one of ``name``, or
    ``demo``) still lift the object on its canonical scene: the search's robustness check
    (:func:`perturb` with ``config``'s palm and joint errors) on a larger, fixed sample."""
    config = config or DemoConfig()
    hand = shadow_hand()
    sim = build_grasp_sim(settled_gt(canonical_source_request(name)), config.grasp, hand)
    demo = demo or stored_demo(name, hand)
    rng = np.random.default_rng(seed)
    return sum(run_trial(sim, perturb(demo, rng, config.perturb_translation_m, config.perturb_rotation_deg,
                                      config.perturb_joint_rad, hand), config.grasp).success for _ in range(trials))


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m sparsedff.sim.demo [NAME ...] [--workers N] [--out DIR] [--perturb-joint-rad R]``: regenerate demos."""
    parser = argparse.ArgumentParser(prog="python -m sparsedff.sim.demo", description=main.__doc__)
    parser.add_argument("names", nargs="*", default=list(DEMO_OBJECTS),
                        help="library objects, or object:part for a touch demo (default: the benchmark's grasp sources)")
    parser.add_argument("--workers", type=int, default=1, help="objects searched in parallel processes")
    parser.add_argument("--out", type=Path, default=None, help="directory to write (default: the package data)")
    parser.add_argument("--perturb-joint-rad", type=float, default=DemoConfig().perturb_joint_rad,
                        help="σ of the joint errors of the robustness check, radians (0: the check before issue 14)")
    parser.add_argument("--check", action="store_true",
                        help="only check the stored demos: perturbed lifts out of 16 (no search, nothing written)")
    args = parser.parse_args(argv)
    config = DemoConfig(perturb_joint_rad=args.perturb_joint_rad)
    if args.check:
        for name in args.names:
            print(f"{name}: {perturbation_check(name, config=config)}/16 lifted under 5 mm, 5° and σ {config.perturb_joint_rad:g} rad")
        return
    regenerate_demos(args.names, out_dir=args.out, workers=args.workers, log=print, config=config)


if __name__ == "__main__":
    main()
