"""The demo search's two shortcuts (issue 18 item 5) give what the plain code gives: the
closing sweep's vectorised contact test against the per-contact loop it replaced, and the lift
trials stopped once hopeless against trials run to their end."""

from __future__ import annotations

import re

import mujoco
import numpy as np
import pytest

from sparsedff.hand.hands import load_hand
from sparsedff.sim.demo_config import DemoConfig, hand_search_config
from sparsedff.sim.demo_search import GraspJudge, close_until_contact, hand_chains, perturb, synthesize_demo
from sparsedff.sim.demo_store import canonical_source_request, stored_demo
from sparsedff.sim.grasp import _subtree_dofs, lift_is_hopeless, run_trial
from sparsedff.sim.grasp_config import GraspConfig
from sparsedff.sim.handsim import HAND_PREFIX, build_grasp_sim, couple_joints, open_joints, settled_gt


def _close_until_contact_naive(sim, position, R, q_closed, sweep_s, chains):
    """The sweep as first written: every contact of every step read one by one."""
    m, d = sim.model, sim.data
    q_open = open_joints(sim.hand)
    sim.reset()
    sim.place_hand(position, R, q_open)
    frozen = np.zeros(sim.hand.num_joints, dtype=bool)
    target = q_open.copy()
    objects = set(sim.object_geoms.tolist())
    names = {n: i for i, n in enumerate(sim.hand.link_names)}  # each hand geom's link, read from the model
    geom_link = {int(g): names[m.body(m.geom_bodyid[g]).name.removeprefix(HAND_PREFIX)] for g in sim.hand_geoms}
    touched: set[int] = set()
    n = max(1, int(round(sweep_s / m.opt.timestep)))
    for k in range(n):
        target = np.where(frozen, target, q_open + (k + 1) / n * (q_closed - q_open))
        sim.set_targets(target)
        mujoco.mj_step(m, d)
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            for hg, og in ((g1, g2), (g2, g1)):
                link = geom_link.get(hg)
                if link is None or og in geom_link or link == 0:
                    continue
                stop = chains.stop[link]
                newly = stop[~frozen[stop]]
                if newly.size:
                    target[newly] = d.qpos[sim.joint_qpos[newly]]
                    frozen[newly] = True
                if og in objects:
                    touched.add(int(chains.joint_finger[stop[-1]]) if stop.size else -1)
    return np.clip(sim.hand_joints(), sim.hand.joint_limits[:, 0], sim.hand.joint_limits[:, 1]), touched


@pytest.mark.parametrize(("hand_name", "obj"), [("shadow", "bowl1"), ("shadow", "monkey"), ("panda-gripper", "box1")])
def test_the_sweep_matches_the_per_contact_loop(hand_name, obj):
    hand = load_hand(hand_name)
    judge = GraspJudge(settled_gt(canonical_source_request(obj)), hand_search_config(hand), hand, 0)
    rng = np.random.default_rng(3)
    points, normals = judge.aims
    compared = touching = 0
    while compared < 6:
        i = rng.integers(len(points))
        palm = judge.palm(points[i], normals[i], rng)
        if palm is None:
            continue
        q = couple_joints(hand, rng.uniform(judge.ranges[:, 0], judge.ranges[:, 1]))
        fast = close_until_contact(judge.sim, *palm, q, 0.8, judge.chains)
        naive = _close_until_contact_naive(judge.sim, *palm, q, 0.8, hand_chains(judge.sim))
        np.testing.assert_array_equal(fast[0], naive[0])
        assert fast[1] == naive[1]
        compared += 1
        touching += bool(fast[1])
    assert touching >= 2, "the poses should touch the object"


@pytest.mark.parametrize(("hand_name", "obj"), [("shadow", "bowl1"), ("shadow", "monkey"), ("shadow", "drill"), ("inspire", "bowl1"), ("panda-gripper", "bowl1")])
def test_stopping_hopeless_lifts_keeps_every_verdict(hand_name, obj):
    hand = load_hand(hand_name)
    sim = build_grasp_sim(settled_gt(canonical_source_request(obj)), None, hand)
    demo = stored_demo(obj, hand=hand)
    rng = np.random.default_rng(1)
    stopped = 0
    for _ in range(10):
        pose = perturb(demo, rng, 0.015, 12.0, 0.15, hand)
        full, short = run_trial(sim, pose), run_trial(sim, pose, stop_when_hopeless=True)
        assert (short.success, short.reason) == (full.success, full.reason)
        if short.warnings:
            stopped += 1
            assert not short.success and "can no longer be lifted" in short.warnings[-1]
            # cut short in simulated time (wall-clock time is not compared: it varies with the load)
            stopped_at = float(re.search(r" at ([0-9.]+) s:", short.warnings[-1]).group(1))
            assert short.slip_m is None and stopped_at < GraspConfig().duration_s
        else:
            assert short.lift_m == full.lift_m and short.slip_m == full.slip_m
    assert stopped >= 1


def test_hopeless_only_when_the_object_lies_still_below_the_hand():
    sim = build_grasp_sim(settled_gt(canonical_source_request("box1")))
    dofs = (_subtree_dofs(sim, sim.object_root), _subtree_dofs(sim, sim.hand_root))
    config = GraspConfig()
    sim.reset()
    R = np.diag([1.0, -1.0, -1.0])  # the fingers pointing down
    sim.place_hand(np.array([0.0, 0.0, 0.6]), R, open_joints(sim.hand))
    mujoco.mj_forward(sim.model, sim.data)
    rest_z = sim.object_centre()[2]
    assert lift_is_hopeless(sim, rest_z, config, "lift", dofs)
    assert lift_is_hopeless(sim, rest_z, config, "hold", dofs)
    assert not lift_is_hopeless(sim, rest_z - config.success_lift_m, config, "lift", dofs), "it counts as lifted"
    sim.data.qvel[dofs[0][2]] = 0.3  # the object rising
    assert not lift_is_hopeless(sim, rest_z, config, "lift", dofs)
    sim.data.qvel[dofs[0]] = 0.0
    sim.data.qvel[dofs[1][-1]] = 0.3  # a finger moving: in the hold, it might still reach
    assert not lift_is_hopeless(sim, rest_z, config, "hold", dofs)
    assert lift_is_hopeless(sim, rest_z, config, "lift", dofs), "far above: it cannot reach"
    sim.data.qvel[dofs[1]] = 0.0
    top = sim.object_centre()[2] + 0.05
    sim.place_hand(np.array([0.0, 0.0, top]), R, open_joints(sim.hand))
    mujoco.mj_forward(sim.model, sim.data)
    assert not lift_is_hopeless(sim, rest_z, config, "lift", dofs), "the hand reaches below the box's top"


def test_a_search_finds_the_same_demo_with_and_without_the_early_stop():
    gt = settled_gt(canonical_source_request("box1"))
    quick = DemoConfig(max_candidates=1500, keep=1, perturbations=2, allowed_failures=0, refine_min_passes=1)
    short = synthesize_demo(gt, seed=0, config=quick)
    full = synthesize_demo(gt, seed=0, config=quick.model_copy(update={"stop_hopeless_lifts": False}))
    assert short.extra["demo"]["counts"] == full.extra["demo"]["counts"]
    assert short.extra["demo"]["counts"]["swept"] > short.extra["demo"]["counts"]["lifted"], "some lifts failed"
    np.testing.assert_array_equal(short.position, full.position)
    assert short.joints == full.joints
