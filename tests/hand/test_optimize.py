"""The batched end-effector optimisation: rotations, the fast field, Adam, clamping, transfer."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from sparsedff.field.field import FeatureField
from sparsedff.hand.energy import GraspEnergy
from sparsedff.hand.init import InitConfig, InitialPoses, initial_poses
from sparsedff.hand.model import HandModel
from sparsedff.hand.optimize import (
    OptimizeConfig,
    free_joint_limits,
    optimize_grasp,
    query_points,
    source_features,
    subsample_points,
)
from sparsedff.hand.pose import HandPose
from sparsedff.hand.schedule import HALVING
from sparsedff.hand.surface import SurfaceSamplingConfig
from sparsedff.transforms import axis_angle_to_matrix_np, matrix_to_rotation_6d, rotation_6d_to_matrix

# ----------------------------------------------------------------------------- synthetic task

#: Box object (x, y, z extents, metres) standing on the table z = 0.
BOX = np.array([0.07, 0.05, 0.14])


def box_surface(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) points on the box's sides and lid (no bottom), object frame, area-uniform."""
    hx, hy, hz = BOX / 2
    faces = [  # (axis, sign) of the five visible faces
        (0, 1), (0, -1), (1, 1), (1, -1), (2, 1),
    ]
    area = np.array([BOX[(a + 1) % 3] * BOX[(a + 2) % 3] for a, _ in faces])
    counts = rng.multinomial(n, area / area.sum())
    parts = []
    for (axis, sign), m in zip(faces, counts, strict=True):
        p = rng.uniform(-1, 1, size=(m, 3)) * np.array([hx, hy, hz])
        p[:, axis] = sign * BOX[axis] / 2
        parts.append(p)
    return np.concatenate(parts) + np.array([0.0, 0.0, hz])


def object_features(x_obj: np.ndarray, C: int = 32, length: float = 0.03) -> np.ndarray:
    """A fixed smooth random function of object-frame coordinates (random Fourier features),
    so the features are pose-invariant."""
    r = np.random.default_rng(1234)
    W = r.normal(size=(3, C)) / length
    return np.cos(x_obj @ W + r.uniform(0, 2 * np.pi, C)).astype(np.float32)


def rigid(yaw: float, shift: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = axis_angle_to_matrix_np([0, 0, 1], yaw)
    T[:3, 3] = shift
    return T


def demo_in_object(hand: HandModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The demo grasp in the object frame: palm centre 5 cm from the +x face, palm normal
    towards the box, fingers up, mildly flexed (couplings applied)."""
    R = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    palm_centre = np.array([0.011, 0.0, 0.038])  # C_palm0 in the palm frame
    p = np.array([BOX[0] / 2 + 0.05, 0.0, 0.05]) - R @ palm_centre
    q = hand.default_q()
    flex = {"FFJ2": 0.5, "FFJ1": 0.4, "MFJ2": 0.5, "MFJ1": 0.4, "RFJ2": 0.5, "RFJ1": 0.4,
            "LFJ2": 0.5, "LFJ1": 0.4, "THJ4": 0.6, "THJ3": 0.3, "THJ1": 0.2}
    for name, value in flex.items():
        q[hand.joint_index(name)] = value
    return p, R, hand.expand(hand.reduce(torch.as_tensor(q))).numpy()


@dataclass
class Task:
    src: np.ndarray
    tgt: np.ndarray
    f_src_points: np.ndarray
    f_tgt_points: np.ndarray
    demo: HandPose
    truth: HandPose


def make_task(hand: HandModel, seed: int, n: int = 3000, noise: float = 0.05) -> Task:
    """Source: the box at pose A with the demo; target: the box at pose B (yaw 0–360°, ±8 cm);
    the truth is the demo moved with the box."""
    rng = np.random.default_rng(seed)
    xs, xt = box_surface(rng, n), box_surface(rng, n)
    TA = rigid(rng.uniform(0, 2 * np.pi), np.r_[rng.uniform(-0.08, 0.08, 2), 0.0])
    TB = rigid(rng.uniform(0, 2 * np.pi), np.r_[rng.uniform(-0.08, 0.08, 2), 0.0])
    p, R, q = demo_in_object(hand)

    def moved(T: np.ndarray) -> HandPose:
        return HandPose.from_arrays(hand, T[:3, :3] @ p + T[:3, 3], T[:3, :3] @ R, q)

    f_tgt = object_features(xt) + rng.normal(scale=noise, size=(n, 32)).astype(np.float32)
    return Task(
        src=xs @ TA[:3, :3].T + TA[:3, 3],
        tgt=xt @ TB[:3, :3].T + TB[:3, 3],
        f_src_points=object_features(xs),
        f_tgt_points=f_tgt,
        demo=moved(TA),
        truth=moved(TB),
    )


def pose_error(a: HandPose, b: HandPose) -> tuple[float, float]:
    """(metres, degrees) between two wrist poses."""
    dR = a.rotation.T @ b.rotation
    angle = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
    return float(np.linalg.norm(a.position - b.position)), float(angle)


def transfer(hand: HandModel, task: Task, cfg: OptimizeConfig, init_cfg: InitConfig):
    source = FeatureField(task.src, task.f_src_points)
    target = FeatureField(task.tgt, task.f_tgt_points)
    query = query_points(hand, cfg)
    f_src = source_features(hand, source, task.demo, query)
    init = initial_poses(
        hand, task.demo, cfg.restarts, src_points=task.src, tgt_points=task.tgt,
        src_features=task.f_src_points, tgt_features=task.f_tgt_points, config=init_cfg,
    )
    return optimize_grasp(hand, target, f_src, query, task.tgt, init.poses, cfg), init


# ----------------------------------------------------------------------------- limits


def test_free_joint_limits_keep_couplings_and_limits(shadow: HandModel, rng: np.random.Generator) -> None:
    lo, hi = free_joint_limits(shadow)
    j1 = shadow.free_joint_names.index("FFJ1")
    ffj0_upper = shadow.joint_limits[shadow.joint_index("FFJ0"), 1]
    assert np.isclose(hi[j1], ffj0_upper / 1.141844, atol=1e-5)  # FFJ0 = 1.1418·FFJ1 ≤ its upper limit
    q_free = torch.tensor(rng.uniform(-3, 3, size=(200, len(lo))))
    q = shadow.expand(torch.clamp(q_free, torch.tensor(lo), torch.tensor(hi))).numpy()
    assert np.all(q >= shadow.joint_limits[:, 0] - 1e-12) and np.all(q <= shadow.joint_limits[:, 1] + 1e-12)
    assert np.abs(shadow.coupling_residual(torch.as_tensor(q)).numpy()).max() < 1e-12


def test_subsample_points(rng: np.random.Generator) -> None:
    x = rng.normal(size=(5000, 3))
    a, b = subsample_points(x, 2048, 1), subsample_points(x, 2048, 1)
    assert a.shape == (2048, 3) and np.array_equal(a, b)
    assert subsample_points(x[:100], 2048, 1).shape == (100, 3)


# ----------------------------------------------------------------------------- optimisation


@pytest.fixture(scope="module")
def small_problem(shadow: HandModel):
    """A target field, demo features and 4 restarts, one with joints far out of range."""
    task = make_task(shadow, 11)
    cfg = OptimizeConfig(restarts=4, iterations=40, surface=SurfaceSamplingConfig(num_points=200), halve_at=(), threads=1)
    query = query_points(shadow, cfg)
    f_src = source_features(shadow, FeatureField(task.src, task.f_src_points), task.demo, query)
    target = FeatureField(task.tgt, task.f_tgt_points)
    init = initial_poses(shadow, task.demo, 4, src_points=task.src, tgt_points=task.tgt,
                         config=InitConfig(feature_guided=False)).poses
    q = init.q.copy()
    q[:, shadow.joint_index("FFJ1")] = 1.55  # FFJ0 = 1.77 > π/2: the coupled joint is out of range
    q[:, shadow.joint_index("FFJ0")] = 1.1418438 * 1.55
    q[:, shadow.joint_index("THJ2")] = 0.9  # above 0.262
    init = InitialPoses(init.positions, init.rotations, q, init.labels)
    return task, cfg, query, f_src, target, init


def test_optimize_respects_couplings_limits_and_reports_clamping(shadow: HandModel, small_problem) -> None:
    task, cfg, query, f_src, target, init = small_problem
    calls: list[tuple[int, int]] = []
    result = optimize_grasp(shadow, target, f_src, query, task.tgt, init,
                            cfg.model_copy(update={"lr_joints": 1e-4}),
                            progress=lambda done, total: calls.append((done, total)))
    assert calls == [(i + 1, 40) for i in range(40)]
    q = result.final.q
    assert np.all(q >= shadow.joint_limits[:, 0]) and np.all(q <= shadow.joint_limits[:, 1])
    assert np.abs(shadow.coupling_residual(torch.as_tensor(q)).numpy()).max() < 1e-12
    assert {"FFJ1", "FFJ0", "THJ2"} <= set(result.clamped)
    before, after = result.clamped["THJ2"]
    upper = shadow.joint_limits[shadow.joint_index("THJ2"), 1]
    assert before > upper and after == upper
    assert result.clamp_max.shape == (4,) and np.all(result.clamp_max > 0.5)
    pose = result.pose
    assert set(pose.joints) == set(shadow.joint_names) and len(pose.joints) == 22
    _, warnings = pose.validate(shadow)
    assert warnings == []
    assert np.isclose(np.linalg.norm(pose.quaternion_wxyz), 1.0)
    assert pose.energy == result.energy and pose.restarts == pytest.approx(list(result.restart_totals))
    assert pose.iterations == 40 and "optimize" in pose.timing_s
    unclamped = optimize_grasp(shadow, target, f_src, query, task.tgt, init,
                               cfg.model_copy(update={"clamp": False, "iterations": 2}))
    assert unclamped.clamped == {} and np.all(unclamped.clamp_max == 0)
    assert unclamped.energy["joint_limits"] > 0


def test_energy_decreases_best_selected_and_deterministic(shadow: HandModel, small_problem) -> None:
    task, cfg, query, f_src, target, init = small_problem
    a = optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg)
    assert a.history.shape == (40, 4)
    assert np.all(a.history[-1] < a.history[0])
    assert np.all(np.diff(a.history.mean(1)[::10]) < 0)
    totals = a.restart_totals
    assert a.best_index == int(np.argmin(totals)) and a.energy["total"] == pytest.approx(totals.min())
    terms = a.restart_energies
    w = cfg.weights
    recomposed = (terms["feature"] + w.penetration * terms["penetration"]
                  + w.self_penetration * terms["self_penetration"] + w.joint_limits * terms["joint_limits"])
    assert np.allclose(recomposed, totals)
    assert np.allclose(a.pose.position, a.final.positions[a.best_index])
    b = optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg)
    assert np.array_equal(a.history, b.history)
    assert np.array_equal(a.pose.position, b.pose.position) and a.pose.joints == b.pose.joints
    traj = a.trajectory
    assert traj is not None and list(traj.iterations) == [0, 10, 20, 30, 40]
    assert np.allclose(traj.positions[0], init.positions[a.best_index], atol=1e-6)
    assert np.isnan(traj.total[-1]) and traj.total[0] == pytest.approx(a.history[0, a.best_index])


def test_the_result_does_not_depend_on_the_thread_count(shadow: HandModel, monkeypatch) -> None:
    """The premise of choosing the count per iteration by timing (AdaptiveThreads): one thread,
    two, and a switch at every iteration give the same poses and energies bit for bit, on a
    problem large enough for torch's and pykdtree's parallel paths (16 restarts, Q = 500,
    8000 object points, successive halving)."""
    from sparsedff.field.threads import AdaptiveThreads

    task = make_task(shadow, 5, n=8000)
    cfg = OptimizeConfig(iterations=60, max_penetration_points=4096)
    query = query_points(shadow, cfg)
    f_src = source_features(shadow, FeatureField(task.src, task.f_src_points), task.demo, query)
    target = FeatureField(task.tgt, task.f_tgt_points)
    init = initial_poses(shadow, task.demo, cfg.restarts, src_points=task.src, tgt_points=task.tgt,
                         config=InitConfig(feature_guided=False)).poses

    def run(threads: int | None):
        return optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg.model_copy(update={"threads": threads}))

    one, two = run(1), run(2)
    monkeypatch.setattr(AdaptiveThreads, "_choose", lambda self: 1 + sum(self.steps.values()) % 2)
    switching = run(None)
    assert one.thread_steps == {1: 60} and two.thread_steps == {2: 60} and switching.thread_steps == {1: 30, 2: 30}
    for other in (two, switching):
        assert np.array_equal(other.history, one.history, equal_nan=True)  # nan: stopped restarts
        assert np.array_equal(other.final.positions, one.final.positions)
        assert np.array_equal(other.final.q, one.final.q)
        assert np.array_equal(other.restart_totals, one.restart_totals)


def test_the_optimiser_evaluates_the_grasp_energy(shadow: HandModel, small_problem) -> None:
    """The totals and terms the optimiser records are GraspEnergy's, bit for bit: at the start
    (float32, the penetration subset, rescaled) and at the end (``exact``: float64, every point)."""
    from sparsedff.field.threads import kdtree_threads
    from sparsedff.field.threads import torch_threads
    from sparsedff.hand.energy import EnergyWeights
    from sparsedff.hand.optimize import source_distances

    task, cfg, query, f_src, target, init = small_problem
    d_src = source_distances(shadow, FeatureField(task.src, task.f_src_points), task.demo, query)
    prior = task.demo.to_arrays(shadow)[2]
    cfg = cfg.model_copy(update={"weights": EnergyWeights(joint_prior=0.5), "record_terms": True, "iterations": 3})
    result = optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg, d_src=d_src, q_prior=prior)
    q_prior = shadow.reduce(torch.as_tensor(prior, dtype=torch.float64)[None])[0].to(torch.float32)
    energy = GraspEnergy(shadow, target, f_src, query, cfg.weights, d_src=d_src, q_prior=q_prior)
    subset = subsample_points(task.tgt, cfg.max_penetration_points, cfg.seed)
    t = torch.as_tensor(init.positions, dtype=torch.float32).requires_grad_()
    r6 = matrix_to_rotation_6d(torch.as_tensor(init.rotations, dtype=torch.float32)).requires_grad_()
    qf = shadow.reduce(torch.as_tensor(init.q, dtype=torch.float32)).requires_grad_()
    with torch_threads(result.threads), kdtree_threads(result.threads):
        start = energy.terms(t, rotation_6d_to_matrix(r6), shadow.expand(qf), torch.as_tensor(subset, dtype=torch.float32),
                             len(task.tgt) / len(subset))
        end = energy.exact().terms(*(torch.as_tensor(a) for a in (result.final.positions, result.final.rotations,
                                                                   result.final.q)), torch.as_tensor(task.tgt))
    assert set(result.term_history) == set(energy.term_names) and len(energy.term_names) == 6
    assert np.array_equal(result.history[0], start.total(cfg.weights).detach().double().numpy())
    for name in energy.term_names:
        assert np.array_equal(result.term_history[name][0], getattr(start, name).detach().double().numpy()), name
        assert np.array_equal(result.restart_energies[name], getattr(end, name).numpy()), name
    assert np.array_equal(result.restart_energies["total"], end.total(cfg.weights).numpy())


def test_halve_at_is_also_read_as_prune_at() -> None:
    """Results written before the rename record ``config.optimize.prune_at``; it still loads."""
    old = OptimizeConfig.model_validate({"prune_at": [0.25, 0.5], "restarts": 4})
    assert old.halve_at == (0.25, 0.5) and old == OptimizeConfig(halve_at=(0.25, 0.5), restarts=4)
    dumped = old.model_dump(mode="json")
    assert dumped["halve_at"] == [0.25, 0.5] and "prune_at" not in dumped
    assert OptimizeConfig.model_validate(dumped) == old


def test_successive_halving(shadow: HandModel, small_problem) -> None:
    task, cfg, query, f_src, target, init = small_problem
    r = optimize_grasp(shadow, target, f_src, query, task.tgt, init,
                       cfg.model_copy(update={"halve_at": (0.25, 0.5)}))
    assert sorted(r.restart_iterations.tolist()) == [10, 10, 20, 40]
    running = np.isfinite(r.history).sum(1)
    assert running[0] == 4 and running[10] == 2 and running[20] == 1
    assert r.best_index == int(np.flatnonzero(r.restart_iterations == 40)[0]) and r.restart_totals.shape == (4,)
    stopped = int(np.flatnonzero(r.restart_iterations == 10)[0])
    assert np.isnan(r.history[10:, stopped]).all() and np.isfinite(r.history[:10, stopped]).all()


def test_default_halves_the_restarts_down_to_one(shadow: HandModel, small_problem) -> None:
    task, _, query, f_src, target, init = small_problem
    cfg = OptimizeConfig(restarts=4, iterations=40, surface=SurfaceSamplingConfig(num_points=200))
    assert cfg.halve_at == HALVING
    r = optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg)
    assert sorted(r.restart_iterations.tolist()) == [4, 4, 8, 40]  # 4 → 2 at 10 %, → 1 at 20 %
    assert r.restart_iterations[r.best_index] == 40


@pytest.mark.parametrize("halve_by", ["estimate", "exact"])
def test_halving_ranks_by_the_chosen_energy(shadow: HandModel, small_problem, halve_by: str) -> None:
    """The restarts stopped at a halving are the worse half by the iteration's own estimate or by
    the exact, clamped energy of the final choice. Without the learning-rate decay, a run of half
    the iterations ends where the halving looks at them: its ``restart_totals`` are the exact
    totals there and its last ``history`` row is the estimate one step before."""
    task, cfg, query, f_src, target, init = small_problem
    flat = cfg.model_copy(update={"lr_final_factor": 1.0})
    half = optimize_grasp(shadow, target, f_src, query, task.tgt, init, flat.model_copy(update={"iterations": 20}))
    halved = optimize_grasp(shadow, target, f_src, query, task.tgt, init,
                            flat.model_copy(update={"halve_at": (0.5,), "halve_by": halve_by}))
    kept = np.flatnonzero(halved.restart_iterations == 40)
    ranking = half.restart_totals if halve_by == "exact" else half.history[-1]
    assert sorted(kept.tolist()) == sorted(np.argsort(ranking, kind="stable")[:2].tolist())
    stopped = np.flatnonzero(halved.restart_iterations == 20)
    np.testing.assert_allclose(halved.restart_totals[stopped], half.restart_totals[stopped], rtol=1e-12)


def test_exact_halving_evaluates_what_the_final_choice_does(shadow: HandModel, small_problem, monkeypatch) -> None:
    """``halve_by="exact"`` ranks by :func:`_exact_totals`, which at the halving gives the totals
    the final evaluation gives for the same poses (a spy hands the ranking the negated values,
    so the survivors are then the exact worse half)."""
    import sparsedff.hand.optimize as opt

    task, cfg, query, f_src, target, init = small_problem
    flat = cfg.model_copy(update={"lr_final_factor": 1.0})
    half = optimize_grasp(shadow, target, f_src, query, task.tgt, init, flat.model_copy(update={"iterations": 20}))
    seen: list[np.ndarray] = []
    exact_totals = opt._exact_totals

    def spy(*args, **kwargs):
        seen.append(exact_totals(*args, **kwargs))
        return -seen[-1]

    monkeypatch.setattr(opt, "_exact_totals", spy)
    halved = optimize_grasp(shadow, target, f_src, query, task.tgt, init,
                            flat.model_copy(update={"halve_at": (0.5,), "halve_by": "exact"}))
    assert len(seen) == 1
    np.testing.assert_allclose(seen[0], half.restart_totals, rtol=1e-12)
    kept = np.flatnonzero(halved.restart_iterations == 40)
    assert sorted(kept.tolist()) == sorted(np.argsort(half.restart_totals)[2:].tolist())


def test_restarts_are_independent_so_halving_keeps_the_survivors_results(shadow: HandModel, small_problem) -> None:
    """Every term is per batch element: a restart's trajectory is the same, bit for bit, in any
    batch (alone, with others, or after the others stopped), so successive halving returns the
    full run's pose whenever the full run's best restart survives (scripts/halving_study.py)."""
    task, cfg, query, f_src, target, init = small_problem
    full = optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg)
    pick = [2, 0]
    sub = InitialPoses(init.positions[pick], init.rotations[pick], init.q[pick], tuple(init.labels[i] for i in pick))
    alone = optimize_grasp(shadow, target, f_src, query, task.tgt, sub, cfg.model_copy(update={"restarts": 2}))
    assert np.array_equal(alone.final.positions, full.final.positions[pick])
    assert np.array_equal(alone.final.rotations, full.final.rotations[pick])
    assert np.array_equal(alone.final.q, full.final.q[pick])
    assert np.array_equal(alone.history, full.history[:, pick])
    halved = optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg.model_copy(update={"halve_at": (0.25, 0.5)}))
    survivor = int(np.flatnonzero(halved.restart_iterations == cfg.iterations)[0])
    assert np.array_equal(halved.final.positions[survivor], full.final.positions[survivor])
    assert np.array_equal(halved.final.q[survivor], full.final.q[survivor])
    assert np.array_equal(halved.history[:, survivor], full.history[:, survivor])


def test_optimize_rejects_bad_inputs(shadow: HandModel, small_problem) -> None:
    task, cfg, query, f_src, target, init = small_problem
    with pytest.raises(ValueError, match="restarts"):
        optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg.model_copy(update={"restarts": 5}))
    with pytest.raises(ValueError, match="f_src"):
        optimize_grasp(shadow, target, f_src[:10], query, task.tgt, init, cfg)
    with pytest.raises(ValueError):
        OptimizeConfig(halve_at=(1.5,))


# ----------------------------------------------------------------------------- transfer


@pytest.mark.parametrize("seed", [0, 1])
def test_synthetic_transfer_recovers_the_grasp(shadow: HandModel, seed: int) -> None:
    """The demo moved with the object is found again on the target field (feature-guided init)."""
    task = make_task(shadow, seed)
    cfg = OptimizeConfig(restarts=8, iterations=150)
    result, init = transfer(shadow, task, cfg, InitConfig())
    assert init.used_guess and init.guess is not None and init.guess.inlier_fraction > 0.5
    guess_dp, guess_da = pose_error(init.guess.pose, task.truth)
    assert guess_dp < 0.01 and guess_da < 5
    dp, da = pose_error(result.pose, task.truth)
    assert dp < 0.02 and da < 15
    assert result.energy["feature"] < 0.1


def test_reproduces_the_stored_reference(shadow: HandModel, small_problem) -> None:
    """The small problem's result as the code before the speed-ups computed it
    (``data/optimize_reference.json``): every restart's final pose, energy and history, with
    ``gradient="autograd"`` (the default ``"chain"`` computes the same gradient with other
    rounding: ``test_the_chain_gradient_is_autograds``).

    The optimisation is chaotic (a 1e-8 m change of the start moves the best pose of the
    300-iteration benchmark by 3e-5 m, docs/profile-optimize.md), so only arithmetic that is
    unchanged to the bit reproduces it; the tolerances are the ones promised for the pose."""
    task, cfg, query, f_src, target, init = small_problem
    ref = json.loads((Path(__file__).parent / "data" / "optimize_reference.json").read_text())
    result = optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg.model_copy(update={"gradient": "autograd"}))
    assert result.best_index == ref["best_index"]
    np.testing.assert_allclose(result.final.positions, ref["positions"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(result.final.rotations, ref["rotations"], rtol=0, atol=1e-4)
    np.testing.assert_allclose(result.final.q, ref["q"], rtol=0, atol=1e-4)
    np.testing.assert_allclose(result.restart_totals, ref["restart_totals"], rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(result.history, ref["history"], rtol=1e-4, atol=1e-7)


def test_surface_distance_term_is_reported_and_pulls_a_hovering_hand_back(shadow: HandModel, small_problem) -> None:
    from sparsedff.hand.energy import EnergyWeights
    from sparsedff.hand.optimize import source_distances

    task, cfg, query, f_src, target, init = small_problem
    d_src = source_distances(shadow, FeatureField(task.src, task.f_src_points), task.demo, query)
    assert d_src.shape == (len(query),) and float(d_src.min()) >= 0
    off = optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg)
    assert "surface_distance" not in off.energy, "without d_src the paper's energy is optimised"
    on = optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg, d_src=d_src)
    w = cfg.weights
    e = on.energy
    assert e["total"] == pytest.approx(e["feature"] + w.penetration * e["penetration"] + w.self_penetration
                                       * e["self_penetration"] + w.joint_limits * e["joint_limits"]
                                       + w.surface_distance * e["surface_distance"], rel=1e-9)
    assert set(on.restart_energies) == set(e) and on.pose.energy == e
    zero = optimize_grasp(shadow, target, f_src, query, task.tgt, init,
                          cfg.model_copy(update={"weights": EnergyWeights(surface_distance=0.0)}), d_src=d_src)
    assert "surface_distance" not in zero.energy and zero.energy == off.energy
    with pytest.raises(ValueError, match="d_src"):
        optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg, d_src=d_src[:-1])


def test_joint_prior_keeps_the_demo_hand_shape_and_is_reported(shadow: HandModel, small_problem) -> None:
    """With the prior on (the demo's joints), the optimised joints stay nearer the demo's than
    without it; the term is reported and adds to the total; weight 0 is the energy without it."""
    from sparsedff.hand.energy import EnergyWeights

    task, cfg, query, f_src, target, init = small_problem
    prior = task.demo.to_arrays(shadow)[2]
    off = optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg, q_prior=prior)
    assert "joint_prior" not in off.energy, "the default weight leaves the term off"
    strong = cfg.model_copy(update={"weights": EnergyWeights(joint_prior=1.0), "lr_joints": 3e-2})
    on = optimize_grasp(shadow, target, f_src, query, task.tgt, init, strong, q_prior=prior)
    loose = optimize_grasp(shadow, target, f_src, query, task.tgt, init, strong.model_copy(update={"weights": EnergyWeights()}))
    e, w = on.energy, strong.weights
    assert e["total"] == pytest.approx(e["feature"] + w.penetration * e["penetration"] + w.self_penetration
                                       * e["self_penetration"] + w.joint_limits * e["joint_limits"]
                                       + w.joint_prior * e["joint_prior"], rel=1e-9)
    free = lambda q: shadow.reduce(torch.as_tensor(q)).numpy()  # noqa: E731
    near = np.abs(free(on.final.q) - free(prior[None])).mean()
    far = np.abs(free(loose.final.q) - free(prior[None])).mean()
    assert near < 0.5 * far, (near, far)


def test_the_chain_gradient_is_autograds(shadow: HandModel, small_problem) -> None:
    """``gradient="chain"`` (virtual work through the kinematic chain, the sampled feature
    gradient) differentiates the same energy as autograd through everything: equal gradients
    in float64, and on the small problem a run of each that ends in the same restart with
    the same energies up to the rounding's (chaotic) effect."""
    from sparsedff.hand.energy import EnergyWeights
    from sparsedff.hand.optimize import source_distances

    task, cfg, query, f_src, target, init = small_problem
    d_src = source_distances(shadow, FeatureField(task.src, task.f_src_points), task.demo, query)
    prior = torch.as_tensor(shadow.reduce(torch.as_tensor(task.demo.to_arrays(shadow)[2])), dtype=torch.float64)
    energy = GraspEnergy(shadow, target, f_src.double(), query, EnergyWeights(joint_prior=0.5), d_src=d_src.double(),
                         q_prior=prior)
    t = torch.as_tensor(init.positions, dtype=torch.float64).requires_grad_()
    R = torch.as_tensor(init.rotations, dtype=torch.float64).requires_grad_()
    closed = init.q.copy()
    closed[0] = shadow.joint_limits[:, 1]  # a fist: fingers on fingers (self-penetration)
    q = torch.as_tensor(closed, dtype=torch.float64).requires_grad_()
    points = torch.as_tensor(task.tgt, dtype=torch.float64)
    reference = energy.terms(t, R, q, points, 3.0)
    expected = torch.autograd.grad(reference.total(energy.weights).sum(), (t, R, q))
    terms, grads = energy.terms_and_gradient(t.detach(), R.detach(), q.detach(), points, 3.0)
    assert reference.penetration.max() > 0 and reference.self_penetration.max() > 0  # every term has a gradient
    assert reference.joint_limits.max() > 0 and len(energy.term_names) == 6
    for name in energy.term_names:
        assert torch.equal(getattr(terms, name), getattr(reference, name).detach()), name
    for got, want in zip(grads, expected, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-9, atol=1e-12)
    chain = optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg, d_src=d_src)
    autograd = optimize_grasp(shadow, target, f_src, query, task.tgt, init, cfg.model_copy(update={"gradient": "autograd"}),
                              d_src=d_src)
    assert chain.best_index == autograd.best_index
    np.testing.assert_allclose(chain.history, autograd.history, rtol=1e-3)
    np.testing.assert_allclose(chain.final.positions, autograd.final.positions, atol=1e-4)


def test_a_brute_force_target_field_gives_the_same_optimisation(shadow: HandModel, small_problem) -> None:
    """The device path's neighbour search (``FeatureField(search="brute")``, what a field on a
    GPU uses) run on the CPU: the same restarts, energies and picks as the kd-tree, bit for bit."""
    task, cfg, query, f_src, target, init = small_problem
    brute = FeatureField(task.tgt, task.f_tgt_points, search="brute")
    cfg = cfg.model_copy(update={"halve_at": (0.25, 0.5), "halve_by": "exact"})
    runs = [optimize_grasp(shadow, field, f_src, query, task.tgt, init, cfg) for field in (target, brute)]
    assert np.array_equal(runs[0].history, runs[1].history, equal_nan=True)
    assert np.array_equal(runs[0].final.positions, runs[1].final.positions)
    assert np.array_equal(runs[0].final.q, runs[1].final.q)
    assert runs[0].best_index == runs[1].best_index and runs[0].energy == runs[1].energy
