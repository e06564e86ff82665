"""Touch execution (paper §4.2): named body parts, the touch protocol and its criterion, touch demos."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from sparsedff.errors import InputError
from sparsedff.hand.hands import shadow_hand
from sparsedff.hand.pose import HandPose
from sparsedff.sim import builder
from sparsedff.sim.assets import BodyRegion, ObjectAsset
from sparsedff.sim.demo_search import palm_face_y
from sparsedff.sim.demo_store import TOUCH_DEMOS, canonical_source_request, demo_path, stored_demo
from sparsedff.sim.handsim import build_grasp_sim, settled_gt
from sparsedff.sim.objects import make_object
from sparsedff.sim.touch import (
    TOUCH_FORMAT,
    TouchConfig,
    TouchContact,
    execute_touch,
    finger_bases,
    judge,
    on_region,
    render_touch,
    run_touch,
)
from sparsedff.transforms import matrix_to_quat_np


@pytest.fixture(scope="module")
def monkey():
    """The canonical monkey source scene (settled, not rendered) and its simulation."""
    gt = settled_gt(canonical_source_request("monkey"))
    return gt, build_grasp_sim(gt)


def _comparable(outcome) -> dict:
    data = outcome.model_dump(mode="json")
    data.pop("timing_s")
    return data


def _body_frame(sim, name: str) -> tuple[np.ndarray, np.ndarray]:
    b = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, f"object/{name}")
    return sim.data.xmat[b].reshape(3, 3).copy(), sim.data.xpos[b].copy()


def test_regions_are_validated_and_scale_with_the_object():
    with pytest.raises(ValueError, match="bodies, a ball radius"):
        BodyRegion("rear")
    with pytest.raises(ValueError, match="positive"):
        BodyRegion("rear", radius=0.0)
    toy = make_object("monkey")
    with pytest.raises(ValueError, match="unknown bodies"):
        ObjectAsset("bad", "toy", toy.bodies, regions=(BodyRegion("paw", bodies=("paw",)),))
    with pytest.raises(KeyError, match="known: head, rear"):
        toy.region("tail")
    big = builder.scale_asset(toy, 2.0)
    assert big.region("rear").radius == pytest.approx(2 * toy.region("rear").radius)
    np.testing.assert_allclose(big.region("rear").centre, 2 * np.asarray(toy.region("rear").centre))
    for name in ("monkey", "monkey_scene", "monkey_hug", "small_bear", "big_bear"):
        assert {r.name for r in make_object(name).regions} == {"head", "rear"}, name


def test_on_region_follows_the_settled_toy(monkey, rng):
    _, sim = monkey
    sim.reset()
    mujoco.mj_forward(sim.model, sim.data)
    head, rear = sim.asset.region("head"), sim.asset.region("rear")
    R, p = _body_frame(sim, "head")
    anywhere = p + R @ rng.normal(size=3)
    assert on_region(sim, head, "head", anywhere) and not on_region(sim, head, "torso", anywhere)
    assert not on_region(sim, head, None, anywhere)
    R, p = _body_frame(sim, "torso")
    centre = p + R @ np.asarray(rear.centre)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    for body in ("torso", "tail1", "left_leg"):
        assert on_region(sim, rear, body, centre + 0.9 * rear.radius * direction)
        assert not on_region(sim, rear, body, centre + 1.1 * rear.radius * direction)


def test_the_criterion_needs_the_palm_a_finger_and_nothing_else():
    hand = shadow_hand()
    finger = next(link for link, base in finger_bases(hand).items() if base != link)
    palm = TouchContact(hand_link=hand.root_body, other="object", body="head", on_part=True, count=1, max_depth_m=0.002)
    tip = TouchContact(hand_link=finger, other="object", body="head", on_part=True, count=1, max_depth_m=0.001)
    table = TouchContact(hand_link=finger, other="table", on_part=False, count=1, max_depth_m=0.0)
    deep = palm.model_copy(update={"max_depth_m": 0.02})
    base = tip.model_copy(update={"hand_link": finger_bases(hand)[finger]})
    config = TouchConfig()
    assert judge(hand, [palm, base], config)[1] == "missed", "a finger's base is part of the palm"
    assert judge(hand, [palm, tip], config)[:2] == (True, "touched")
    assert judge(hand, [palm, tip, table], config)[1] == "touched elsewhere"
    assert judge(hand, [palm], config)[1] == "missed"
    assert judge(hand, [tip], config)[1] == "missed"
    assert judge(hand, [tip], config.model_copy(update={"require_palm": False}))[0]
    assert judge(hand, [deep, tip], config)[1] == "too deep"
    assert judge(hand, [], config)[1] == "missed"


@pytest.mark.parametrize(("obj", "part"), TOUCH_DEMOS)
def test_stored_touch_demos_touch_their_part_alone(monkey, obj, part):
    _, sim = monkey
    demo = stored_demo(obj, part=part)
    record = demo.extra["demo"]
    assert record["action"] == "touch" and record["part"] == part and record["replacement"]["successes"] == 10
    outcome = run_touch(sim, demo, part)
    assert outcome.success, outcome.reason
    assert outcome.palm_on_part and outcome.fingers_on_part and not outcome.elsewhere
    assert outcome.max_depth_m <= TouchConfig().max_penetration_m
    assert demo_path(obj, part).name == f"{obj}.touch-{part}.json"


def test_a_touch_of_one_part_is_not_a_touch_of_another(monkey):
    _, sim = monkey
    outcome = run_touch(sim, stored_demo("monkey", part="head"), "rear")
    assert not outcome.success and outcome.reason in ("missed", "touched elsewhere")


def test_far_hand_misses_and_a_sunk_hand_fails_without_running(monkey):
    _, sim = monkey
    demo = stored_demo("monkey", part="head")
    far = HandPose(position=demo.position + [0.0, 0.0, 0.3], quaternion_wxyz=demo.quaternion_wxyz, joints=demo.joints)
    outcome = run_touch(sim, far, "head")
    assert outcome.reason == "missed" and outcome.contacts == [] and not outcome.palm_on_part
    sunk = HandPose(position=demo.position - 0.03 * demo.rotation[:, 1], quaternion_wxyz=demo.quaternion_wxyz,
                    joints=demo.joints)
    outcome = run_touch(sim, sunk, "head")
    assert outcome.reason == "penetration" and outcome.initial_penetration_m > 0.01 and outcome.max_depth_m is None


def test_a_palm_on_the_table_touches_elsewhere(monkey):
    _, sim = monkey
    hand = shadow_hand()
    R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]).T  # palm normal (−y) down
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    face = palm_face_y(hand)
    pose = HandPose(position=np.array([0.0, 0.25, -0.002 - face]), quaternion_wxyz=matrix_to_quat_np(R),
                    joints=dict(zip(hand.joint_names, hand.default_q().tolist(), strict=True)))
    outcome = run_touch(sim, pose, "head")
    assert outcome.reason == "touched elsewhere" and outcome.elsewhere == ["table"]


def test_touch_is_deterministic_and_written_atomically(tmp_path, monkey):
    gt, sim = monkey
    demo = stored_demo("monkey", part="rear")
    a, b = run_touch(sim, demo, "rear"), run_touch(sim, demo, "rear")
    assert _comparable(a) == _comparable(b)
    out = tmp_path / "touch.json"
    outcome = execute_touch(gt, demo, "rear", out=out)
    data = json.loads(out.read_text())
    assert data["format"] == TOUCH_FORMAT and data["success"] == outcome.success == a.success
    assert [p.name for p in tmp_path.iterdir()] == ["touch.json"]


def test_an_unknown_part_is_an_input_error(monkey):
    _, sim = monkey
    with pytest.raises(InputError, match="no body part 'tail'"):
        run_touch(sim, stored_demo("monkey", part="head"), "tail")


def test_render_touch_pictures_the_phases(monkey):
    _, sim = monkey
    outcome, image = render_touch(sim, stored_demo("monkey", part="head"), "head", size=(64, 48))
    assert outcome.success and image.shape == (2 * 48, 2 * 64, 3) and image.std() > 0


def test_a_touch_demo_that_cannot_be_found_is_a_clear_error(monkey):
    from sparsedff.sim.demo_config import TouchDemoConfig
    from sparsedff.sim.touch_demo import synthesize_touch_demo

    gt, _ = monkey
    with pytest.raises(InputError, match="no robust touch of its rear found after 2 candidates"):
        synthesize_touch_demo(gt, "rear", config=TouchDemoConfig(max_candidates=2))
    with pytest.raises(InputError, match="no body part 'nose'"):
        synthesize_touch_demo(gt, "nose")


def test_the_guarded_press_lays_a_hovering_palm_on_the_part(monkey):
    _, sim = monkey
    demo = stored_demo("monkey", part="head")
    hovering = HandPose(position=demo.position + 0.008 * demo.rotation[:, 1], quaternion_wxyz=demo.quaternion_wxyz,
                        joints=demo.joints)
    assert run_touch(sim, hovering, "head").success
    assert run_touch(sim, hovering, "head", TouchConfig(press_m=0.0)).reason == "missed"
    assert TouchConfig().duration_s == pytest.approx(0.3 + 0.7 + 0.01 / 0.03 + 0.3)


def test_a_longer_press_reaches_a_palm_that_stops_centimetres_short(monkey):
    _, sim = monkey
    demo = stored_demo("monkey", part="head")
    short = HandPose(position=demo.position + 0.025 * demo.rotation[:, 1], quaternion_wxyz=demo.quaternion_wxyz,
                     joints=demo.joints)
    assert run_touch(sim, short, "head", TouchConfig(press_m=0.01)).reason == "missed"
    assert run_touch(sim, short, "head", TouchConfig(press_m=0.04)).success


def test_the_guarded_approach_stops_where_the_palm_first_touches(monkey):
    _, sim = monkey
    demo = stored_demo("monkey", part="head")
    sunk = HandPose(position=demo.position - 0.006 * demo.rotation[:, 1], quaternion_wxyz=demo.quaternion_wxyz,
                    joints=demo.joints)
    free = run_touch(sim, sunk, "head", TouchConfig(guard_approach=False))
    guarded = run_touch(sim, sunk, "head", TouchConfig(guard_approach=True))
    palm_depth = [max((c.max_depth_m for c in o.contacts if c.hand_link == shadow_hand().root_body), default=0.0)
                  for o in (free, guarded)]
    assert guarded.palm_on_part and palm_depth[1] < palm_depth[0]
    # a guarded approach that never touches is the unguarded trial
    far = HandPose(position=demo.position + [0.0, 0.0, 0.3], quaternion_wxyz=demo.quaternion_wxyz, joints=demo.joints)
    a, b = (_comparable(run_touch(sim, far, "head", TouchConfig(guard_approach=g))) for g in (True, False))
    assert {k: v for k, v in a.items() if k != "config"} == {k: v for k, v in b.items() if k != "config"}
