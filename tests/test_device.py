"""``--device``: its spelling and resolution (sparsedff.device), and the library's device path
run on the CPU: the brute-force neighbour search that a GPU field uses gives the fields and the
optimiser the tree's results, and ``device="cpu"`` is today's path bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sparsedff.device import check_device_spec, is_cpu, resolve_device
from sparsedff.errors import InputError
from sparsedff.field.fast_query import FastFieldQuery
from sparsedff.field.field import FeatureField


@pytest.mark.parametrize("spec", ["auto", "cpu", "cuda", "cuda:0", "cuda:12"])
def test_the_spellings(spec: str) -> None:
    assert check_device_spec(spec) == spec


@pytest.mark.parametrize("spec", ["gpu", "CUDA", "cuda:", "cuda:-1", "cpu:0", "mps", "", " cpu"])
def test_other_spellings_are_one_error_naming_the_flag(spec: str) -> None:
    with pytest.raises(ValueError, match="auto, cpu, cuda or cuda:N"):
        check_device_spec(spec)
    with pytest.raises(InputError, match="^--device: must be auto, cpu, cuda or cuda:N") as info:
        resolve_device(spec)
    assert info.value.source == "--device"


def test_auto_is_cuda_only_where_torch_sees_a_gpu(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu") and resolve_device(None) == torch.device("cpu")
    assert resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(InputError, match="--device: cuda:0: torch sees no CUDA device"):
        resolve_device("cuda:0")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert resolve_device("auto") == torch.device("cuda")
    assert resolve_device("cuda:1") == torch.device("cuda:1")
    assert resolve_device(torch.device("cuda", 0)) == torch.device("cuda:0")
    with pytest.raises(InputError, match=r"cuda:2: torch sees 2 CUDA devices \(0 to 1\)"):
        resolve_device("cuda:2")
    assert is_cpu(torch.device("cpu")) and is_cpu("cpu") and is_cpu(None) and not is_cpu(torch.device("cuda:0"))


def _fields(rng: np.random.Generator, n: int = 3000, c: int = 16) -> tuple[FeatureField, FeatureField]:
    points = np.array([0.5, 0.1, 0.8]) + rng.uniform(-0.08, 0.08, size=(n, 3))
    features = rng.normal(size=(n, c)).astype(np.float32)
    return FeatureField(points, features), FeatureField(points, features, search="brute")


def test_a_brute_force_field_is_the_tree_field(rng: np.random.Generator) -> None:
    """Values, far flags, gradients, distances and neighbours: equal bit for bit (the same
    neighbours in the same order; random points have no ties)."""
    tree, brute = _fields(rng)
    assert tree.search == "tree" and brute.search == "brute" and brute.device == torch.device("cpu")
    q = torch.as_tensor(np.array([0.5, 0.1, 0.8]) + rng.uniform(-0.2, 0.2, size=(4, 50, 3)), dtype=torch.float32)
    outs = []
    for field in (tree, brute):
        x = q.clone().requires_grad_(True)
        f, far = field.query(x)
        (f * torch.linspace(-1, 1, f.shape[-1])).sum().backward()
        d = field.nearest_distance(q)
        outs.append((f.detach(), far, x.grad, d, field.neighbors(q.numpy())))
    assert bool(outs[0][1].any()) and not bool(outs[0][1].all())  # both near and far queries
    for a, b in zip(*outs, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_the_fast_query_of_a_brute_force_field_searches_every_call(rng: np.random.Generator) -> None:
    tree, brute = _fields(rng)
    q = torch.as_tensor(np.array([0.5, 0.1, 0.8]) + rng.uniform(-0.1, 0.1, size=(2, 40, 3)), dtype=torch.float32)
    fast_tree, fast_brute = FastFieldQuery(tree, candidates=32), FastFieldQuery(brute, candidates=32)
    assert fast_tree.candidates == 32 and fast_brute.candidates is None  # no neighbour reuse without a tree
    f_src = torch.as_tensor(rng.normal(size=(40, 16)), dtype=torch.float32)
    for fast in (fast_tree, fast_brute):
        fast.result = fast.feature_energy(f_src, q, sampled=True)
    for a, b in zip(fast_tree.result, fast_brute.result, strict=True):
        assert torch.equal(a, b)


def test_a_tree_search_is_refused_off_the_cpu(rng: np.random.Generator) -> None:
    points = rng.normal(size=(10, 3))
    with pytest.raises(ValueError, match="kd-tree search runs on the CPU"):
        FeatureField(points, np.zeros((10, 2)), search="tree", device="cuda:0")
    with pytest.raises(ValueError, match="search must be"):
        FeatureField(points, np.zeros((10, 2)), search="ball")  # type: ignore[arg-type]


def test_a_benchmark_run_records_its_device() -> None:
    from pydantic import ValidationError

    from sparsedff.bench.run_config import RunSettings

    assert RunSettings().device == "cpu" and RunSettings(device="cuda:1").device == "cuda:1"
    with pytest.raises(ValidationError, match="auto, cpu, cuda or cuda:N"):
        RunSettings(device="gpu")
