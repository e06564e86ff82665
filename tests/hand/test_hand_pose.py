"""Hand pose files (DESIGN §3.3): round trips, extra fields, validation against the hand."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from sparsedff.errors import InputError
from sparsedff.hand.model import HandModel
from sparsedff.hand.pose import POSE_FORMAT, HandPose, read_pose
from sparsedff.transforms import quat_to_matrix_np


def pose_dict(model: HandModel, **changes: Any) -> dict[str, Any]:
    data: dict[str, Any] = {
        "format": POSE_FORMAT,
        "hand": model.name,
        "wrist": {"position": [0.1, -0.2, 0.3], "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0]},
        "joints": {n: float(v) for n, v in zip(model.joint_names, model.default_q(), strict=True)},
    }
    data.update(changes)
    return data


def write(path: Path, data: Any) -> Path:
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return path


def test_round_trip_keeps_result_fields_and_unknown_ones(shadow: HandModel, tmp_path: Path, rng: np.random.Generator) -> None:
    free = [shadow.joint_index(n) for n in shadow.free_joint_names]
    q_free = rng.uniform(shadow.joint_limits[free, 0], shadow.joint_limits[free, 1]) * 0.8
    q = shadow.expand(torch.tensor(q_free)).numpy()
    R = quat_to_matrix_np(rng.normal(size=4))
    pose = HandPose.from_arrays(
        shadow, [0.1, 0.2, 0.3], R, q,
        energy={"total": 1.0, "feature": 0.5, "penetration": 0.1, "self_penetration": 0.0, "joint_limits": 0.0},
        restarts=[1.0, 2.0], iterations=300, timing_s={"optimize": 1.5}, inputs={"model": "m", "scene": "s"},
        extra={"note": {"free": "form"}},
    )
    out = tmp_path / "pose.json"
    pose.write(out)
    back, warnings = read_pose(out, shadow)
    assert warnings == []
    pos, rot, q_back = back.to_arrays(shadow)
    assert np.allclose(pos, [0.1, 0.2, 0.3]) and np.allclose(rot, R) and np.allclose(q_back, q)
    assert back.energy == pose.energy and back.restarts == [1.0, 2.0] and back.iterations == 300
    assert back.timing_s == {"optimize": 1.5} and back.inputs == {"model": "m", "scene": "s"}
    assert back.extra == {"note": {"free": "form"}}
    data = json.loads(out.read_text())
    assert data["format"] == POSE_FORMAT and data["hand"] == "shadow"
    assert list(data["joints"]) == list(shadow.joint_names)
    assert [p.name for p in tmp_path.iterdir()] == ["pose.json"]


def test_contract_example_reads(shadow: HandModel, tmp_path: Path) -> None:
    path = write(tmp_path / "demo.json", pose_dict(shadow))
    pose, warnings = read_pose(path, shadow)
    assert warnings == [] and pose.hand == "shadow"
    assert np.allclose(pose.rotation, np.eye(3))


def test_write_is_atomic(shadow: HandModel, tmp_path: Path) -> None:
    out = tmp_path / "pose.json"
    out.write_text("old")
    bad = HandPose(np.array([math.nan, 0, 0]), np.array([1.0, 0, 0, 0]), {"FFJ3": 0.0})
    with pytest.raises(ValueError):
        bad.write(out)
    assert out.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["pose.json"]
    good = HandPose.from_arrays(shadow, [0, 0, 0], np.eye(3), shadow.default_q())
    good.write(tmp_path / "new" / "p.json")  # missing parent directories are created
    assert read_pose(tmp_path / "new" / "p.json", shadow)[0].joints == good.joints
    with pytest.raises(InputError, match="cannot create the output directory"):
        good.write(out / "p.json")  # below a file: cannot be created


def test_non_unit_quaternion_is_normalised(shadow: HandModel, tmp_path: Path) -> None:
    data = pose_dict(shadow)
    data["wrist"]["quaternion_wxyz"] = [2.0, 0.0, 0.0, 2.0]
    pose, warnings = read_pose(write(tmp_path / "p.json", data), shadow)
    assert np.allclose(pose.quaternion_wxyz, [math.sqrt(0.5), 0, 0, math.sqrt(0.5)])
    assert any("normalised" in w for w in warnings)


def bad_cases(hand: HandModel) -> list[tuple[Any, str]]:
    joints = pose_dict(hand)["joints"]
    missing = {k: v for k, v in joints.items() if k != "THJ2"}
    return [
        ("{not json", "not valid json"),
        ("[1, 2]", "expected a json object"),
        (pose_dict(hand, format="other/1"), "format"),
        (pose_dict(hand, hand="allegro"), "pose is for hand 'allegro'"),
        (pose_dict(hand, wrist={"position": [0, 0], "quaternion_wxyz": [1, 0, 0, 0]}), "wrist.position"),
        (pose_dict(hand, wrist={"position": [0, 0, 0], "quaternion_wxyz": [0, 0, 0, 0]}), "zero quaternion"),
        (pose_dict(hand, wrist={"position": [0, 0, "x"], "quaternion_wxyz": [1, 0, 0, 0]}), "expected a number"),
        (pose_dict(hand, joints={**joints, "XXJ9": 0.0}), "unknown joint(s) XXJ9"),
        (pose_dict(hand, joints=missing), "missing THJ2"),
        (pose_dict(hand, joints={**joints, "FFJ3": True}), "joints.FFJ3: expected a number"),
        (pose_dict(hand, joints={**joints, "FFJ2": 2.0}), "joints.FFJ2: joint FFJ2 = 2"),
        (pose_dict(hand, joints={**joints, "WRJ0": 1.0}), "locked joint WRJ0"),
        (pose_dict(hand, iterations=1.5), "iterations"),
        (pose_dict(hand, energy={"total": "high"}), "energy.total"),
        (json.dumps(pose_dict(hand)).replace('"FFJ3": 0.0', '"FFJ3": NaN'), "non-finite"),
    ]


def test_bad_files_name_the_file(shadow: HandModel, tmp_path: Path) -> None:
    for k, (data, message) in enumerate(bad_cases(shadow)):
        path = write(tmp_path / f"bad{k}.json", data)
        with pytest.raises(InputError) as err:
            read_pose(path, shadow)
        assert err.value.source == str(path)
        assert message.lower() in err.value.problem.lower(), (message, err.value.problem)
    with pytest.raises(InputError, match="no such file"):
        read_pose(tmp_path / "missing.json")


def test_clamp_returns_warnings(shadow: HandModel, tmp_path: Path) -> None:
    joints = pose_dict(shadow)["joints"]
    data = pose_dict(shadow, joints={**joints, "FFJ2": 2.0, "THJ0": 0.3, "WRJ1": 0.5})
    pose, warnings = read_pose(write(tmp_path / "p.json", data), shadow, clamp=True)
    assert pose.joints["FFJ2"] == pytest.approx(1.571)
    assert pose.joints["THJ0"] == 0.0
    assert pose.joints["WRJ1"] == pytest.approx(0.175)
    assert sum("clamped" in w for w in warnings) == 3


def test_locked_joints_may_appear_inside_their_range(shadow: HandModel, tmp_path: Path) -> None:
    joints = pose_dict(shadow)["joints"]
    pose, warnings = read_pose(write(tmp_path / "p.json", pose_dict(shadow, joints={**joints, "WRJ1": 0.0, "WRJ0": 0.1})), shadow)
    assert warnings == [] and pose.joints["WRJ0"] == 0.1
    assert len(pose.to_arrays(shadow)[2]) == 22


def test_coupling_violation_is_a_warning(shadow: HandModel) -> None:
    q = shadow.default_q()
    q[shadow.joint_index("FFJ1")] = 1.0
    pose = HandPose.from_arrays(shadow, [0, 0, 0], np.eye(3), q)
    _, warnings = pose.validate(shadow)
    assert len(warnings) == 1 and "FFJ0" in warnings[0] and "T_FFJ1c" in warnings[0]


def test_limit_tolerance_accepts_round_off(shadow: HandModel) -> None:
    q = shadow.joint_limits[:, 1] + 1e-9
    q[[shadow.joint_index(c.joint) for c in shadow.couplings]] = shadow.joint_limits[0, 1]
    pose = HandPose.from_arrays(shadow, [0, 0, 0], np.eye(3), q)
    validated, _ = pose.validate(shadow)
    assert validated.joints == pose.joints


def test_gripper_pose(gripper: HandModel) -> None:
    q = gripper.default_q()
    pose = HandPose.from_arrays(gripper, [0, 0, 0], np.eye(3), q)
    assert pose.hand == "gripper"
    pose.validate(gripper)
    joints = dict(pose.joints, base_roll=0.2)
    checked, _ = HandPose(pose.position, pose.quaternion_wxyz, joints, hand="gripper").validate(gripper)
    assert checked.joints["base_roll"] == 0.2
