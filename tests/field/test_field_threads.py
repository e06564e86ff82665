"""torch_threads sets and restores PyTorch's intra-op thread count."""

from __future__ import annotations

import pytest
import torch

from sparsedff.field import torch_threads


def test_sets_and_restores():
    before = torch.get_num_threads()
    with torch_threads(1) as n:
        assert n == 1 and torch.get_num_threads() == 1
        with torch_threads(2):
            assert torch.get_num_threads() == 2
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


def test_restores_after_an_exception():
    before = torch.get_num_threads()
    with pytest.raises(RuntimeError), torch_threads(1):
        raise RuntimeError("boom")
    assert torch.get_num_threads() == before


def test_none_leaves_the_setting_and_bad_counts_fail():
    before = torch.get_num_threads()
    with torch_threads(None) as n:
        assert n == before == torch.get_num_threads()
    with pytest.raises(ValueError), torch_threads(0):
        pass
    assert torch.get_num_threads() == before
