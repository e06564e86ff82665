"""The CUDA path (``--device cuda``) against the CPU's, on a GPU only: every test here is marked
``cuda`` and skipped where torch sees no GPU (``scripts/gpu_check.py`` runs them with the
figures). Tolerances: poses within 1 mm and 1°, correspondence medians within 0.1 cm."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pykdtree.kdtree import KDTree

pytestmark = [pytest.mark.cuda, pytest.mark.skipif(not torch.cuda.is_available(), reason="torch sees no CUDA device")]

CUDA = torch.device("cuda")


def test_the_gpu_knn_is_the_kd_tree(rng: np.random.Generator) -> None:
    from sparsedff.field.knn import knn

    points = np.array([0.4, -0.2, 0.75]) + rng.uniform(-0.1, 0.1, size=(6000, 3))
    queries = np.array([0.4, -0.2, 0.75]) + rng.uniform(-0.15, 0.15, size=(8000, 3))
    _, idx_tree = KDTree(points).query(queries, k=8)
    d2, idx = knn(torch.as_tensor(points, device=CUDA), torch.as_tensor(queries), 8)
    assert idx.device.type == "cuda" and np.array_equal(idx.cpu().numpy(), idx_tree.astype(np.int64))


def test_a_field_on_the_gpu_gives_the_cpu_features_and_gradients(rng: np.random.Generator) -> None:
    from sparsedff.field.fast_query import FastFieldQuery
    from sparsedff.field.field import FeatureField

    points = np.array([0.5, 0.1, 0.8]) + rng.uniform(-0.08, 0.08, size=(5000, 3))
    features = rng.normal(size=(5000, 64)).astype(np.float32)
    q = torch.as_tensor(np.array([0.5, 0.1, 0.8]) + rng.uniform(-0.2, 0.2, size=(16, 500, 3)), dtype=torch.float32)
    f_src = torch.as_tensor(rng.normal(size=(500, 64)), dtype=torch.float32)
    out = {}
    for device in ("cpu", "cuda"):
        field = FeatureField(points, features, device=device)
        x = q.to(device).requires_grad_(True)
        energy, nearest = FastFieldQuery(field).feature_energy(f_src.to(device), x, sampled=True)
        energy.sum().backward()
        out[device] = (energy.detach().cpu(), nearest.detach().cpu(), x.grad.cpu())
    for a, b in zip(out["cpu"], out["cuda"], strict=True):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6)


def test_phi_trains_on_the_gpu_like_on_the_cpu(rng: np.random.Generator) -> None:
    from sparsedff.field.refine import RefineConfig, train_refiner

    n = 3000
    points = rng.uniform(0, 0.1, size=(n, 3))
    view = np.repeat(np.arange(3), n // 3)
    features = (np.c_[points, np.sin(40 * points)] @ rng.normal(size=(6, 64))).astype(np.float32)
    config = RefineConfig(iterations=200)
    cpu = train_refiner(features, points, view, config)
    gpu = train_refiner(features, points, view, config, device=CUDA)
    assert next(gpu.phi.parameters()).device.type == "cpu"  # handed back on the CPU
    np.testing.assert_allclose(gpu.losses[:20], cpu.losses[:20], rtol=1e-3)
    np.testing.assert_allclose(gpu.apply(features, device=CUDA), cpu.apply(features), atol=2e-2)


@pytest.fixture(scope="module")
def box_pair(tmp_path_factory):
    from sparsedff.hand.pose import read_pose
    from sparsedff.scene.io import read_scene
    from sparsedff.sim.demo_store import demo_path
    from sparsedff.sim.tabletop import SceneRequest, render_scene

    root = tmp_path_factory.mktemp("cuda")
    render_scene(SceneRequest(object="box1", width=320, height=240), root / "src")
    render_scene(SceneRequest(object="box1", yaw_deg=40.0, position=(0.03, -0.02, 0.0), width=320, height=240, seed=3),
                 root / "tgt")
    from sparsedff.sim.groundtruth import load_ground_truth

    motion = load_ground_truth(root / "tgt").world_from_object @ np.linalg.inv(load_ground_truth(root / "src").world_from_object)
    return read_scene(root / "src"), read_scene(root / "tgt"), read_pose(demo_path("box1"))[0], motion


def test_fit_and_transfer_on_the_gpu_agree_with_the_cpu(box_pair) -> None:
    """The same model (fitted on the CPU) transferred on both devices: the pose within 1 mm and
    1°; a model fitted on the GPU corresponds like the CPU's (medians within 0.1 cm)."""
    from scipy.spatial.transform import Rotation

    from sparsedff.grasp_transfer import transfer
    from sparsedff.pipeline import correspond, fit, scene_features

    source, target, demo, motion = box_pair
    model = fit(source, demo)
    a = transfer(model, target).pose
    b = transfer(model, target, device=CUDA).pose
    assert np.linalg.norm(a.position - b.position) < 1e-3
    rot = Rotation.from_quat(a.quaternion_wxyz, scalar_first=True).inv() * Rotation.from_quat(b.quaternion_wxyz, scalar_first=True)
    assert np.rad2deg(rot.magnitude()) < 1.0
    gpu_model = fit(source, demo, device=CUDA)
    queries = model.source.points[::25]
    truth = queries @ motion[:3, :3].T + motion[:3, 3]
    err = [np.median(np.linalg.norm(correspond(m, scene_features(m, target, device=d), queries, device=d) - truth, axis=1))
           for m, d in ((model, "cpu"), (gpu_model, CUDA))]
    assert abs(err[0] - err[1]) < 1e-3, err
