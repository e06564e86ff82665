"""Grasp execution in the MuJoCo tabletop: mounting, the protocol, physics sanity controls."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
import torch

from sparsedff.errors import InputError
from sparsedff.hand.hands import load_hand, shadow_hand
from sparsedff.hand.pose import HandPose
from sparsedff.sim import builder
from sparsedff.sim.demo_store import canonical_source_request, stored_demo
from sparsedff.sim.grasp import OUTCOME_FORMAT, execute_grasp, render_trial, run_trial, squeezed_joints
from sparsedff.sim.grasp_config import GraspConfig
from sparsedff.sim.handsim import HAND_PREFIX, build_grasp_sim, min_jerk, settled_gt
from sparsedff.sim.tabletop import SceneRequest, render_scene, simulate


@pytest.fixture(scope="module")
def box():
    """The canonical box1 source scene (settled, not rendered), its simulation and its demo."""
    gt = settled_gt(canonical_source_request("box1"))
    return gt, build_grasp_sim(gt), stored_demo("box1")


def _moved(pose: HandPose, offset, joints=None) -> HandPose:
    return HandPose(
        position=pose.position + np.asarray(offset, dtype=np.float64),
        quaternion_wxyz=pose.quaternion_wxyz,
        joints=dict(pose.joints if joints is None else joints),
    )


def _comparable(outcome) -> dict:
    data = outcome.model_dump(mode="json")
    data.pop("timing_s")
    return data


@pytest.mark.parametrize("hand_name", ["shadow", "inspire", "panda-gripper"])
def test_mounted_hand_matches_the_optimiser_kinematics(box, rng, hand_name):
    """The simulated palm is the pose's root frame: every link where the torch FK puts it
    (for every built-in hand)."""
    gt, sim, _ = box
    if hand_name != "shadow":
        sim = build_grasp_sim(gt, hand=load_hand(hand_name))
    hand = sim.hand
    lo, hi = hand.joint_limits[:, 0], hand.joint_limits[:, 1]
    for _ in range(3):
        q = rng.uniform(lo, hi)
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        R *= np.sign(np.linalg.det(R))
        p = rng.uniform(-0.2, 0.2, size=3) + [0, 0, 0.4]
        sim.reset()
        sim.place_hand(p, R, q)
        T = hand.forward(torch.tensor(p)[None], torch.tensor(R)[None], torch.tensor(q)[None])[0].numpy()
        for i, name in enumerate(hand.link_names):
            b = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, HAND_PREFIX + name)
            np.testing.assert_allclose(sim.data.xpos[b], T[i, :3, 3], atol=1e-9)
            np.testing.assert_allclose(sim.data.xmat[b].reshape(3, 3), T[i, :3, :3], atol=1e-9)


def test_mount_avoids_the_adroit_traps(box):
    _, sim, _ = box
    m = sim.model
    joints = [m.joint(j).name for j in range(m.njnt)]
    hand_joints = [n.removeprefix(HAND_PREFIX) for n in joints if n.startswith(HAND_PREFIX)]
    assert hand_joints == ["root", *sim.hand.joint_names], "no arm (ARTx..) or wrist (WRJ) joints"
    assert m.nu == sim.hand.num_joints and np.all(sim.joint_actuator >= 0)
    np.testing.assert_allclose(m.actuator_ctrlrange[sim.joint_actuator], sim.hand.joint_limits)
    thj4 = sim.joint_actuator[sim.hand.joint_index("THJ4")]
    assert m.actuator_ctrlrange[thj4, 1] == pytest.approx(1.047), "A_THJ4 reaches its joint range"
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], GraspConfig().finger_kp)
    np.testing.assert_allclose(m.actuator_biasprm[:, 1], -GraspConfig().finger_kp)
    for name in ("V_thbase", "V_thhub"):
        g = m.geom(HAND_PREFIX + name)
        assert g.contype[0] == 0 and g.conaffinity[0] == 0, f"{name} must not collide"
    physics = builder.PhysicsConfig()
    for g in sim.hand_geoms:
        np.testing.assert_allclose(m.geom_friction[g], physics.friction)
        assert m.geom_contype[g] == 1 and m.geom_conaffinity[g] == 0
    for g in [*sim.object_geoms, sim.table_geom]:
        assert m.geom_conaffinity[g] == 1, "the hand's geoms (conaffinity 0) need conaffinity 1 on the other side"
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and m.opt.impratio == physics.impratio
    assert m.npair == 19, "the hand's self-collision pairs come along"


def test_weld_holds_the_palm_on_the_mocap_body(box):
    _, sim, _ = box
    p, R = np.array([0.2, 0.2, 0.3]), np.eye(3)
    sim.reset()
    sim.place_hand(p, R, sim.hand.default_q())
    for _ in range(250):
        mujoco.mj_step(sim.model, sim.data)
    palm_p, palm_R = sim.palm_pose()
    assert np.linalg.norm(palm_p - p) < 1e-3, "welded at the mocap body, not 1 m away"
    np.testing.assert_allclose(palm_R, R, atol=1e-3)


def test_good_box_grasp_lifts_the_box(box):
    _, sim, demo = box
    outcome = run_trial(sim, demo)
    assert outcome.success and outcome.reason == "lifted"
    assert outcome.lift_m >= 0.10 and outcome.table_distance_m > 0.002
    assert outcome.hand_lift_m == pytest.approx(0.2, abs=0.01)
    assert outcome.initial_penetration_m <= 0.01
    assert outcome.slip_m < 0.02
    touched = {c.part for c in outcome.contacts if c.other == "object"}
    assert touched and touched <= {"large_face", "narrow_side", "top"}
    assert not any(c.other == "table" for c in outcome.contacts)
    assert 0.05 < outcome.timing_s["simulate"] < 5.0


def test_outcome_is_deterministic(box):
    gt, sim, demo = box
    first = run_trial(sim, demo)
    again = run_trial(sim, demo)
    fresh = run_trial(build_grasp_sim(gt), demo)
    assert _comparable(first) == _comparable(again) == _comparable(fresh)


def test_open_hand_at_the_object_fails(box):
    """An empty grasp: the demo's palm pose with the fingers left open."""
    _, sim, demo = box
    outcome = run_trial(sim, _moved(demo, (0, 0, 0), dict(zip(sim.hand.joint_names, sim.hand.default_q()))))
    assert not outcome.success and outcome.lift_m < 0.05


def test_far_hand_fails(box):
    _, sim, demo = box
    centre = sim.object_centre()
    offset = np.array([0.0, 0.0, 0.0])
    offset[:2] = demo.position[:2] - centre[:2]
    offset[:2] *= 0.30 / np.linalg.norm(offset[:2])
    far = _moved(demo, offset)
    outcome = run_trial(sim, far)
    assert not outcome.success and abs(outcome.lift_m) < 0.005
    assert not any(c.other == "object" for c in outcome.contacts + outcome.contacts_grasped)


def test_weak_grip_fails(box):
    """The grip holds the box, not the physics: servos a tenth as strong let it drop."""
    gt, sim, demo = box
    weak = GraspConfig(finger_kp=0.3)
    with pytest.raises(ValueError, match="finger_kp is compiled into the model"):
        run_trial(sim, demo, weak)
    assert not run_trial(build_grasp_sim(gt, weak), demo).success


def test_penetrating_pose_fails_without_running(box):
    _, sim, demo = box
    deep = _moved(demo, -0.03 * demo.rotation[:, 1])
    outcome = run_trial(sim, deep)
    assert not outcome.success and outcome.reason == "penetration"
    assert outcome.initial_penetration_m > 0.01
    assert outcome.slip_m is None and outcome.contacts == []


def test_squeeze_continues_the_closing_direction():
    hand = shadow_hand()
    q = hand.default_q().copy()
    q[hand.joint_index("FFJ2")] = 0.8
    q[hand.joint_index("FFJ1")] = 0.5
    q[hand.joint_index("THJ0")] = -0.6
    q[hand.joint_index("FFJ0")] = 0.5 * 1.141844
    s = squeezed_joints(hand, q, GraspConfig())
    assert s[hand.joint_index("FFJ2")] == pytest.approx(0.95)
    assert s[hand.joint_index("THJ0")] == pytest.approx(-0.75)
    assert s[hand.joint_index("FFJ0")] == pytest.approx(0.65 * 1.141844, rel=1e-5), "J0 follows J1's coupling"
    assert s[hand.joint_index("MFJ2")] == 0.0, "joints the closing does not move stay"
    assert np.all(s >= hand.joint_limits[:, 0]) and np.all(s <= hand.joint_limits[:, 1])
    assert min_jerk(0.0) == 0.0 and min_jerk(1.0) == 1.0 and min_jerk(0.5) == pytest.approx(0.5)


def test_execute_grasp_on_a_scene_directory_writes_the_outcome(tmp_path, box):
    _, _, demo = box
    scene = tmp_path / "box"
    render_scene(SceneRequest(object="box1", width=64, height=48), scene, shadows=False)
    out = tmp_path / "run" / "OUTCOME.json"
    outcome = execute_grasp(scene, demo, out=out)
    data = json.loads(out.read_text())
    assert data["format"] == OUTCOME_FORMAT and data["success"] is True == outcome.success
    for key in ("lift_m", "initial_penetration_m", "slip_m", "contacts", "timing_s", "config"):
        assert key in data
    assert set(data["timing_s"]) == {"build", "simulate"}
    assert data["inputs"]["scene"] == str(scene)
    assert data["config"]["physics"]["impratio"] == 10.0
    assert [p.name for p in out.parent.iterdir()] == ["OUTCOME.json"], "no temporary files left"


def test_out_of_range_joints_are_clamped_and_reported(box):
    gt, _, demo = box
    joints = dict(demo.joints)
    joints["FFJ2"] = 1.7
    outcome = execute_grasp(gt, _moved(demo, (0, 0, 0), joints))
    assert any("FFJ2" in w for w in outcome.warnings)


def test_scene_without_ground_truth_is_an_input_error(tmp_path, box):
    _, _, demo = box
    with pytest.raises(InputError, match="no ground truth"):
        execute_grasp(tmp_path, demo)



def test_render_trial_pictures_the_phases(box):
    _, sim, demo = box
    outcome, image = render_trial(sim, demo, phases=("approach", "squeeze", "hold"), size=(64, 48))
    assert outcome.success
    assert image.shape == (3 * 48, 2 * 64, 3) and image.dtype == np.uint8
    assert image.std() > 5, "something is drawn"


def test_rebuilt_scene_matches_the_tabletop_with_clutter_and_articulation():
    """The grasp simulation is the scene's: same geoms, same settled poses (monkey among clutter)."""
    request = SceneRequest(object="monkey_scene", articulation=1, seed=3)
    table = simulate(request)
    gt = settled_gt(request)
    sim = build_grasp_sim(gt)
    names = [table.model.geom(g).name for g in range(table.model.ngeom)]
    scene_names = [n for n in names if n.startswith(("object/", "clutter", "table/"))]
    assert any(n.startswith("clutter3/") for n in scene_names)
    for name in scene_names:
        a, b = table.model.geom(name), sim.model.geom(name)
        assert a.type[0] == b.type[0] and np.array_equal(a.size, b.size), name
        np.testing.assert_allclose(table.data.geom(name).xpos, sim.data.geom(name).xpos, atol=1e-9, err_msg=name)
    np.testing.assert_array_equal(table.model.jnt_stiffness, sim.model.jnt_stiffness[: table.model.njnt])
    hinges = table.model.jnt_qposadr[table.model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE]
    assert hinges.size > 10
    np.testing.assert_array_equal(table.model.qpos_spring[hinges], sim.model.qpos_spring[hinges])
