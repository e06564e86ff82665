"""Demo synthesis and the stored demos of the benchmark's source objects."""

from __future__ import annotations

import numpy as np
import pytest

from sparsedff.errors import InputError
from sparsedff.hand.hands import shadow_hand
from sparsedff.hand.pose import HandPose
from sparsedff.sim.demo_config import DemoConfig, hand_search_config, region_prior
from sparsedff.sim.demo_search import close_until_contact, perturb, synthesize_demo
from sparsedff.sim.demo_store import (
    DEMO_OBJECTS,
    canonical_source_request,
    replace_demo,
    replacement_trials,
    stored_demo,
)
from sparsedff.sim.grasp import run_trial
from sparsedff.sim.handsim import build_grasp_sim, settled_gt
from sparsedff.sim.objects import make_object

#: A small search that finds a box grasp quickly (seeded, so the test is stable).
QUICK = DemoConfig(max_candidates=1500, keep=1, perturbations=2, allowed_failures=0, refine_min_passes=1)


#: The Inspire hand's first bowl1 demo (searched before ``hold_fingers``; its bowl hangs from the
#: index fingertip): T_world_palm and joints.
HOOKED_INSPIRE_BOWL1 = dict(
    position=[0.11024615915324501, 0.09387653726886507, 0.1466605722597877],
    quaternion_wxyz=[0.543935609100006, -0.18139625955589359, -0.6428454541932777, -0.5079165012038642],
    joints={
        "joint_r_thumb_proximal_1": 0.8550011975006795,
        "joint_r_thumb_proximal_2": 0.24536844589810017,
        "joint_r_thumb_middle": 0.29295750616432104,
        "joint_r_thumb_distal": 0.19683704448793835,
        "joint_r_index_proximal": 0.7218946736664263,
        "joint_r_index_distal": 0.9238109180435133,
        "joint_r_middle_proximal": 0.5960812893489068,
        "joint_r_middle_distal": 0.6947467713106433,
        "joint_r_ring_proximal": 0.42202064076886275,
        "joint_r_ring_distal": 0.3745320147991131,
        "joint_r_pinky_proximal": 0.09666885154209771,
        "joint_r_pinky_distal": 0.11469620103674696,
    },
)


@pytest.fixture(scope="module")
def box_gt():
    return settled_gt(canonical_source_request("box1"))


@pytest.mark.parametrize("name", DEMO_OBJECTS)
def test_stored_demo_lifts_its_object_by_the_right_region(name):
    demo = stored_demo(name)
    record = demo.extra["demo"]
    assert record["object"] == name and record["replacement"]["successes"] == record["replacement"]["trials"] == 10
    sim = build_grasp_sim(settled_gt(canonical_source_request(name)))
    outcome = run_trial(sim, demo)
    assert outcome.success, outcome.reason
    prior = region_prior(name, sim.asset.category)
    force = {}
    for c in outcome.contacts_grasped:
        if c.other == "object" and c.hand_link != "palm":
            force[c.part] = force.get(c.part, 0.0) + c.normal_force_n
    on_region = sum(v for k, v in force.items() if k in prior.allowed_parts)
    assert on_region >= prior.min_allowed_fraction * sum(force.values()), force


def test_the_demos_chosen_under_joint_errors_were_searched_and_checked_under_them():
    """Issue 14: the drill's and the small bear's stored demos are the ones the search finds with
    joint errors in its robustness check (each chosen on validation placements, docs/grasping.md);
    the others were searched without. Each file records the check it passed."""
    config = hand_search_config(shadow_hand())
    for name in DEMO_OBJECTS:
        record = stored_demo(name).extra["demo"]
        passed, of = (int(v) for v in record["perturbation_passes"].split("/"))
        assert of == config.perturbations and passed >= of - config.allowed_failures, name
        joint_rad = record["perturbation"]["joint_rad"]
        if name in ("drill", "small_bear"):
            assert joint_rad == config.perturb_joint_rad > 0 and "--perturb-joint-rad" not in record["regenerate"], name
        else:
            assert joint_rad == 0 and record["regenerate"].endswith("--perturb-joint-rad 0"), name


def test_demo_moves_with_its_re_placed_object():
    outcomes = replacement_trials(canonical_source_request("box1"), stored_demo("box1"), trials=2, seed=7)
    assert all(o.success for o in outcomes)


def test_synthesize_demo_finds_a_robust_grasp(box_gt):
    demo = synthesize_demo(box_gt, seed=0, config=QUICK)
    record = demo.extra["demo"]
    assert record["counts"]["robust"] == 1 and record["perturbation_passes"] == "2/2"
    assert set(record["contact_parts"]) & {"large_face", "narrow_side"}
    assert run_trial(build_grasp_sim(box_gt), demo).success
    demo.validate(shadow_hand())


def test_no_grasp_found_is_a_clear_error(box_gt):
    with pytest.raises(InputError, match="no stable grasp found after 3 candidates"):
        synthesize_demo(box_gt, seed=0, config=DemoConfig(max_candidates=3))


def test_closing_stops_at_contact(box_gt):
    """Fingers that touch the box keep their angles; the hand does not push into it."""
    sim = build_grasp_sim(box_gt)
    demo = stored_demo("box1")
    hand = sim.hand
    fist = hand.joint_limits[:, 1].copy()
    fist[hand.joint_index("THJ0")] = -0.5
    q, touched = close_until_contact(sim, demo.position, demo.rotation, fist, 0.8)
    assert len(touched) >= 2
    q_open = hand.default_q()
    assert np.all(q >= np.minimum(q_open, fist) - 0.02) and np.all(q <= np.maximum(q_open, fist) + 0.02)
    flexed = q[hand.joint_index("FFJ2")]
    assert flexed < fist[hand.joint_index("FFJ2")] - 0.2, "the index finger stopped on the box"
    obj, _ = sim.penetration()
    assert obj < 0.005


def test_canonical_source_requests():
    assert canonical_source_request("box1").articulation is None
    assert canonical_source_request("monkey").articulation == 0
    req = canonical_source_request("big_bear")
    assert req.position is None and req.yaw_deg == 0.0 and req.seed == 0
    with pytest.raises(InputError):
        canonical_source_request("teapot")


def test_region_priors_name_real_parts():
    for name in ("box1", "bowl1", "drill", "mug", "monkey", "big_bear"):
        asset = make_object(name)
        prior = region_prior(name, asset.category)
        labels = {p.label for b in asset.bodies for p in b.visuals}
        assert set(prior.target_parts) <= labels and set(prior.target_parts) <= set(prior.allowed_parts)
    assert region_prior("big_bear", "toy").target_parts == ("head", "nose")


def test_replace_and_perturb_are_rigid(rng):
    demo = stored_demo("box1")
    T0 = np.eye(4)
    T1 = np.eye(4)
    T1[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0] * np.array([1, 1, 1])
    T1[:3, :3] *= np.sign(np.linalg.det(T1[:3, :3]))
    T1[:3, 3] = [0.05, -0.02, 0.0]
    moved = replace_demo(demo, T0, T1)
    back = replace_demo(moved, T1, T0)
    np.testing.assert_allclose(back.position, demo.position, atol=1e-12)
    np.testing.assert_allclose(back.rotation, demo.rotation, atol=1e-12)
    assert moved.joints == demo.joints
    p = perturb(demo, rng, 0.005, 5.0)
    assert np.linalg.norm(p.position - demo.position) == pytest.approx(0.005)
    angle = np.degrees(np.arccos((np.trace(demo.rotation.T @ p.rotation) - 1) / 2))
    assert angle == pytest.approx(5.0, abs=1e-6)
    assert isinstance(p, HandPose)


def test_perturb_adds_joint_noise_to_the_free_joints_only_and_recentre_averages_it(rng):
    """The demo search's joint errors (issue 14): Gaussian of σ ``joint_rad`` on every free
    joint, none on the coupled J0s (the execution drives them from J1); re-centring takes the
    mean pose and joints of the passing perturbations."""
    from sparsedff.sim.demo_search import recentre

    hand = shadow_hand()
    demo = stored_demo("drill")
    moved = [perturb(demo, rng, 0.0, 0.0, 0.05, hand) for _ in range(400)]
    free = np.array([[m.joints[n] - demo.joints[n] for n in hand.free_joint_names] for m in moved])
    assert free.std() == pytest.approx(0.05, rel=0.05) and abs(free.mean()) < 0.005
    coupled = {c.joint for c in hand.couplings}
    assert all(m.joints[j] == demo.joints[j] for m in moved for j in coupled)
    assert all(np.allclose(m.position, demo.position) for m in moved)
    assert perturb(demo, rng, 0.005, 5.0).joints == demo.joints, "no joint noise unless asked"
    centre = recentre(demo, moved[:50])
    expected = np.mean([[p.joints[n] for n in hand.free_joint_names] for p in [demo, *moved[:50]]], axis=0)
    np.testing.assert_allclose([centre.joints[n] for n in hand.free_joint_names], expected, atol=1e-12)


def test_a_search_gives_the_same_demo_and_counts_on_any_number_of_workers(box_gt):
    """Candidates draw from their own streams, so the search judged in two worker processes
    is the search judged here, candidate for candidate."""
    config = DemoConfig(max_candidates=400, keep=2, perturbations=2, allowed_failures=0, refine_min_passes=1)
    here = synthesize_demo(box_gt, seed=3, config=config)
    two = synthesize_demo(box_gt, seed=3, config=config, workers=2)
    a, b = here.extra["demo"], two.extra["demo"]
    assert a["counts"] == b["counts"] and a["counts"]["robust"] == 2
    assert np.array_equal(here.position, two.position) and here.joints == two.joints
    with pytest.raises(ValueError, match="workers"):
        synthesize_demo(box_gt, seed=3, config=config, workers=0)


def test_a_robustness_round_stops_once_it_cannot_pass():
    from types import SimpleNamespace

    from sparsedff.sim.demo_search import trials_until_hopeless

    ran: list[int] = []

    def run(verdicts):
        def trial(i):
            ran.append(i)
            return SimpleNamespace(success=verdicts[i])
        return trial

    assert len(trials_until_hopeless(run([1, 0, 0, 1, 1, 1, 1, 1]), list(range(8)), 7)) == 3  # 2 failures of 8: < 7
    assert len(trials_until_hopeless(run([1, 0, 1, 1, 1, 1, 1, 1]), list(range(8)), 7)) == 8  # 7 still reachable
    assert len(trials_until_hopeless(run([0, 0, 0, 0, 0, 1, 1, 1]), list(range(8)), 4)) == 5
    assert len(trials_until_hopeless(run([1] * 8), list(range(8)), 8)) == 8


def test_a_search_may_replace_an_objects_region_prior() -> None:
    from sparsedff.sim.demo_config import REGION_PRIORS, RegionPrior

    top = RegionPrior(target_parts=("top",), allowed_parts=("large_face", "narrow_side"))
    config = DemoConfig(regions={"box": top})
    assert region_prior("box1", "box", config.regions) == top  # by category
    assert region_prior("box1", "box") == REGION_PRIORS["box"]
    assert region_prior("mug", "mug", config.regions) == REGION_PRIORS["mug"]
    assert region_prior("box1", "box", {"box1": REGION_PRIORS["mug"]}) == REGION_PRIORS["mug"]  # by name


def test_the_gripper_holds_boxes_from_above() -> None:
    """The Panda gripper's search aims at a box's top (its description's ``demo_search.regions``),
    and its stored box1 demo holds the box level: the box rises with the jaws (a side grasp at
    the narrow edge pivoted it 30 degrees)."""
    from sparsedff.hand.hands import load_hand

    hand = load_hand("panda-gripper")
    config = hand_search_config(hand)
    asset = make_object("box1")
    prior = region_prior("box1", asset.category, config.regions)
    assert prior.target_parts == ("top",)
    assert region_prior("bowl1", "bowl", config.regions) == region_prior("bowl1", "bowl")
    demo = stored_demo("box1", hand)
    assert demo.rotation[2, 2] < -0.9  # the jaws' approach axis (root +z) points down
    outcome = run_trial(build_grasp_sim(settled_gt(canonical_source_request("box1")), hand=hand), demo)
    assert outcome.success and outcome.lift_m > 0.19, (outcome.reason, outcome.lift_m)


def test_a_search_can_ask_for_a_grasp_held_by_the_thumb_and_another_finger() -> None:
    """``hold_fingers`` and ``hold_thumb``: the Inspire hand's first bowl1 demo hangs the bowl
    from its index fingertip alone (the only finger on the object at the end of the squeeze), so
    it passes the default check and fails an opposed one; the Shadow Hand's bowl1 demo holds the
    bowl with the thumb and four fingers and passes both."""
    from sparsedff.hand.hands import load_hand
    from sparsedff.sim.demo_search import _held, hand_chains, holding_fingers

    opposed = DemoConfig(hold_fingers=2, hold_thumb=True)
    gt = settled_gt(canonical_source_request("bowl1"))
    prior = region_prior("bowl1", "bowl")
    inspire = load_hand("inspire")
    hook = HandPose(**HOOKED_INSPIRE_BOWL1, hand="inspire")
    for hand, pose, fingers, passes_opposed in ((inspire, hook, {"r_index"}, False),
                                                (shadow_hand(), stored_demo("bowl1"), None, True)):
        sim = build_grasp_sim(gt, hand=hand)
        chains = hand_chains(sim)
        outcome = run_trial(sim, pose)
        assert outcome.success
        held = {chains.fingers[i] for i in holding_fingers(outcome.contacts_grasped, chains, hand)}
        if fingers is not None:
            assert held == fingers
        else:
            assert chains.fingers[chains.thumb] in held and len(held) >= 2
        assert _held(outcome, chains, hand, prior, DemoConfig()) is not None
        assert (_held(outcome, chains, hand, prior, opposed) is not None) is passes_opposed
    with pytest.raises(ValueError):
        DemoConfig(hold_fingers=0)
