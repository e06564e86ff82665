"""The shared provenance of the lift and touch outcomes (sim/outcome.py)."""

import json

from sparsedff.sim.grasp import GraspOutcome
from sparsedff.sim.outcome import ExecutionRecord
from sparsedff.sim.touch import TouchOutcome

_PROVENANCE = dict(object="monkey", timing_s={"build": 1.0, "simulate": 2.0}, config={"touch": {}},
                   software={"sparsedff": "x", "mujoco": "y"}, warnings=["clamped"], inputs={"scene": "s"})


def _touch() -> TouchOutcome:
    return TouchOutcome(success=False, reason="missed", part="head", initial_penetration_m=0.0, max_depth_m=None,
                        palm_on_part=False, fingers_on_part=[], elsewhere=["table"], contacts=[], **_PROVENANCE)


def _grasp() -> GraspOutcome:
    return GraspOutcome(success=True, reason="lifted", lift_m=0.18, hand_lift_m=0.19, initial_penetration_m=0.0,
                        table_penetration_m=0.0, slip_m=0.001, table_distance_m=0.01, joint_error_rad=0.1,
                        contacts=[], contacts_grasped=[], **_PROVENANCE)


def test_outcome_files_list_the_verdict_first_and_the_provenance_last(tmp_path):
    for outcome in (_touch(), _grasp()):
        path = tmp_path / "OUTCOME.json"
        outcome.write(path)
        keys = list(json.loads(path.read_text()))
        assert keys[0] == "format" and keys[1:3] == ["success", "reason"]
        assert keys[-len(ExecutionRecord.model_fields):] == list(ExecutionRecord.model_fields)
        assert type(outcome).model_validate_json(path.read_text()) == outcome


def test_with_inputs_names_the_scene_directory_and_pose_file_and_writes(tmp_path):
    outcome = _touch().with_inputs(tmp_path / "scene", "pose.json", tmp_path / "o.json")
    assert outcome.inputs == {"scene": str(tmp_path / "scene"), "pose": "pose.json"}
    assert TouchOutcome.model_validate_json((tmp_path / "o.json").read_text()) == outcome
    assert _grasp().with_inputs({"object": "parsed"}, None).inputs == {}
