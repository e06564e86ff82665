"""Touch execution: a hand pose that does not grasp, judged by what it touches (paper §4.2).

The paper's "beyond grasping" poses (head caressing, butt patting) are contact poses: success
is not a lift but a touch of the right body part. The same mounted hand and physics as the lift
test (:mod:`sparsedff.sim.grasp`) run this protocol:

1. settle ``settle_s`` at the pre-touch: the palm backed off ``backoff_m`` along its +y axis,
   the fingers already at the pose's joints (a touch is a hand shape, not a closing);
2. approach the pose with a minimum-jerk profile over ``approach_s``;
3. press: a guarded move on along the palm normal at ``press_speed_mps``, stopped as soon
   as the palm touches anything, at most ``press_m`` (the touch's counterpart of the grasp's
   squeeze: a pose whose palm ends a few millimetres above the surface still lays it on);
   with ``guard_approach`` the approach is guarded the same way, and a palm that touches on
   the way stays there;
4. hold ``dwell_s`` there and judge.

Success (``TouchConfig``): at the end, the palm (if ``require_palm``) and at least
``min_fingers`` fingers (a link below the finger's base, :func:`finger_bases`) touch the named
body part (:class:`~sparsedff.sim.assets.BodyRegion`,
known from the scene's ``gt.json`` and the object library), the hand touches nothing else (no
other part of the toy, the table, a companion or clutter), and no hand contact is deeper than
``max_penetration_m``. As in the lift test, a pose whose hand starts more than
``max_penetration_m`` inside the object fails without being run.

Frames as in :mod:`sparsedff.sim.grasp`: the pose is ``T_world_palm``; contact points are
world positions; a region's ball is in the frame of its ``frame`` body (the root's by default).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import mujoco
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict

from sparsedff._version import __version__
from sparsedff.errors import InputError
from sparsedff.hand.hands import load_hand
from sparsedff.hand.model import HandModel
from sparsedff.hand.pose import HandPose
from sparsedff.sim import builder
from sparsedff.sim.assets import BodyRegion
from sparsedff.sim.grasp_config import GraspConfig
from sparsedff.sim.outcome import ExecutionRecord
from sparsedff.sim.touch_config import TouchConfig
from sparsedff.sim.handsim import GraspSim, HAND_PREFIX, build_grasp_sim, load_gt, min_jerk, pregrasp_position, run_phase
from sparsedff.sim.video import VideoConfig, filmed, outcome_caption, render_phases

FloatArray = npt.NDArray[np.float64]

TOUCH_FORMAT = "sparsedff-touch-outcome/1"


class TouchContact(BaseModel):
    """The hand's contacts of one hand link with one thing, summed (``on_part``: on the named
    body part). ``other`` is ``"object"``, ``"table"`` or ``"clutter<i>"``; ``body`` the body
    of the object or clutter item it touches."""

    model_config = ConfigDict(frozen=True)

    hand_link: str
    other: str
    body: str | None = None
    on_part: bool
    count: int
    max_depth_m: float


class TouchOutcome(ExecutionRecord):
    """What happened to one executed touch (the touch ``OUTCOME.json``)."""

    model_config = ConfigDict(frozen=True)

    format: Literal["sparsedff-touch-outcome/1"] = TOUCH_FORMAT
    success: bool
    reason: str
    """``touched`` on success; else ``penetration`` (at the start), ``missed`` (the part is not
    touched, or not by the palm and enough fingers), ``touched elsewhere`` or ``too deep``."""
    part: str
    """The named body part (:class:`~sparsedff.sim.assets.BodyRegion` name)."""
    initial_penetration_m: float
    """Deepest penetration of the hand into the object at the pose, before the run."""
    max_depth_m: float | None
    """Deepest hand contact at the end (``None`` when the trial did not run)."""
    palm_on_part: bool
    fingers_on_part: list[str]
    """The fingers (their base links) touching the part at the end."""
    elsewhere: list[str]
    """What else the hand touches at the end (``object/<body>``, ``table``, ``clutter<i>``)."""
    contacts: list[TouchContact]


def finger_bases(hand: HandModel) -> dict[str, str]:
    """Each link of a finger → the finger's base link (the description's finger bases,
    :meth:`~sparsedff.hand.model.HandModel.finger_links`).

    A finger touches when a link below its base does: the bases (the Shadow Hand's knuckles)
    sit in the palm."""
    base_of = {int(link): base for base, links in hand.finger_links().items() for link in links}
    return {hand.link_names[link]: hand.link_names[base] for link, base in sorted(base_of.items())}


def region_of(sim: GraspSim, part: str) -> BodyRegion:
    """The object's body part ``part`` (an :class:`InputError` naming the known ones if absent)."""
    try:
        return sim.asset.region(part)
    except KeyError as exc:
        raise InputError(sim.asset.name, str(exc.args[0])) from None


def on_region(sim: GraspSim, region: BodyRegion, body: str | None, point: FloatArray) -> bool:
    """Whether a world point on object body ``body`` belongs to ``region`` (current state)."""
    if body is None or (region.bodies is not None and body not in region.bodies):
        return False
    if region.radius is None:
        return True
    frame = region.frame or sim.asset.bodies[0].name
    b = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, f"object/{frame}")
    local = sim.data.xmat[b].reshape(3, 3).T @ (np.asarray(point) - sim.data.xpos[b])
    return bool(np.linalg.norm(local - np.asarray(region.centre)) <= region.radius)


def touch_contacts(sim: GraspSim, region: BodyRegion) -> list[TouchContact]:
    """The hand's current contacts, grouped by hand link and what they touch, each marked on
    or off the region."""
    groups: dict[tuple[str, str, str | None, bool], list[float]] = {}
    for _, c, hg, og in sim.hand_contacts():
        other, body = sim.geom_kind(og)
        on = other == "object" and on_region(sim, region, body, np.asarray(c.pos))
        link = sim.model.body(sim.model.geom_bodyid[hg]).name.removeprefix(HAND_PREFIX)
        entry = groups.setdefault((link, other, body, on), [0, 0.0])
        entry[0] += 1
        entry[1] = max(entry[1], max(0.0, -float(c.dist)))
    return [
        TouchContact(hand_link=k[0], other=k[1], body=k[2], on_part=k[3], count=int(v[0]), max_depth_m=v[1])
        for k, v in sorted(groups.items(), key=lambda kv: tuple(str(x) for x in kv[0]))
    ]


def judge(hand: HandModel, contacts: list[TouchContact], config: TouchConfig) -> tuple[bool, str, bool, list[str], list[str], float]:
    """(success, reason, palm on part, fingers on part, elsewhere, deepest contact) of a touch."""
    bases = finger_bases(hand)
    palm = any(c.on_part and c.hand_link in hand.palm_links for c in contacts)
    fingers = sorted({bases[c.hand_link] for c in contacts
                      if c.on_part and c.hand_link in bases and bases[c.hand_link] != c.hand_link})
    elsewhere = sorted({c.other if c.other != "object" else f"object/{c.body}" for c in contacts if not c.on_part})
    depth = max((c.max_depth_m for c in contacts), default=0.0)
    if elsewhere:
        return False, "touched elsewhere", palm, fingers, elsewhere, depth
    if (config.require_palm and not palm) or len(fingers) < config.min_fingers:
        return False, "missed", palm, fingers, elsewhere, depth
    if depth > config.max_penetration_m:
        return False, "too deep", palm, fingers, elsewhere, depth
    return True, "touched", palm, fingers, elsewhere, depth


#: The touch protocol's phases, in order; :func:`run_touch` reports the end of each to ``on_phase``.
TOUCH_PHASES = ("settle", "approach", "press", "dwell")


def run_touch(sim: GraspSim, pose: HandPose, part: str, config: TouchConfig | None = None,
              notes: list[str] | None = None, on_phase: Callable[[str], None] | None = None,
              on_step: Callable[[str], None] | None = None) -> TouchOutcome:
    """Execute one validated pose as a touch of body part ``part`` (the state is reset first).

    Like :func:`~sparsedff.sim.grasp.run_trial`, each trial starts from the settled scene;
    ``on_phase(name)`` is called at the end of each of :data:`TOUCH_PHASES` (after
    ``mj_forward``, so ``sim.data`` can be rendered), ``on_step(name)`` after every physics step.
    """
    config = config or TouchConfig()
    t0 = time.perf_counter()
    region = region_of(sim, part)
    hand = sim.hand
    R = pose.rotation
    q = np.asarray([pose.joints[n] for n in hand.joint_names], dtype=np.float64)
    sim.reset()
    sim.place_hand(pose.position, R, q)
    penetration, _ = sim.penetration()
    common = dict(
        part=part, initial_penetration_m=penetration, object=sim.asset.name,
        config={"touch": config.model_dump(mode="json")},
        software={"sparsedff": __version__, "mujoco": mujoco.__version__}, warnings=list(notes or []),
    )
    if penetration > config.max_penetration_m:
        return TouchOutcome(success=False, reason="penetration", max_depth_m=None, palm_on_part=False,
                            fingers_on_part=[], elsewhere=[], contacts=[],
                            timing_s={"build": sim.build_s, "simulate": time.perf_counter() - t0}, **common)
    sim.reset()
    p_pose = pose.position.copy()
    p_pre = pregrasp_position(pose, config.backoff_m, sim.hand)
    back = sim.hand.back_world(R)
    sim.place_hand(p_pre, R, q)
    palm_touches = False

    def guarded(target: FloatArray) -> None:
        nonlocal palm_touches
        palm_touches = palm_touches or any(int(sim.model.geom_bodyid[hg]) == sim.hand_root
                                           for _, _, hg, _ in sim.hand_contacts())
        if not palm_touches:  # once the palm touches, the mocap body stays where it is
            sim.set_palm_target(target)

    def approach(tau: float) -> None:
        target = p_pre + (p_pose - p_pre) * min_jerk(tau)
        if config.guard_approach:
            guarded(target)
        else:
            sim.set_palm_target(target)

    steps = [(config.settle_s, lambda tau: None),
             (config.approach_s, approach),
             (config.press_m / config.press_speed_mps, lambda tau: guarded(p_pose - tau * config.press_m * back)),
             (config.dwell_s, lambda tau: None)]
    for phase, (seconds, update) in zip(TOUCH_PHASES, steps, strict=True):
        run_phase(sim, phase, seconds, update, on_phase, on_step)
    contacts = touch_contacts(sim, region)
    success, reason, palm, fingers, elsewhere, depth = judge(hand, contacts, config)
    return TouchOutcome(success=success, reason=reason, max_depth_m=depth, palm_on_part=palm,
                        fingers_on_part=fingers, elsewhere=elsewhere, contacts=contacts,
                        timing_s={"build": sim.build_s, "simulate": time.perf_counter() - t0}, **common)


def render_touch(sim: GraspSim, pose: HandPose, part: str, phases: Sequence[str] = ("approach", "dwell"),
                 size: tuple[int, int] = (320, 240), config: TouchConfig | None = None,
                 ) -> tuple[TouchOutcome, npt.NDArray[np.uint8]]:
    """Run a touch trial and picture it (:func:`~sparsedff.sim.video.render_phases`)."""
    return render_phases(sim, lambda snap: run_touch(sim, pose, part, config, on_phase=snap), phases, size=size)


def execute_touch(
    scene: str | Path | dict[str, Any],
    pose: HandPose,
    part: str,
    config: TouchConfig | None = None,
    hand: HandModel | None = None,
    out: str | Path | None = None,
    source: str | Path | None = None,
    video: str | Path | None = None,
    video_config: VideoConfig | None = None,
) -> TouchOutcome:
    """Execute a hand pose as a touch of body part ``part`` in a simulated scene and judge it.

    Args:
        scene: the scene directory (or its ``gt.json``, or the parsed content).
        pose: the hand pose (DESIGN §3.3); joints outside their limits are clamped.
        part: the body part (``head``, ``rear``: :attr:`~sparsedff.sim.assets.ObjectAsset.regions`).
        config: the protocol (default: the benchmark's).
        hand: the hand model (default: the Shadow Hand).
        out: where to write the outcome JSON (atomically), if given.
        source: the pose's file, named in errors and recorded in ``inputs``.
        video: an ``.mp4`` or ``.gif`` to film the trial into (the outcome is the same without).
        video_config: its cameras, size and frame rate.
    """
    config = config or TouchConfig()
    hand = hand or load_hand()
    pose, notes = pose.validate(hand, source or "pose", clamp=True)
    sim = build_grasp_sim(load_gt(scene), GraspConfig(), hand, builder.PhysicsConfig())
    outcome = filmed(sim, video, video_config, lambda on_step: run_touch(sim, pose, part, config, notes, on_step=on_step),
                     lambda o: outcome_caption(o.success, o.reason, f"the {part}"))
    return outcome.with_inputs(scene, source, out)
