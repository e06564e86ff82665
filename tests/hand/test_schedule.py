"""The optimiser's schedule (sparsedff.hand.schedule): Adam against torch's, the cosine decay
and successive halving's steps and survivors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sparsedff.hand.schedule import Adam, better_half, halving_steps, lr_factor


def test_adam_matches_torch(rng: np.random.Generator) -> None:
    target = torch.tensor(rng.normal(size=(5, 3)), dtype=torch.float32)
    a = torch.zeros(5, 3, requires_grad=True)
    b = torch.zeros(5, 3, requires_grad=True)
    ours = Adam((a,), (0.05,))
    ref = torch.optim.Adam([b], lr=0.05)
    for _ in range(20):
        ours.zero_grad()
        ref.zero_grad()
        ((a - target) ** 3).abs().sum().backward()
        ((b - target) ** 3).abs().sum().backward()
        ours.step()
        ref.step()
    assert torch.allclose(a, b, atol=1e-6)
    ours.keep(torch.tensor([1, 3]))
    assert ours.params[0].shape == (2, 3) and ours.m[0].shape == (2, 3)


def test_lr_factor_decays_from_one_to_the_final_fraction() -> None:
    assert lr_factor(0, 300, 0.1) == 1.0 and lr_factor(299, 300, 0.1) == pytest.approx(0.1)
    assert lr_factor(1, 3, 0.1) == pytest.approx(0.55)  # half way: cos(π/2) = 0
    assert lr_factor(0, 1, 0.1) == 1.0


def test_halving_steps_and_survivors() -> None:
    assert halving_steps((0.1, 0.2, 0.3, 0.5), 40) == {4, 8, 12, 20}
    assert halving_steps((0.01, 0.25), 40) == {10}  # 0.4 rounds to iteration 0: never
    assert halving_steps((), 40) == set()
    totals = np.array([3.0, 1.0, 2.0, 1.0, 5.0])
    assert better_half(totals).tolist() == [1, 2, 3]  # ⌈5/2⌉ = 3 lowest, ties by position, in order
    assert better_half(np.array([7.0])).tolist() == [0]
