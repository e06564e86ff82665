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
   closing synergy (the hand description's ``synergy.grasp``); when a link touches anything, the joints from the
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
   ``refine_steps`` times. A round stops at the first failure that leaves it unable to pass
   (the same verdict, fewer simulations).

The best robust candidate (most perturbation passes, then least slip, then most lift) among
the first ``keep`` found is the demo. None within ``max_candidates`` is an :class:`InputError`.
Each candidate draws from its own random stream, so candidates are independent and can be
judged in ``workers`` processes with the same result (:mod:`sparsedff.sim.candidates`).

Frames as in :mod:`sparsedff.sim.grasp`: the demo pose is ``T_world_palm`` in the source scene.

The search's pieces (aim points, palm poses, the closing sweep, perturbations) serve the touch
search too (:mod:`sparsedff.sim.touch_demo`); the settings and region priors are in
:mod:`sparsedff.sim.demo_config`, the stored demos in :mod:`sparsedff.sim.demo_store`.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Collection, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from sparsedff.errors import InputError
from sparsedff.hand.hands import load_hand
from sparsedff.hand.model import HandModel
from sparsedff.hand.pose import HandPose
from sparsedff.sim.assets import VisualPart
from sparsedff.sim.demo_config import DemoConfig, RegionPrior, TouchDemoConfig, hand_search_config, region_prior
from sparsedff.sim.grasp import GraspOutcome, run_trial
from sparsedff.sim.grasp_config import GraspConfig
from sparsedff.sim.handsim import Contact, GraspSim, HAND_PREFIX, build_grasp_sim, load_gt, open_joints, sample_triangles
from sparsedff.transforms import matrix_to_quat_np, mean_rotation_np, rotvec_to_matrix_np

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class HandChains:
    """The hand's fingers: for each joint and collision geom, its finger and link.

    ``fingers`` are the base links of the hand's fingers (:meth:`HandModel.finger_links`), in
    link order; ``joint_finger`` gives each joint's finger (−1: none); ``stop[l]`` lists the
    joints to freeze when link ``l`` touches something (the joints from the finger's base down
    to ``l``). ``thumb`` indexes the description's thumb (−1: the hand has none).
    ``link_of_geom`` (ngeom,) gives each geom of the model its hand link (−1: not the hand's)
    and ``link_finger`` (L,) the finger that touches when a link does (−1: none), for
    :func:`close_until_contact`'s per-step test.
    """

    fingers: tuple[str, ...]
    joint_finger: npt.NDArray[np.int64]
    stop: dict[int, npt.NDArray[np.int64]]
    thumb: int
    link_of_geom: npt.NDArray[np.int64]
    link_finger: npt.NDArray[np.int64]


def hand_chains(sim: GraspSim) -> HandChains:
    hand, m = sim.hand, sim.model
    parents = hand.link_parents
    finger_links = hand.finger_links()
    bases = list(finger_links)
    base = np.zeros(hand.num_links, dtype=np.int64)
    for b, links in finger_links.items():
        base[links] = b
    fingers = tuple(hand.link_names[b] for b in bases)
    joint_link = np.asarray([j.link for j in hand.joints], dtype=np.int64)
    joint_finger = np.asarray([bases.index(int(base[lk])) if base[lk] else -1 for lk in joint_link], dtype=np.int64)
    stop: dict[int, npt.NDArray[np.int64]] = {}
    for link in range(1, hand.num_links):
        path = set()
        a = link
        while a != 0:
            path.add(a)
            a = int(parents[a])
        stop[link] = np.flatnonzero(np.isin(joint_link, list(path)))
    names = {n: i for i, n in enumerate(hand.link_names)}
    thumb = fingers.index(hand.link_names[hand.finger_bases[hand.thumb]]) if hand.thumb is not None else -1
    link_of_geom = np.full(m.ngeom, -1, dtype=np.int64)
    for g in sim.hand_geoms:
        link_of_geom[g] = names[m.body(m.geom_bodyid[g]).name.removeprefix(HAND_PREFIX)]
    link_finger = np.asarray([-1] + [int(joint_finger[stop[lk][-1]]) if stop[lk].size else -1
                                     for lk in range(1, hand.num_links)], dtype=np.int64)
    return HandChains(fingers, joint_finger, stop, thumb, link_of_geom, link_finger)


# ---------------------------------------------------------------------- search pieces


def world_triangles(sim: GraspSim, keep: Callable[[str, VisualPart], bool]) -> list[tuple[str, FloatArray]]:
    """(body name, (F, 3, 3) world-frame triangles) of every object visual ``keep(body, visual)``
    accepts, in the current state, bodies in asset order."""
    out = []
    for body in sim.asset.bodies:
        bid = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, f"object/{body.name}")
        R, p = sim.data.xmat[bid].reshape(3, 3), sim.data.xpos[bid]
        out += [(body.name, part.vertices[part.faces] @ R.T + p) for part in body.visuals if keep(body.name, part)]
    return out


def oriented(tri: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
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
        found = [t for _, t in world_triangles(sim, lambda body, part: part.label == label)]
        if not found:
            continue
        tri, nrm, area = oriented(np.concatenate(found))
        tris.append(tri)
        nrms.append(nrm)
        weights.append(area / area.sum())
    if not tris:
        raise InputError(sim.asset.name, f"the object has no part labelled {', '.join(parts)}")
    tri, nrm = np.concatenate(tris), np.concatenate(nrms)
    points, face = sample_triangles(tri, n, rng, np.concatenate(weights))
    return points, nrm[face]


def sample_palm(
    point: FloatArray, normal: FloatArray, rng: np.random.Generator, config: DemoConfig | TouchDemoConfig,
    palm_face_y: float, hand: HandModel,
) -> tuple[FloatArray, FloatArray] | None:
    """A hand pose ``(position, R_world_root)`` aiming at ``point`` on a surface of ``normal``.

    Drawn in the hand's palm frame (:attr:`HandModel.R_root_palm`: x across the palm, y its
    back, z toward the fingertips; the root frame for the Shadow Hand): the palm faces the
    surface, the aim point is at ``(offset_x, palm_face_y − standoff, along)``."""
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
    return point - R @ aim, hand.palm_to_root(R)


def palm_face_y(hand: HandModel) -> float:
    """Palm-frame y (:attr:`HandModel.R_root_palm`) of the root link's collision face on the
    palm side (its most negative y)."""
    prims = hand.primitives
    y = hand.R_root_palm[:, 1]
    lows = [
        float(y @ prims.T_link_geom[i, :3, 3]) - float(np.abs(y @ prims.T_link_geom[i, :3, :3]) @ prims.half_extents[i])
        for i in range(len(prims)) if prims.links[i] == 0
    ]
    return float(min(lows)) if lows else 0.0


def hand_fits(sim: GraspSim, positions: Iterable[FloatArray], R: FloatArray, q: FloatArray, clearance_m: float) -> bool:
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
    pre = position + config.grasp.backoff_m * sim.hand.back_world(R)
    return hand_fits(sim, (position, 0.5 * (position + pre), pre), R, open_joints(sim.hand), config.clearance_m)


def close_until_contact(
    sim: GraspSim,
    position: FloatArray,
    R: FloatArray,
    q_closed: FloatArray,
    sweep_s: float,
    chains: HandChains | None = None,
) -> tuple[FloatArray, set[int]]:
    """Close the hand held at ``T_world_palm`` from open toward ``q_closed``, link by link.

    Each servo target moves linearly from the open hand to ``q_closed`` over ``sweep_s``; when a
    link touches anything but the hand, the joints from its finger's base to it keep the angles
    they have. Returns the joint angles at the end (J,; clipped into the limits) and the fingers that touched the object
    (indices into the root's child links). ``chains`` caches :func:`hand_chains` of ``sim``.
    """
    chains = chains or hand_chains(sim)
    m, d = sim.model, sim.data
    q_open = open_joints(sim.hand)
    sim.reset()
    sim.place_hand(position, R, q_open)
    frozen = np.zeros(sim.hand.num_joints, dtype=bool)
    target = q_open.copy()
    is_object = np.zeros(m.ngeom, dtype=bool)
    is_object[sim.object_geoms] = True
    touched: set[int] = set()
    n = max(1, int(round(sweep_s / m.opt.timestep)))
    for k in range(n):
        s = (k + 1) / n
        target = np.where(frozen, target, q_open + s * (q_closed - q_open))
        sim.set_targets(target)
        mujoco.mj_step(m, d)
        if d.ncon:
            links, on_object = _links_in_contact(d.contact.geom, chains.link_of_geom, is_object)
            for link in links:
                stop = chains.stop[link]
                newly = stop[~frozen[stop]]
                if newly.size:
                    target[newly] = d.qpos[sim.joint_qpos[newly]]
                    frozen[newly] = True
            touched.update(chains.link_finger[on_object].tolist())
    # the servos may overshoot a limit by a hair (a jaw 0.05 mm past its stop): the pose keeps
    # the limit, so that it validates
    return np.clip(sim.hand_joints(), sim.hand.joint_limits[:, 0], sim.hand.joint_limits[:, 1]), touched


def _links_in_contact(
    pairs: npt.NDArray[np.int32], link_of_geom: npt.NDArray[np.int64], is_object: npt.NDArray[np.bool_]
) -> tuple[list[int], npt.NDArray[np.int64]]:
    """The hand links (not the root) in contact with anything but the hand, and those of them
    in contact with the object, from the contacts' geom pairs (ncon, 2) of one step: the links
    whose fingers :func:`close_until_contact` stops (distinct, ascending)."""
    hand_link = link_of_geom[pairs]  # (ncon, 2)
    other = hand_link[:, ::-1]
    outside = (hand_link > 0) & (other < 0)  # a hand link (not the root) against a geom not the hand's
    links = hand_link[outside]
    return np.unique(links).tolist(), np.unique(links[is_object[pairs[:, ::-1][outside]]])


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


def holding_fingers(contacts: Iterable[Contact], chains: HandChains, hand: HandModel) -> set[int]:
    """The fingers (indices into ``chains.fingers``) with a link on the object in ``contacts``."""
    return {int(chains.link_finger[hand.link_index(c.hand_link)]) for c in contacts if c.other == "object"} - {-1}


def _enough_fingers(fingers: Collection[int], need: int, thumb: bool, chains: HandChains) -> bool:
    """Whether ``fingers`` (indices into ``chains.fingers``) are at least ``need`` (at most the
    hand's number of fingers) and, with ``thumb``, include the hand's thumb where it names one."""
    return (len(fingers) >= min(need, len(chains.fingers))
            and not (thumb and chains.thumb >= 0 and chains.thumb not in fingers))


def _held(outcome: GraspOutcome, chains: HandChains, hand: HandModel, prior: RegionPrior,
          config: DemoConfig) -> float | None:
    """A lifting candidate's region fraction (:func:`_finger_fraction`) if its grasp at the end
    of the squeeze is where ``prior`` wants it and held as ``config`` asks
    (:attr:`DemoConfig.hold_fingers`, ``hold_thumb``), else ``None``."""
    fraction, _ = _finger_fraction(outcome.contacts_grasped, prior, hand.root_body)
    held = holding_fingers(outcome.contacts_grasped, chains, hand)
    ok = fraction >= prior.min_allowed_fraction and _enough_fingers(held, config.hold_fingers, config.hold_thumb, chains)
    return fraction if ok else None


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
        hand = hand or load_hand()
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


def trials_until_hopeless(run: Callable[[HandPose], Any], poses: Sequence[HandPose], need: int) -> list[Any]:
    """``run(pose)`` for ``poses`` in order (outcomes with ``.success``), stopped as soon as
    ``need`` passes are out of reach: the remaining trials could not change the verdict."""
    outcomes: list[Any] = []
    for pose in poses:
        outcomes.append(run(pose))
        if sum(o.success for o in outcomes) + len(poses) - len(outcomes) < need:
            break
    return outcomes


def _robustness(
    sim: GraspSim, pose: HandPose, outcome: GraspOutcome, rng: np.random.Generator, config: DemoConfig, need: int
) -> tuple[HandPose, GraspOutcome, int, float, float] | None:
    """Test a lifting candidate under perturbations, re-centring it on the passing ones up to
    ``refine_steps`` times. Returns (pose, outcome, passes, mean slip, least lift) once it is
    robust, else ``None``. A round stops once it cannot pass (``need`` in the last round, else
    enough to be re-centred): the same verdict, fewer simulations."""
    for step in range(config.refine_steps + 1):
        perturbed = [
            perturb(pose, rng, config.perturb_translation_m, config.perturb_rotation_deg, config.perturb_joint_rad,
                    sim.hand)
            for _ in range(config.perturbations)
        ]
        survive = need if step == config.refine_steps else min(need, config.refine_min_passes)
        trials = trials_until_hopeless(
            lambda p: run_trial(sim, p, config.grasp, stop_when_hopeless=config.stop_hopeless_lifts), perturbed, survive)
        passes = sum(t.success for t in trials)
        if passes >= need:
            good = [t for t in (outcome, *trials) if t.success]
            slips = [t.slip_m for t in good if t.slip_m is not None]
            return pose, outcome, passes, float(np.mean(slips)), min(t.lift_m for t in good)
        if step == config.refine_steps or passes < config.refine_min_passes:
            return None
        pose = recentre(pose, [p for p, t in zip(perturbed, trials, strict=True) if t.success])
        outcome = run_trial(sim, pose, config.grasp, stop_when_hopeless=config.stop_hopeless_lifts)
        if not outcome.success:
            return None
    return None


def synthesize_demo(
    scene: str | Path | dict[str, Any],
    seed: int = 0,
    config: DemoConfig | None = None,
    hand: HandModel | None = None,
    progress: Callable[[dict[str, int]], None] | None = None,
    workers: int = 1,
) -> HandPose:
    """Search a demonstration grasp on a simulated scene's object that passes the lift test robustly.

    Args:
        scene: the scene directory (its ``gt.json`` is read), or the parsed ``gt.json``.
        seed: seed of the search.
        config: search settings.
        hand: the hand (default: the default hand); its description's ``synergy.grasp`` gives
            the closed shapes.
        progress: called after every candidate with the running counts (``candidates``,
            ``clear``, ``swept``, ``lifted``, ``in_region``, ``robust``).
        workers: processes that judge candidates (:mod:`sparsedff.sim.candidates`: the demo is
            the same for any number).

    Returns:
        The demo pose (``T_world_palm`` and joints at contact); ``extra["demo"]`` records the
        search (seed, counts, the chosen candidate's outcome figures and contact parts).

    Raises:
        InputError: no robust grasp within ``config.max_candidates`` candidates.
    """
    from sparsedff.sim.candidates import search_candidates

    hand = hand or load_hand()
    config = config or hand_search_config(hand)
    t0 = time.perf_counter()
    gt = load_gt(scene)
    judge = GraspJudge(gt, config, hand, seed)
    sim, prior = judge.sim, judge.prior
    counts = {"candidates": 0, "clear": 0, "swept": 0, "lifted": 0, "in_region": 0, "robust": 0}
    found = search_candidates(judge, functools.partial(GraspJudge, gt, config, hand, seed), seed, counts, progress,
                              workers)
    if not found:
        raise InputError(
            gt.get("request", {}).get("object", "scene"),
            f"no stable grasp found after {counts['candidates']} candidates "
            f"({counts['lifted']} lifted, {counts['in_region']} in the {'/'.join(prior.target_parts)} region, "
            f"none robust to {config.perturbations} perturbations)",
        )
    best = max(found, key=lambda c: c.score)
    return _grasp_demo(best, sim, seed, counts, config, t0)


class SceneJudge:
    """What a demo search's candidate test holds in every process that judges candidates (the
    base of :class:`GraspJudge` and :class:`~sparsedff.sim.touch_demo.TouchJudge`): the scene's
    simulation rebuilt from its parsed ``gt.json`` and settled, the hand's ``synergy`` ranges,
    its fingers, and the perturbation passes a robust candidate needs."""

    aims: tuple[FloatArray, FloatArray]

    def __init__(self, gt: dict[str, Any], grasp: GraspConfig, config: DemoConfig | TouchDemoConfig, hand: HandModel,
                 synergy: str) -> None:
        self.hand, self.config = hand, config
        self.sim = build_grasp_sim(gt, grasp, hand)
        self.sim.reset()
        mujoco.mj_forward(self.sim.model, self.sim.data)
        self.ranges = hand.synergy(synergy)
        self.face_y = palm_face_y(hand)
        self.chains = hand_chains(self.sim)
        self.need = max(0, config.perturbations - config.allowed_failures)

    def palm(self, point: FloatArray, normal: FloatArray, rng: np.random.Generator) -> tuple[FloatArray, FloatArray] | None:
        """:func:`sample_palm` with the search's settings."""
        return sample_palm(point, normal, rng, self.config, self.face_y, self.hand)


class GraspJudge(SceneJudge):
    """The grasp search's candidate test (a :class:`~sparsedff.sim.candidates.Judge`): the open
    hand clear of the object and table at the grasp and pre-grasp, then :func:`_judge_grasp`;
    its aim points on the object's preferred region are drawn with the search's ``seed``."""

    config: DemoConfig

    def __init__(self, gt: dict[str, Any], config: DemoConfig, hand: HandModel, seed: int) -> None:
        super().__init__(gt, config.grasp, config, hand, "grasp")
        self.prior = region_prior(self.sim.request.object if not self.sim.request.is_mesh else "", self.sim.asset.category,
                                  config.regions)
        self.aims = _aim_points(self.sim, self.prior.target_parts, np.random.default_rng(seed))

    def judge(self, palm: tuple[FloatArray, FloatArray], q: FloatArray, rng: np.random.Generator,
              counts: dict[str, int]) -> _Candidate | None:
        if not _open_hand_clear(self.sim, *palm, self.config):
            return None
        counts["clear"] += 1
        return _judge_grasp(self.sim, palm, q, self.chains, self.prior, rng, self.config, self.need, counts)


def _judge_grasp(
    sim: GraspSim,
    palm: tuple[FloatArray, FloatArray],
    q_closed: FloatArray,
    chains: HandChains,
    prior: RegionPrior,
    rng: np.random.Generator,
    config: DemoConfig,
    need: int,
    counts: dict[str, int],
) -> _Candidate | None:
    """One clear palm pose ``(position, R)`` of :func:`synthesize_demo`: the fingers closed toward
    ``q_closed``, the lift test, the region check and the robustness test; the robust candidate,
    else ``None``. ``counts`` is updated in place."""
    hand = sim.hand
    position, R = palm
    q, touched = close_until_contact(sim, position, R, q_closed, config.sweep_s, chains)
    if not _enough_fingers(touched, config.min_fingers, config.require_thumb, chains):
        return None
    counts["swept"] += 1
    pose = HandPose(position=position, quaternion_wxyz=matrix_to_quat_np(R),
                    joints={n: float(v) for n, v in zip(hand.joint_names, q, strict=True)}, hand=hand.name)
    outcome = run_trial(sim, pose, config.grasp, stop_when_hopeless=config.stop_hopeless_lifts)
    if not outcome.success:
        return None
    counts["lifted"] += 1
    if _held(outcome, chains, hand, prior, config) is None:
        return None
    counts["in_region"] += 1
    robust = _robustness(sim, pose, outcome, rng, config, need)
    if robust is None:
        return None
    pose, outcome, passes, slip, lift = robust
    fraction = _held(outcome, chains, hand, prior, config)
    if fraction is None:
        return None
    counts["robust"] += 1
    return _Candidate(pose, outcome, passes, slip, lift, fraction)


def _grasp_demo(
    best: _Candidate, sim: GraspSim, seed: int, counts: dict[str, int], config: DemoConfig, t0: float
) -> HandPose:
    """The chosen candidate of :func:`synthesize_demo` as the demo, its ``extra["demo"]`` the
    search record (``t0``: the search's start, ``time.perf_counter``)."""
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
                    hand=sim.hand.name, extra={"demo": record})
