"""The other built-in hands in the simulation (their mounting is checked with the Shadow Hand's
in ``test_grasp.py``): a parallel-jaw grasp that lifts, and ``--hand`` on the command line."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sparsedff.hand.hands import load_hand
from sparsedff.hand.pose import HandPose
from sparsedff.sim.demo_store import canonical_source_request
from sparsedff.sim.grasp import run_trial
from sparsedff.sim.handsim import build_grasp_sim, settled_gt


@pytest.fixture(scope="module")
def box_gt():
    return settled_gt(canonical_source_request("box1"))


def _top_grasp(hand) -> HandPose:
    """The Panda gripper from above box1 (16 × 6 × 21 cm, upright at the table centre), the
    jaws across its 6 cm thickness, just closed on it."""
    R = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # root z down, jaws along world y
    q = hand.expand(torch.tensor([[0.03]], dtype=torch.float64))[0].numpy()
    return HandPose.from_arrays(hand, np.array([0.0, 0.0, 0.27]), R, q)


def test_panda_gripper_lifts_box1_from_above(box_gt) -> None:
    hand = load_hand("panda-gripper")
    sim = build_grasp_sim(box_gt, hand=hand)
    outcome = run_trial(sim, _top_grasp(hand))
    assert outcome.success, outcome.reason
    assert outcome.lift_m > 0.15
    # the same jaws 12 cm higher close on the air above the box
    pose = _top_grasp(hand)
    high = HandPose(position=pose.position + [0.0, 0.0, 0.12], quaternion_wxyz=pose.quaternion_wxyz,
                    joints=pose.joints, hand=pose.hand)
    assert not run_trial(sim, high).success


def test_sim_grasp_takes_the_hand(tmp_path, capsys) -> None:
    from sparsedff.cli import main
    from sparsedff.sim.tabletop import render_scene

    scene = tmp_path / "box1"
    render_scene(canonical_source_request("box1").model_copy(update={"width": 64, "height": 48}), scene)
    pose_file = tmp_path / "pose.json"
    _top_grasp(load_hand("panda-gripper")).write(pose_file)
    assert main(["sim", "grasp", "--scene", str(scene), "--pose", str(pose_file), "--hand", "panda-gripper"]) == 0
    assert capsys.readouterr().out.startswith("success: lifted")
    assert main(["sim", "grasp", "--scene", str(scene), "--pose", str(pose_file)]) == 2
    assert "pose is for hand 'panda-gripper', not 'shadow' (--hand panda-gripper" in capsys.readouterr().err


def test_fit_transfer_and_execute_with_another_hand(tmp_path, capsys) -> None:
    """The whole command line with the Panda gripper: ``fit --hand`` records the hand in the
    model, ``transfer`` takes it from there, ``sim grasp --hand`` executes the result; the
    model given another hand is one error."""
    import json

    from sparsedff.cli import main
    from sparsedff.sim.demo_store import demo_path

    scene = tmp_path / "box1"
    assert main(["sim", "scene", "--object", "box1", "--out", str(scene), "--width", "64", "--height", "48", "--quiet"]) == 0
    demo = demo_path("box1", None, "panda-gripper")
    model, result = tmp_path / "model", tmp_path / "result.json"
    assert main(["fit", "--scene", str(scene), "--demo", str(demo), "--out", str(model), "--iterations", "5",
                 "--hand", "panda-gripper", "--quiet"]) == 0
    info = json.loads((model / "config.json").read_text())["info"]
    assert info["hand"]["name"] == "panda-gripper" and info["hand"]["spec"] == "panda-gripper"
    assert main(["transfer", "--model", str(model), "--scene", str(scene), "--out", str(result), "--restarts", "2",
                 "--iterations", "10", "--quiet"]) == 0
    pose = json.loads(result.read_text())
    assert pose["hand"] == "panda-gripper" and set(pose["joints"]) == {"finger_joint1", "finger_joint2"}
    assert pose["joints"]["finger_joint2"] == pytest.approx(-pose["joints"]["finger_joint1"])
    assert main(["sim", "grasp", "--scene", str(scene), "--pose", str(result), "--hand", "panda-gripper", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["transfer", "--model", str(model), "--scene", str(scene), "--out", str(tmp_path / "r2.json"),
                 "--hand", "shadow", "--quiet"]) == 2
    assert "pose is for hand 'panda-gripper', not 'shadow' (--hand panda-gripper" in capsys.readouterr().err
