"""Hand descriptions (``sparsedff-hand/1``): the built-in hands, FK against MuJoCo, the fitted
collision meshes, couplings the MJCF states as equalities or the file declares, and one clear
error per mis-written field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from sparsedff.errors import InputError
from sparsedff.hand.description import HandDescription, match_joints, read_description
from sparsedff.hand.hands import BUILTIN_HANDS, description_file, load_hand, recorded_hand
from sparsedff.hand.model import HandModel
from sparsedff.hand.pose import HandPose

TOL = 1e-6


def compare_fk(hand: HandModel, rng: np.random.Generator, n: int = 16) -> tuple[float, float]:
    """Our FK against ``mujoco.mj_kinematics`` at n random states of the whole model (the root
    pose taken from MuJoCo): max position (m) and rotation-entry errors."""
    import mujoco

    m = hand.mj_model
    d = mujoco.MjData(m)
    root = m.body(hand.root_body).id
    bodies = [m.body(name).id for name in hand.link_names]
    pos_err = rot_err = 0.0
    for _ in range(n):
        d.qpos[:] = rng.uniform(-1.2, 1.2, m.nq)
        mujoco.mj_kinematics(m, d)
        q = np.asarray([d.qpos[m.jnt_qposadr[m.joint(j).id]] for j in hand.joint_names])
        T = hand.forward(torch.tensor(d.xpos[root][None]), torch.tensor(d.xmat[root].reshape(1, 3, 3)),
                         torch.tensor(q[None]))[0].numpy()
        pos_err = max(pos_err, float(np.abs(T[:, :3, 3] - d.xpos[bodies]).max()))
        rot_err = max(rot_err, float(np.abs(T[:, :3, :3] - d.xmat[bodies].reshape(-1, 3, 3)).max()))
    return pos_err, rot_err

HANDS = tuple(BUILTIN_HANDS)

#: The Shadow Hand's settings as code held them before the description file (the reference
#: the file must reproduce exactly).
SHADOW_BEFORE = dict(root_body="palm", locked_joints=("WRJ1", "WRJ0"), exclude_geoms=("V_thbase", "V_thhub"),
                     palm_normal=(0.0, -1.0, 0.0))
SHADOW_GRASP_BEFORE = {"J3": (-0.2, 0.2), "J2": (0.9, 1.5), "J1": (0.6, 1.4), "LFJ4": (0.0, 0.5), "THJ4": (0.6, 1.047),
                       "THJ3": (0.6, 1.3), "THJ2": (-0.26, 0.26), "THJ1": (-0.5, 0.5), "THJ0": (-1.0, 0.0)}


@pytest.mark.parametrize("name", HANDS)
def test_builtin_hand_loads_and_matches_mujoco_kinematics(name: str) -> None:
    hand = load_hand(name)
    assert hand.name == name and hand.spec == name and hand.description is not None
    pos_err, rot_err = compare_fk(hand, np.random.default_rng(3))
    assert pos_err < TOL and rot_err < TOL
    assert hand.finger_bases and all(hand.link_parents[b] >= 0 for b in hand.finger_bases.values())
    assert len(hand.primitives) > 0 and len(hand.keypoints) > 0


def test_shadow_description_reproduces_the_hand_of_before() -> None:
    hand = load_hand("shadow")
    before = HandModel.from_mjcf(hand.source, name="shadow", **SHADOW_BEFORE)
    assert hand.joint_names == before.joint_names and hand.link_names == before.link_names
    assert hand.couplings == before.couplings and hand.free_joint_names == before.free_joint_names
    assert hand.primitives.names == before.primitives.names
    for field in ("types", "links", "sizes", "T_link_geom", "half_extents"):
        assert np.array_equal(getattr(hand.primitives, field), getattr(before.primitives, field))
    assert np.array_equal(hand.keypoints.local, before.keypoints.local)
    assert hand.palm_normal == before.palm_normal and np.array_equal(hand.default_q(), before.default_q())
    assert hand.finger_links().keys() == before.finger_links().keys()
    assert all(np.array_equal(hand.finger_links()[b], before.finger_links()[b]) for b in before.finger_links())
    assert hand.query_points is None and hand.self_collision_exclude == ()
    assert hand.fingertip_indices() == before.fingertip_indices()  # the declared tips are the leaves


def test_shadow_grasp_synergy_is_the_table_of_before() -> None:
    hand = load_hand("shadow")
    coupled = {c.joint for c in hand.couplings}
    expected = np.zeros((hand.num_joints, 2))
    for i, n in enumerate(hand.joint_names):
        key = n if n in SHADOW_GRASP_BEFORE else n[-2:]
        if key in SHADOW_GRASP_BEFORE:
            expected[i] = SHADOW_GRASP_BEFORE[key]
        else:
            assert n in coupled
    assert np.array_equal(hand.synergy("grasp"), expected)


def test_every_free_joint_of_every_hand_has_a_synergy_range() -> None:
    for name in HANDS:
        hand = load_hand(name)
        for kind in ("grasp", "touch"):
            ranges = hand.synergy(kind)
            lo, hi = hand.joint_limits[:, 0], hand.joint_limits[:, 1]
            free = [hand.joint_index(n) for n in hand.free_joint_names]
            assert (ranges[free, 0] <= ranges[free, 1]).all()
            assert (ranges[free, 0] >= lo[free] - 1e-9).all() and (ranges[free, 1] <= hi[free] + 1e-9).all(), (name, kind)


def test_inspire_meshes_are_fitted_within_3mm_on_the_fingers() -> None:
    hand = load_hand("inspire")
    assert set(hand.mesh_fits) == set(hand.primitives.names)
    palm = hand.link_index(hand.root_body)
    for geom, fit in hand.mesh_fits.items():
        link = int(hand.primitives.links[hand.primitives.names.index(geom)])
        assert fit.kind in ("capsule", "box") and fit.volume > 0
        if link != palm:
            assert fit.mean_error_m <= 0.003, (geom, fit.mean_error_m)


def test_inspire_primitives_contain_every_collision_mesh_vertex() -> None:
    """The fitted primitive of each mesh geom holds the mesh in the link frame (the optimiser's
    geometry is never smaller than what MuJoCo collides)."""
    from sparsedff.hand.penetration import signed_distance
    from sparsedff.hand.geometry import PosedPrimitives

    hand = load_hand("inspire")
    m = hand.mj_model
    T_link = torch.eye(4, dtype=torch.float64).expand(1, hand.num_links, 4, 4)
    posed = PosedPrimitives(hand.primitives, hand.primitives.posed(T_link).T_world_geom)
    for p, geom in enumerate(hand.primitives.names):
        g = m.geom(geom).id
        mid = int(m.geom_dataid[g])
        v = m.mesh_vert[m.mesh_vertadr[mid]: m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        R = m.geom_quat[g]
        from sparsedff.transforms import quat_to_matrix_np

        pts = v @ quat_to_matrix_np(R).T + m.geom_pos[g]
        d = signed_distance(torch.as_tensor(pts), posed)[0, :, p]
        assert float(d.max()) <= 1e-7, geom


def test_panda_gripper_jaws_are_one_declared_coupling() -> None:
    hand = load_hand("panda-gripper")
    assert hand.free_joint_names == ("finger_joint1",)
    (c,) = hand.couplings
    assert (c.joint, c.source, c.coef, c.kind) == ("finger_joint2", "finger_joint1", -1.0, "declared")
    q = hand.expand(torch.tensor([[0.03]], dtype=torch.float64))
    assert q.tolist() == [[0.03, -0.03]]
    assert hand.default_q().tolist() == [0.04, -0.04]
    assert hand.close_direction.tolist() == [-1, 1]
    assert set(hand.finger_bases) == {"left", "right"} and hand.thumb == "left"


EQUALITY_XML = """
<mujoco>
  <worldbody>
    <body name="base">
      <geom type="box" size="0.02 0.02 0.01"/>
      <body name="a" pos="0 0 0.02"><joint name="ja" type="hinge" axis="1 0 0" range="-1 1"/>
        <geom type="capsule" size="0.005 0.02" pos="0 0 0.02"/>
        <body name="b" pos="0 0 0.04"><joint name="jb" type="hinge" axis="1 0 0" range="-1 1"/>
          <geom type="capsule" size="0.005 0.02" pos="0 0 0.02"/>
        </body>
      </body>
    </body>
  </worldbody>
  <equality><joint name="follow" joint1="jb" joint2="ja" polycoef="0.1 0.5 0 0 0"/></equality>
</mujoco>
"""


def _write_hand(tmp_path: Path, **fields: object) -> Path:
    (tmp_path / "hand.xml").write_text(EQUALITY_XML)
    data = {"format": "sparsedff-hand/1", "name": "toy", "mjcf": "hand.xml", "root_body": "base",
            "fingers": {"only": "a"}, **fields}
    path = tmp_path / "hand.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_equality_joint_coupling_is_read_from_the_mjcf(tmp_path: Path) -> None:
    hand = load_hand(_write_hand(tmp_path))
    (c,) = hand.couplings
    assert (c.joint, c.source, c.kind, c.tendon) == ("jb", "ja", "equality", "follow")
    assert c.coef == 0.5 and c.offset == pytest.approx(0.1)
    assert hand.free_joint_names == ("ja",)
    assert hand.spec == str((tmp_path / "hand.yaml").resolve())
    assert recorded_hand({"hand": {"spec": hand.spec}}) is hand


def test_a_hand_sets_its_optimiser_restarts_and_an_explicit_value_wins(tmp_path: Path, shadow: HandModel) -> None:
    from sparsedff.grasp_transfer import for_hand
    from sparsedff.hand.optimize import OptimizeConfig

    hand = load_hand(_write_hand(tmp_path, restarts=8))
    assert hand.restarts == 8 and for_hand(hand).restarts == 8
    assert for_hand(hand, OptimizeConfig(iterations=5)).restarts == 8
    assert for_hand(hand, OptimizeConfig(restarts=16)).restarts == 16  # --restarts 16
    assert for_hand(hand, OptimizeConfig().model_copy(update={"restarts": 4})).restarts == 4
    assert shadow.restarts is None and for_hand(shadow).restarts == OptimizeConfig().restarts
    assert load_hand("panda-gripper").restarts == 64


@pytest.mark.parametrize(
    ("fields", "words"),
    [
        ({"root_body": "nowhere"}, "root_body: no body named 'nowhere'"),
        ({"couplings": [{"joint": "jb", "source": "missing", "coef": 1.0}]}, "couplings: source 'missing' is not a joint"),
        ({"couplings": [{"joint": "ghost", "source": "ja", "coef": 1.0}]}, "couplings: joint 'ghost' is not a joint"),
        ({"fingers": {"only": "nolink"}}, "fingers.only: 'nolink' is not a link"),
        ({"thumb": "other"}, "thumb"),
        ({"open_pose": {"unknown_joint": 0.1}}, "open_pose: no joint matches 'unknown_joint'"),
        ({"locked_joints": ["nope"]}, "locked joint 'nope' does not exist"),
        ({"collision": {"exclude_geoms": ["nope"]}}, "excluded geom 'nope' does not exist"),
        ({"colour": "red"}, "colour"),
        ({"restarts": 0}, "restarts"),
        ({"format": "sparsedff-hand/0"}, "format: expected 'sparsedff-hand/1'"),
        ({"mjcf": "missing.xml"}, "the hand's MJCF does not exist"),
        ({"mjcf": "nosuchpackage:some/file.xml"}, "package 'nosuchpackage' is not installed"),
    ],
)
def test_a_mis_written_description_is_one_error_naming_the_field(tmp_path: Path, fields: dict, words: str) -> None:
    path = _write_hand(tmp_path, **fields)
    with pytest.raises(InputError) as info:
        load_hand(path)
    assert words in str(info.value)
    assert "\n" not in str(info.value)


def test_a_mesh_that_cannot_be_read_is_one_error(tmp_path: Path) -> None:
    xml = EQUALITY_XML.replace("<worldbody>", '<asset><mesh name="m" file="missing.stl"/></asset><worldbody>')
    (tmp_path / "hand.xml").write_text(xml)
    path = _write_hand(tmp_path)
    (tmp_path / "hand.xml").write_text(xml)
    with pytest.raises(InputError, match="mujoco cannot compile it"):
        load_hand(path)


def test_unknown_hand_name_is_one_error() -> None:
    with pytest.raises(InputError, match="unknown hand 'nohand'"):
        description_file("nohand")


def test_a_pose_for_one_hand_given_to_another_is_an_error() -> None:
    shadow, inspire = load_hand("shadow"), load_hand("inspire")
    pose = HandPose.from_arrays(inspire, np.zeros(3), np.eye(3), inspire.default_q())
    assert pose.hand == "inspire"
    with pytest.raises(InputError, match="pose is for hand 'inspire', not 'shadow'"):
        pose.validate(shadow, "pose.json")


def test_match_joints_prefers_exact_names_then_patterns_in_order() -> None:
    names = ("FFJ3", "THJ3", "LFJ4")
    assert match_joints(names, {"*J3": 1, "THJ3": 2, "*": 3}) == {"FFJ3": 1, "THJ3": 2, "LFJ4": 3}


def test_builtin_descriptions_are_valid_files() -> None:
    for name in HANDS:
        d = read_description(description_file(name))
        assert isinstance(d, HandDescription) and d.name == name


def test_cli_rejects_an_unknown_hand_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sparsedff.cli import main

    pose = tmp_path / "p.json"
    pose.write_text("{}")
    assert main(["sim", "grasp", "--scene", str(tmp_path), "--pose", str(pose), "--hand", "nohand"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "sparsedff: error: --hand: unknown hand 'nohand': a built-in name (shadow, inspire, panda-gripper) or a "
        "sparsedff-hand/1 .yaml file"]


@pytest.mark.parametrize("name", ["inspire", "panda-gripper"])
def test_docs_contain_the_generated_tables_of_the_other_hands(name: str) -> None:
    from sparsedff.hand.describe import describe_markdown

    docs = Path(__file__).resolve().parents[2] / "docs" / "hand.md"
    assert describe_markdown(load_hand(name)) in docs.read_text(encoding="utf-8")
