"""Grasp execution: a hand pose runs the paper's lift test in the scene's simulation.

There is no robot, so a MuJoCo tabletop stands in for one (DESIGN §6). A scene's ``gt.json``
recreates its settled simulation, the Shadow Hand (the MJCF the optimiser uses) is mounted in
it, and one fixed protocol executes the pose:

1. settle ``settle_s`` at the pre-grasp: the palm backed off ``backoff_m`` along its +y axis
   (away from the palm face, whose normal is −y), fingers open (the flat hand);
2. approach the grasp pose with a minimum-jerk profile over ``approach_s``;
3. close the fingers to the pose's joints (minimum jerk over ``close_s``);
4. squeeze: every joint the closing moved goes on by ``squeeze_rad`` in the same direction
   (``squeeze_s``);
5. lift the palm by ``lift_height_m`` over ``lift_s`` (minimum jerk) and hold ``hold_s``.

Success is the paper's criterion: at the end the object's centre of mass is at least
``success_lift_m`` above where it rested and no collision geom of the object is within
``table_contact_m`` of the table. A pose whose hand starts more than ``max_penetration_m``
inside the object fails without being run.

Frames: ``T_world_palm`` is the pose file's ``wrist`` (DESIGN §3.3): the world pose of the
hand's root body (``palm``: +z along the fingers, −y the palm normal, +x the thumb side).
Positions are metres in the world frame (z up, table top z = 0).

The mounted hand and its simulation are :mod:`sparsedff.sim.handsim`; the protocol's settings
:class:`~sparsedff.sim.grasp_config.GraspConfig`.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import mujoco
import numpy as np
import numpy.typing as npt
from pydantic import ConfigDict

from sparsedff._version import __version__
from sparsedff.hand.hands import load_hand
from sparsedff.hand.model import HandModel
from sparsedff.hand.pose import HandPose
from sparsedff.sim import builder
from sparsedff.sim.grasp_config import GraspConfig
from sparsedff.sim.outcome import ExecutionRecord
from sparsedff.sim.handsim import (
    Contact,
    GraspSim,
    build_grasp_sim,
    couple_joints,
    load_gt,
    min_jerk,
    open_joints,
    pregrasp_position,
    run_phase,
)
from sparsedff.sim.video import VideoConfig, filmed, outcome_caption, render_phases

FloatArray = npt.NDArray[np.float64]


OUTCOME_FORMAT = "sparsedff-grasp-outcome/1"


class GraspOutcome(ExecutionRecord):
    """What happened to one executed grasp (the ``OUTCOME.json`` content).

    Heights and distances are metres, world frame. ``lift_m`` is the rise of the object's
    centre of mass (whole subtree for articulated toys) from its resting height to the end of
    the hold. ``slip_m`` is how far that centre moved in the palm frame during the hold.
    ``contacts`` are at the end of the hold, ``contacts_grasped`` at the end of the squeeze.
    ``joint_error_rad`` is the largest gap between the pose's joints and the hand's joints at
    the end of the closing (large where a finger was stopped by the object).
    """

    model_config = ConfigDict(frozen=True)

    format: Literal["sparsedff-grasp-outcome/1"] = OUTCOME_FORMAT
    success: bool
    reason: str
    """``lifted`` on success; else ``penetration``, ``not lifted`` or ``touching table``."""
    lift_m: float
    """Rise of the object's centre of mass from rest to the end of the hold."""
    hand_lift_m: float
    """Rise of the palm over the same time (the commanded ``lift_height_m``, less weld lag)."""
    initial_penetration_m: float
    """Deepest penetration of the hand into the object at the grasp pose (0 if none)."""
    table_penetration_m: float
    """Deepest penetration of the hand into the table at the grasp pose (recorded only)."""
    slip_m: float | None
    """Displacement of the object's centre of mass in the palm frame during the hold
    (``None`` when the trial did not run)."""
    table_distance_m: float | None
    """Object–table distance at the end, exact up to 1 cm (0.01 beyond)."""
    joint_error_rad: float | None
    """Largest |pose joint − hand joint| at the end of the closing."""
    contacts: list[Contact]
    """The hand's contacts at the end of the hold."""
    contacts_grasped: list[Contact]
    """The hand's contacts at the end of the squeeze, before the lift."""


#: :class:`GraspConfig` fields that :func:`mount_hand` compiles into the model.
_BUILD_FIELDS = ("finger_kp", "weld_solref")


def squeezed_joints(hand: HandModel, q_pose: FloatArray, config: GraspConfig) -> FloatArray:
    """(J,) the squeeze targets: each joint moved on past the pose in its closing direction.

    The closing direction of a joint is the sign of ``q_pose − q_open`` (or the hand
    description's ``close_direction``, :meth:`HandModel.closing_sign`); joints that move less
    than ``squeeze_min_motion_rad`` keep the pose's value (both sizes in joint units, and the
    hand description's ``actuation`` may set its own). Coupled joints (J0 = 1.14·J1) are
    recomputed from the joints they follow so that the servos never fight the tendon. The
    result is clipped into the joint limits.
    """
    own = hand.actuation
    squeeze = config.squeeze_rad if own.squeeze is None else own.squeeze
    motion = config.squeeze_min_motion_rad if own.squeeze_min_motion is None else own.squeeze_min_motion
    delta = q_pose - open_joints(hand)
    step = hand.closing_sign(delta, motion) * squeeze
    return couple_joints(hand, q_pose + step)


#: The protocol's phases, in order; :func:`run_trial` reports the end of each to ``on_phase``.
PHASES = ("settle", "approach", "close", "squeeze", "lift", "hold")


def run_trial(
    sim: GraspSim,
    pose: HandPose,
    config: GraspConfig | None = None,
    notes: list[str] | None = None,
    on_phase: Callable[[str], None] | None = None,
    on_step: Callable[[str], None] | None = None,
    stop_when_hopeless: bool = False,
) -> GraspOutcome:
    """Execute one validated pose on a built simulation (the state is reset first).

    The same ``sim`` can run many trials; each starts from the settled scene, so a trial's
    outcome does not depend on the ones before it. ``config`` defaults to the one ``sim`` was
    built for; its build-time fields must match it. ``notes`` become the outcome's
    ``warnings``; ``on_phase(name)`` is called at the end of each of :data:`PHASES` (after
    ``mj_forward``, so ``sim.data`` can be rendered), ``on_step(name)`` after every physics
    step of each (:meth:`VideoRecorder.step <sparsedff.sim.video.VideoRecorder.step>`; it must
    not change the state). ``stop_when_hopeless`` ends the lift or the hold as soon as the
    object can no longer be lifted (:func:`lift_is_hopeless`): the verdict is the same, a
    failure, but the outcome's figures are those of that moment (``warnings`` says when); the
    demo search uses it, the benchmark and ``sim grasp`` do not.
    """
    config = config or sim.config
    for key in _BUILD_FIELDS:
        if getattr(config, key) != getattr(sim.config, key):
            raise ValueError(f"{key} is compiled into the model: build a GraspSim with this config")
    t0 = time.perf_counter()
    hand = sim.hand
    R = pose.rotation
    q_pose = np.asarray([pose.joints[n] for n in hand.joint_names], dtype=np.float64)
    sim.reset()
    sim.place_hand(pose.position, R, q_pose)
    penetration, table_penetration = sim.penetration()
    common = dict(
        initial_penetration_m=penetration,
        table_penetration_m=table_penetration,
        object=sim.asset.name,
        config=_config_record(config, sim.physics),
        software={"sparsedff": __version__, "mujoco": mujoco.__version__},
        warnings=list(notes or []),
    )
    if penetration > config.max_penetration_m:
        return GraspOutcome(
            success=False, reason="penetration", lift_m=0.0, hand_lift_m=0.0, slip_m=None,
            table_distance_m=None, joint_error_rad=None, contacts=[], contacts_grasped=[],
            timing_s={"build": sim.build_s, "simulate": time.perf_counter() - t0}, **common,
        )
    return _lift_test(sim, pose, q_pose, config, (on_phase, on_step), common, t0, stop_when_hopeless)


def judge_lift(lift_m: float, table_distance_m: float, config: GraspConfig) -> tuple[bool, str]:
    """The paper's success criterion at the end of a lift trial: (success, reason).

    Args:
        lift_m: rise of the object's centre of mass above where it rested, metres.
        table_distance_m: distance of the object's collision geoms to the table, metres.
        config: ``success_lift_m`` and ``table_contact_m``.

    Returns:
        ``(True, "lifted")``, or ``(False, "not lifted")`` when the rise is below
        ``success_lift_m``, or ``(False, "touching table")`` when it rose but still touches.
    """
    lifted = lift_m >= config.success_lift_m
    off_table = table_distance_m > config.table_contact_m
    return lifted and off_table, "lifted" if lifted and off_table else ("not lifted" if not lifted else "touching table")


class _Hopeless(Exception):
    """Raised between two steps of a lift trial that can no longer succeed."""


#: Steps between two :func:`lift_is_hopeless` tests of a trial run with ``stop_when_hopeless``.
HOPELESS_EVERY = 10


def lift_is_hopeless(sim: GraspSim, rest_z: float, config: GraspConfig, phase: str,
                     dofs: tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]], margin_m: float = 0.02,
                     still: float = 0.05) -> bool:
    """Whether a lift trial under way can no longer succeed, whatever the rest of it does.

    The object's centre of mass is less than ``success_lift_m`` above ``rest_z`` and every
    object dof moves slower than ``still`` (m/s or rad/s), and either
    - in the ``"hold"`` (the palm held still): every hand dof is that slow too: nothing moves
      and nothing will; or
    - in the ``"lift"`` (the palm only rises): the whole object lies ``margin_m`` below the whole
      hand (the world-z extents of their collision geoms' bounding boxes), so that the rising
      hand cannot touch it again.

    ``dofs`` = (the object's dofs, the hand's dofs), :func:`_subtree_dofs`.
    """
    d = sim.data
    object_dofs, hand_dofs = dofs
    if sim.object_centre()[2] - rest_z >= config.success_lift_m or _fastest(d.qvel, object_dofs) >= still:
        return False
    if phase == "hold":
        return _fastest(d.qvel, hand_dofs) < still
    hand_bottom = np.min(_z_extent(sim, sim.hand_geoms)[0])
    object_top = np.max(_z_extent(sim, sim.object_geoms)[1])
    return bool(hand_bottom - object_top > margin_m)


def _fastest(qvel: FloatArray, dofs: npt.NDArray[np.int64]) -> float:
    return float(np.max(np.abs(qvel[dofs]))) if dofs.size else 0.0


def _z_extent(sim: GraspSim, geoms: npt.NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
    """(lowest, highest) world z of each geom's bounding box (``geom_aabb``: centre and
    half-sizes in the geom's frame), each (G,)."""
    box = sim.model.geom_aabb[geoms]
    up = sim.data.geom_xmat[geoms, 6:9]  # the world z row of each geom's rotation
    centre = sim.data.geom_xpos[geoms, 2] + np.einsum("gi,gi->g", up, box[:, :3])
    half = np.einsum("gi,gi->g", np.abs(up), box[:, 3:])
    return centre - half, centre + half


def _subtree_dofs(sim: GraspSim, body: int) -> npt.NDArray[np.int64]:
    """(K,) the dofs of the bodies under the same child of the world as ``body``."""
    m = sim.model
    bodies = np.flatnonzero(m.body_rootid == m.body_rootid[body])
    return np.flatnonzero(np.isin(m.dof_bodyid, bodies))


def _lift_test(sim: GraspSim, pose: HandPose, q_pose: FloatArray, config: GraspConfig,
               watch: tuple[Callable[[str], None] | None, Callable[[str], None] | None],
               common: dict[str, Any], t0: float, stop_when_hopeless: bool = False) -> GraspOutcome:
    """Steps 1–5 of the protocol (module docstring) on a pose that passed the penetration
    check; ``watch`` = ``(on_phase, on_step)`` of :func:`run_trial`."""
    hand = sim.hand
    R = pose.rotation
    q_open = open_joints(hand)

    sim.reset()
    p_grasp = pose.position.copy()
    p_pre = pregrasp_position(pose, config.backoff_m, sim.hand)
    sim.place_hand(p_pre, R, q_open)
    rest = sim.object_centre()
    q_squeeze = squeezed_joints(hand, q_pose, config)
    q_target_pose = couple_joints(hand, q_pose)
    lift = np.array([0.0, 0.0, config.lift_height_m])
    on_step = watch[1]
    if stop_when_hopeless:
        dofs, steps = (_subtree_dofs(sim, sim.object_root), _subtree_dofs(sim, sim.hand_root)), itertools.count(1)

        def on_step(phase: str) -> None:
            if watch[1] is not None:
                watch[1](phase)
            if phase in ("lift", "hold") and next(steps) % HOPELESS_EVERY == 0 and lift_is_hopeless(
                    sim, rest[2], config, phase, dofs):
                raise _Hopeless(phase)

    def run(phase: str, seconds: float, update: Callable[[float], None]) -> None:
        run_phase(sim, phase, seconds, update, watch[0], on_step)

    run("settle", config.settle_s, lambda tau: None)
    run("approach", config.approach_s, lambda tau: sim.set_palm_target(p_pre + (p_grasp - p_pre) * min_jerk(tau)))
    run("close", config.close_s, lambda tau: sim.set_targets(q_open + (q_target_pose - q_open) * min_jerk(tau)))
    joint_error = float(np.max(np.abs(sim.hand_joints() - q_target_pose)))
    run("squeeze", config.squeeze_s,
        lambda tau: sim.set_targets(q_target_pose + (q_squeeze - q_target_pose) * min_jerk(tau)))
    grasped = sim.contacts()
    held: FloatArray | None = None  # the object in the palm's frame at the end of the lift
    try:
        run("lift", config.lift_s, lambda tau: sim.set_palm_target(p_grasp + lift * min_jerk(tau)))
        palm_p, palm_R = sim.palm_pose()
        held = palm_R.T @ (sim.object_centre() - palm_p)
        run("hold", config.hold_s, lambda tau: None)
    except _Hopeless as stop:
        held = None  # no slip over a hold that did not run to its end
        mujoco.mj_forward(sim.model, sim.data)
        common = {**common, "warnings": [*common["warnings"], f"stopped in the {stop.args[0]} at "
                                         f"{sim.data.time:.3f} s: the object can no longer be lifted"]}
    palm_p, palm_R = sim.palm_pose()
    slip = None if held is None else float(np.linalg.norm(palm_R.T @ (sim.object_centre() - palm_p) - held))
    lift_m = float(sim.object_centre()[2] - rest[2])
    table_distance = sim.table_distance()
    success, reason = judge_lift(lift_m, table_distance, config)
    return GraspOutcome(
        success=success,
        reason=reason,
        lift_m=lift_m,
        hand_lift_m=float(palm_p[2] - p_grasp[2]),
        slip_m=slip,
        table_distance_m=table_distance,
        joint_error_rad=joint_error,
        contacts=sim.contacts(),
        contacts_grasped=grasped,
        timing_s={"build": sim.build_s, "simulate": time.perf_counter() - t0},
        **common,
    )


def render_trial(
    sim: GraspSim,
    pose: HandPose,
    phases: Sequence[str] = ("squeeze", "hold"),
    azimuths_deg: Sequence[float] = (0.0, 90.0),
    size: tuple[int, int] = (320, 240),
    config: GraspConfig | None = None,
    distance_m: float = 0.45,
    elevation_deg: float = -30.0,
) -> tuple[GraspOutcome, npt.NDArray[np.uint8]]:
    """Run a lift trial and picture it (:func:`~sparsedff.sim.video.render_phases`): one row per phase end in
    ``phases`` (:data:`PHASES`), one column per view."""
    return render_phases(sim, lambda snap: run_trial(sim, pose, config, on_phase=snap), phases, azimuths_deg, size,
                         distance_m, elevation_deg)


def _config_record(config: GraspConfig, physics: builder.PhysicsConfig) -> dict[str, Any]:
    return {
        "grasp": config.model_dump(mode="json"),
        "physics": {
            "timestep": physics.timestep,
            "cone": "elliptic",
            "impratio": physics.impratio,
            "friction": list(physics.friction),
            "solref": list(physics.solref),
            "condim": physics.condim,
        },
    }


def execute_grasp(
    scene: str | Path | dict[str, Any],
    pose: HandPose,
    config: GraspConfig | None = None,
    hand: HandModel | None = None,
    out: str | Path | None = None,
    source: str | Path | None = None,
    video: str | Path | None = None,
    video_config: VideoConfig | None = None,
) -> GraspOutcome:
    """Execute a hand pose in a simulated scene and judge it (the paper's lift test).

    Args:
        scene: the scene directory (or its ``gt.json``, or the parsed content).
        pose: the hand pose (DESIGN §3.3); joints outside their limits are clamped (and
            reported in ``warnings``).
        config: the protocol; the default is the one every benchmark uses.
        hand: the hand model (default: the Shadow Hand).
        out: where to write ``OUTCOME.json`` (atomically), if given.
        source: the pose's file, named in errors and recorded in ``inputs``.
        video: an ``.mp4`` or ``.gif`` to film the trial into
            (:class:`~sparsedff.sim.video.VideoRecorder`; the outcome is the same without).
        video_config: its cameras, size and frame rate.
    """
    config = config or GraspConfig()
    hand = hand or load_hand()
    pose, notes = pose.validate(hand, source or "pose", clamp=True)
    gt = load_gt(scene)
    sim = build_grasp_sim(gt, config, hand)
    outcome = filmed(sim, video, video_config, lambda on_step: run_trial(sim, pose, config, notes, on_step=on_step),
                     lambda o: outcome_caption(o.success, o.reason, f"lift {100 * o.lift_m:.1f} cm"))
    return outcome.with_inputs(scene, source, out)
