"""HandModel: structure read from the compiled model, FK against mujoco.mj_kinematics."""

from __future__ import annotations

import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from sparsedff.errors import InputError
from sparsedff.hand.geometry import PRIMITIVE_TYPES
from sparsedff.hand.model import HandModel

TOL = 1e-6


def mujoco_reference(hand: HandModel, qpos: np.ndarray) -> tuple[mujoco.MjData, np.ndarray, np.ndarray]:
    """Run mj_kinematics at ``qpos`` → data, root pose (pos, R)."""
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, hand.root_body)
    return d, d.xpos[root].copy(), d.xmat[root].reshape(3, 3).copy()


def joint_vector(hand: HandModel, d: mujoco.MjData) -> np.ndarray:
    m = hand.mj_model
    return np.asarray([d.qpos[m.jnt_qposadr[m.joint(n).id]] for n in hand.joint_names])


def random_states(hand: HandModel, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Random qpos for the whole model: every joint, arm and locked ones included, also past limits."""
    return [rng.uniform(-1.2, 1.2, hand.mj_model.nq) for _ in range(n)]


def compare_fk(hand: HandModel, rng: np.random.Generator, n: int = 16) -> tuple[float, float]:
    """Batched FK vs MuJoCo at n random states: max position (m) and rotation errors."""
    m = hand.mj_model
    states = random_states(hand, rng, n)
    refs = [mujoco_reference(hand, s) for s in states]
    pos = torch.tensor(np.stack([r[1] for r in refs]))
    rot = torch.tensor(np.stack([r[2] for r in refs]))
    q = torch.tensor(np.stack([joint_vector(hand, r[0]) for r in refs]))
    T = hand.forward(pos, rot, q).numpy()
    bodies = [m.body(name).id for name in hand.link_names]
    xpos = np.stack([r[0].xpos[bodies] for r in refs])
    xmat = np.stack([r[0].xmat[bodies].reshape(-1, 3, 3) for r in refs])
    return float(np.abs(T[..., :3, 3] - xpos).max()), float(np.abs(T[..., :3, :3] - xmat).max())


# ----------------------------------------------------------------------------- Shadow Hand


def test_shadow_structure(shadow: HandModel) -> None:
    assert shadow.name == "shadow"
    assert shadow.root_body == "palm"
    assert shadow.link_names[0] == "palm"
    assert shadow.num_joints == 22
    prefixes = ["FF"] * 4 + ["MF"] * 4 + ["RF"] * 4 + ["LF"] * 5 + ["TH"] * 5
    assert [n[:2] for n in shadow.joint_names] == prefixes
    assert shadow.joint_names[:4] == ("FFJ3", "FFJ2", "FFJ1", "FFJ0")
    assert shadow.joint_names[-5:] == ("THJ4", "THJ3", "THJ2", "THJ1", "THJ0")
    assert shadow.locked_joint_names == ("WRJ1", "WRJ0")
    assert not set(shadow.locked_joint_names) & set(shadow.joint_names)
    assert all(p < i for i, p in enumerate(shadow.link_parents) if p >= 0)
    assert shadow.link_parents[0] == -1


def test_shadow_limits_come_from_the_model(shadow: HandModel) -> None:
    m = shadow.mj_model
    for name, (lo, hi) in zip(shadow.joint_names, shadow.joint_limits, strict=True):
        assert (lo, hi) == tuple(m.joint(name).range)
    ffj3 = shadow.joints[shadow.joint_index("FFJ3")]
    assert (ffj3.lower, ffj3.upper) == (-0.436, 0.436)


def test_shadow_couplings(shadow: HandModel) -> None:
    found = {(c.joint, c.source): c for c in shadow.couplings}
    assert set(found) == {("FFJ0", "FFJ1"), ("MFJ0", "MFJ1"), ("RFJ0", "RFJ1"), ("LFJ0", "LFJ1")}
    for c in shadow.couplings:
        assert c.coef == pytest.approx(0.00805 / 0.00705)
        assert c.offset == pytest.approx(0.0)
        assert c.tolerance == pytest.approx(0.001 / 0.00705)
    assert len(shadow.free_joint_names) == 18
    assert "FFJ0" not in shadow.free_joint_names


def test_expand_respects_couplings(shadow: HandModel, rng: np.random.Generator) -> None:
    q_free = torch.tensor(rng.uniform(0, 1, (5, len(shadow.free_joint_names))), requires_grad=True)
    q = shadow.expand(q_free)
    assert q.shape == (5, 22)
    assert torch.allclose(shadow.coupling_residual(q), torch.zeros(5, 4, dtype=q.dtype), atol=1e-12)
    assert torch.equal(shadow.reduce(q), q_free)
    i0, i1 = shadow.joint_index("MFJ0"), shadow.joint_index("MFJ1")
    assert torch.allclose(q[:, i0], q[:, i1] * 0.00805 / 0.00705)
    q.sum().backward()
    assert q_free.grad is not None and torch.isfinite(q_free.grad).all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_expand_equals_the_matrix_product_and_its_gradient_ignores_the_batch(shadow: HandModel, rng: np.random.Generator,
                                                                            dtype: torch.dtype) -> None:
    """The gather equals ``q_free @ E.T + offset`` bit for bit, and each row's gradient is the
    same whatever the batch around it (what lets halved restarts keep their trajectories)."""
    F = len(shadow.free_joint_names)
    q_free = torch.tensor(rng.uniform(-1.5, 1.5, (7, F)), dtype=dtype)
    assert torch.equal(shadow.expand(q_free), shadow._expand_naive(q_free))
    upstream = torch.tensor(rng.normal(size=(7, 22)), dtype=dtype)

    def grad(rows: list[int]) -> torch.Tensor:
        x = q_free[rows].clone().requires_grad_(True)
        (shadow.expand(x) * upstream[rows]).sum().backward()
        return x.grad

    full = grad(list(range(7)))
    for rows in ([3], [6, 0], [1, 2, 5], [4, 4, 4, 4, 4]):
        assert torch.equal(grad(rows), full[rows])


def test_coupling_matches_the_tendon_in_simulation(shadow: HandModel) -> None:
    """A pose built with ``expand`` keeps every coupling tendon inside its range in MuJoCo."""
    m = shadow.mj_model
    d = mujoco.MjData(m)
    q_free = torch.full((1, len(shadow.free_joint_names)), 0.6, dtype=torch.float64)
    q = shadow.expand(q_free)[0].numpy()
    for name, value in zip(shadow.joint_names, q, strict=True):
        d.qpos[m.jnt_qposadr[m.joint(name).id]] = value
    mujoco.mj_forward(m, d)
    for c in shadow.couplings:
        t = m.tendon(c.tendon).id
        lo, hi = m.tendon_range[t]
        assert lo - 1e-12 <= d.ten_length[t] <= hi + 1e-12


def test_shadow_fk_matches_mujoco(shadow: HandModel, rng: np.random.Generator) -> None:
    pos_err, rot_err = compare_fk(shadow, rng, n=32)
    assert pos_err < TOL
    assert rot_err < TOL


def test_shadow_geoms_match_mujoco(shadow: HandModel, rng: np.random.Generator) -> None:
    """Collision primitives and visual mesh vertices land where MuJoCo puts them."""
    m = shadow.mj_model
    d, pos, rot = mujoco_reference(shadow, random_states(shadow, rng, 1)[0])
    q = torch.tensor(joint_vector(shadow, d))[None]
    T = shadow.forward(torch.tensor(pos)[None], torch.tensor(rot)[None], q)
    Tg = shadow.posed_primitives(T).T_world_geom[0].numpy()
    for i, name in enumerate(shadow.primitives.names):
        g = m.geom(name).id
        assert np.abs(Tg[i, :3, 3] - d.geom_xpos[g]).max() < TOL
        assert np.abs(Tg[i, :3, :3] - d.geom_xmat[g].reshape(3, 3)).max() < TOL
        assert np.allclose(shadow.primitives.sizes[i, :2], m.geom_size[g, :2])
    for mesh in shadow.visual_meshes:
        g = m.geom(mesh.name).id
        mid = m.geom_dataid[g]
        v0, nv = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
        ref = m.mesh_vert[v0 : v0 + nv] @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
        Tl = T[0, mesh.link].numpy()
        ours = mesh.vertices @ Tl[:3, :3].T + Tl[:3, 3]
        assert np.abs(ours - ref).max() < TOL


def test_shadow_collision_primitives(shadow: HandModel) -> None:
    names = set(shadow.primitives.names)
    assert {"V_thbase", "V_thhub", "C_wrist", "C_forearm1"}.isdisjoint(names)
    assert {"C_palm0", "C_palm1", "C_lfmetacarpal", "C_thdistal"} <= names
    types = {n: PRIMITIVE_TYPES[t] for n, t in zip(shadow.primitives.names, shadow.primitives.types, strict=True)}
    assert types["C_palm0"] == "box" and types["C_lfmetacarpal"] == "box"
    assert sum(t == "capsule" for t in types.values()) == 15
    assert all(shadow.link_names[l] != "wrist" for l in shadow.primitives.links)
    assert len(shadow.visual_meshes) == 21
    assert all(len(m.faces) > 0 for m in shadow.visual_meshes)


def test_palm_frame_convention(shadow: HandModel) -> None:
    """+z along the fingers, the fingers flex towards -y, the thumb on +x."""
    eye = torch.eye(3, dtype=torch.float64)[None]
    zero = torch.zeros(1, 3, dtype=torch.float64)
    q = torch.zeros(1, 22, dtype=torch.float64)
    tip = shadow.link_index("mfdistal")
    open_tip = shadow.forward(zero, eye, q)[0, tip, :3, 3]
    assert open_tip[2] > 0.15 and abs(open_tip[0]) < 0.02
    q[0, shadow.joint_index("MFJ2")] = 1.2
    bent_tip = shadow.forward(zero, eye, q)[0, tip, :3, 3]
    assert bent_tip[1] < -0.03
    thumb = shadow.forward(zero, eye, torch.zeros(1, 22, dtype=torch.float64))[0, shadow.link_index("thdistal"), :3, 3]
    assert thumb[0] > 0.05


def test_fk_gradcheck(shadow: HandModel, rng: np.random.Generator) -> None:
    pos = torch.tensor(rng.normal(size=(2, 3)), requires_grad=True)
    rot = torch.tensor(np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(2)]), requires_grad=True)
    q = torch.tensor(rng.uniform(-0.5, 0.5, (2, 22)), requires_grad=True)
    assert torch.autograd.gradcheck(lambda p, r, j: shadow.forward(p, r, j), (pos, rot, q))


def test_fk_dtype_and_shape_checks(shadow: HandModel) -> None:
    T = shadow.forward(torch.zeros(3, 3), torch.eye(3).expand(3, 3, 3), torch.zeros(3, 22))
    assert T.shape == (3, 23, 4, 4) and T.dtype == torch.float32
    with pytest.raises(ValueError):
        shadow.forward(torch.zeros(3, 3), torch.eye(3).expand(3, 3, 3), torch.zeros(3, 21))
    with pytest.raises(ValueError):
        shadow.forward(torch.zeros(2, 3), torch.eye(3).expand(3, 3, 3), torch.zeros(3, 22))


def test_fk_timing(shadow: HandModel) -> None:
    """B = 16 forward + backward stays in the millisecond range (loose bound for shared CI)."""
    B = 16
    pos = torch.zeros(B, 3, requires_grad=True)
    rot = torch.eye(3).repeat(B, 1, 1).requires_grad_()
    q = torch.zeros(B, 22, requires_grad=True)
    for _ in range(3):
        shadow.forward(pos, rot, q).sum().backward()
    start = time.perf_counter()
    for _ in range(20):
        shadow.forward(pos, rot, q).sum().backward()
    assert (time.perf_counter() - start) / 20 < 0.05


def test_default_mjcf_is_found_in_the_installed_package(shadow: HandModel) -> None:
    path = Path(shadow.source)
    assert path.name == "adroit_relocate.xml" and "gymnasium_robotics" in str(path)


# ----------------------------------------------------------------------------- other hands


def test_gripper_structure(gripper: HandModel) -> None:
    assert gripper.name == "gripper"
    assert gripper.link_names == ("base", "left", "right", "left_tip")
    assert gripper.joint_names == ("left_slide", "left_tip_hinge", "left_tip_twist", "right_slide")
    assert [j.type for j in gripper.joints] == ["slide", "hinge", "hinge", "slide"]
    assert gripper.joints[1].reference == pytest.approx(0.2)
    assert gripper.locked_joint_names == ("base_roll",)
    assert len(gripper.couplings) == 1
    c = gripper.couplings[0]
    assert (c.joint, c.source, c.tendon) == ("right_slide", "left_slide", "couple")
    assert c.coef == pytest.approx(1.0) and c.tolerance == pytest.approx(1e-4)
    kinds = dict(zip(gripper.primitives.names, (PRIMITIVE_TYPES[t] for t in gripper.primitives.types), strict=True))
    assert kinds == {
        "base_box": "box", "left_pad": "box", "left_tip_cap": "capsule",
        "right_pad": "capsule", "right_ell": "ellipsoid", "right_cyl": "cylinder",
    }
    assert "mount_geom" not in kinds
    assert [m.name for m in gripper.visual_meshes] == ["base_vis"]


def test_gripper_fk_matches_mujoco(gripper: HandModel, rng: np.random.Generator) -> None:
    pos_err, rot_err = compare_fk(gripper, rng, n=32)
    assert pos_err < TOL
    assert rot_err < TOL


def test_gripper_primitives_match_mujoco(gripper: HandModel, rng: np.random.Generator) -> None:
    m = gripper.mj_model
    d, pos, rot = mujoco_reference(gripper, random_states(gripper, rng, 1)[0])
    q = torch.tensor(joint_vector(gripper, d))[None]
    Tg = gripper.posed_primitives(gripper.forward(torch.tensor(pos)[None], torch.tensor(rot)[None], q))
    for i, name in enumerate(gripper.primitives.names):
        g = m.geom(name).id
        assert np.abs(Tg.T_world_geom[0, i, :3, 3].numpy() - d.geom_xpos[g]).max() < TOL
        assert np.abs(Tg.T_world_geom[0, i, :3, :3].numpy() - d.geom_xmat[g].reshape(3, 3)).max() < TOL


def test_unknown_root_body(gripper_path: Path) -> None:
    with pytest.raises(InputError) as err:
        HandModel.from_mjcf(gripper_path, root_body="wrist")
    assert err.value.source == str(gripper_path)
    assert "wrist" in err.value.problem


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        HandModel.from_mjcf(tmp_path / "missing.xml", root_body="palm")
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body name='a'><geom size='x'/></body></worldbody></mujoco>")
    with pytest.raises(InputError, match="mujoco cannot compile"):
        HandModel.from_mjcf(broken, root_body="a")


def test_unsupported_joint_below_root(tmp_path: Path) -> None:
    path = tmp_path / "ball.xml"
    path.write_text(
        "<mujoco><worldbody><body name='root'><geom size='0.01'/>"
        "<body name='child'><joint name='ball' type='ball'/><geom size='0.01'/></body>"
        "</body></worldbody></mujoco>"
    )
    with pytest.raises(InputError, match="ball joint"):
        HandModel.from_mjcf(path, root_body="root")


def test_locked_joint_must_be_above_root(gripper_path: Path) -> None:
    with pytest.raises(InputError, match="not above the root"):
        HandModel.from_mjcf(gripper_path, root_body="base", locked_joints=("left_slide",))
    with pytest.raises(InputError, match="does not exist"):
        HandModel.from_mjcf(gripper_path, root_body="base", locked_joints=("nope",))


def test_keypoints_lie_inside_their_primitives(shadow: HandModel, gripper: HandModel) -> None:
    from sparsedff.hand.penetration import signed_distance

    for hand in (shadow, gripper):
        T = hand.forward(torch.zeros(1, 3, dtype=torch.float64), torch.eye(3, dtype=torch.float64)[None],
                         torch.tensor(hand.default_q())[None])
        kp = hand.keypoints_world(T)
        sdf = signed_distance(kp[0], hand.posed_primitives(T))[0]
        own = torch.tensor(hand.keypoints.links)[:, None] == torch.tensor(hand.primitives.links)[None, :]
        inside = torch.where(own, sdf, torch.full_like(sdf, np.inf)).min(dim=1).values
        assert (inside <= 1e-9).all()


def test_docs_contain_the_generated_tables(shadow: HandModel) -> None:
    from sparsedff.hand.describe import describe_markdown

    docs = Path(__file__).resolve().parents[2] / "docs" / "hand.md"
    assert describe_markdown(shadow) in docs.read_text(encoding="utf-8")
