"""Scoped control of PyTorch's intra-op thread count.

Small tensor operations (a shallow MLP on a few hundred rows) pay for every synchronisation of
the intra-op thread pool, and when another process occupies a core the pool's barrier waits
dominate. Measured on the 2-core development machine with
:func:`sparsedff.field.refine.time_train_steps` (one training step of φ and g, 256 pairs,
hidden 256, head 64, ms per step):

=====================================  ==========  ==========
configuration                          1 thread    2 threads
=====================================  ==========  ==========
C = 220, idle machine                  7.7–8.1     5.3–5.7
C = 768, idle machine                  16.3–17.6   10.1–11.3
C = 768 → 3072 → 768 (paper), idle     108–117     60–66
C = 220, another process on one core   8.9         69
C = 768, another process on one core   25          171
=====================================  ==========  ==========

Two threads win by about 1.5× on an idle machine and lose by 7–8× as soon as anything else
runs (parallel benchmark workers, tests); :class:`sparsedff.field.refine.RefineConfig` therefore
defaults to one thread.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


@contextmanager
def torch_threads(n: int | None) -> Iterator[int]:
    """Run the block with ``torch.set_num_threads(n)`` and restore the previous count after.

    Args:
        n: intra-op threads for the block (≥ 1), or ``None`` to leave the setting unchanged.

    Yields:
        The thread count in effect inside the block.
    """
    previous = torch.get_num_threads()
    if n is None:
        yield previous
        return
    if n < 1:
        raise ValueError(f"thread count must be at least 1, got {n}")
    torch.set_num_threads(n)
    try:
        yield n
    finally:
        torch.set_num_threads(previous)
