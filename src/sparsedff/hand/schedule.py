"""The optimiser's schedule: its Adam, the cosine decay of the learning rates, and successive
halving of the restarts (:func:`~sparsedff.hand.optimize.optimize_grasp`).

* :class:`Adam` — the update of ``torch.optim.Adam`` (tested equal), with rows that can be
  dropped when restarts stop;
* :func:`lr_factor` — every learning rate is multiplied by a cosine decay from 1 at the first
  step to ``OptimizeConfig.lr_final_factor`` at the last;
* :func:`halving_steps`, :func:`better_half` — successive halving: at given fractions of the
  iterations the worse half of the running restarts (by total energy) stops. This changes
  which restart can win, not how any restart moves (the restarts are independent).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
import numpy.typing as npt
import torch

#: The default successive-halving schedule (``OptimizeConfig.halve_at``), chosen by
#: measurement (``scripts/halving_study.py``, docs/performance.md).
HALVING: tuple[float, ...] = (0.1, 0.2, 0.3, 0.5)


class Adam:
    """Adam over the running restarts' parameters, with rows that can be dropped.

    The update of ``torch.optim.Adam`` with its defaults (β = 0.9, 0.999, ε = 1e-8, no weight
    decay; tested equal), one learning rate per tensor. Written out because the moments must
    follow when restarts stop (:meth:`keep`), and because constructing a ``torch.optim``
    optimiser imports ``torch._dynamo`` (≈ 1.3 s on the first call in a process).

    Args:
        params: leaf tensors (B, ...) that require grad.
        lrs: base learning rate of each.
    """

    BETAS = (0.9, 0.999)
    EPS = 1e-8

    def __init__(self, params: tuple[torch.Tensor, ...], lrs: tuple[float, ...]) -> None:
        self.params = params
        self.lrs = lrs
        self.m = tuple(torch.zeros_like(p) for p in params)
        self.v = tuple(torch.zeros_like(p) for p in params)
        self.steps = 0

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, factor: float = 1.0) -> None:
        """One update with every learning rate multiplied by ``factor``."""
        b1, b2 = self.BETAS
        self.steps += 1
        c1 = 1.0 - b1**self.steps
        c2 = math.sqrt(1.0 - b2**self.steps)
        for p, m, v, lr in zip(self.params, self.m, self.v, self.lrs, strict=True):
            g = p.grad
            if g is None:
                continue
            m.mul_(b1).add_(g, alpha=1.0 - b1)
            v.mul_(b2).addcmul_(g, g, value=1.0 - b2)
            p.addcdiv_(m, (v.sqrt() / c2).add_(self.EPS), value=-lr * factor / c1)

    def keep(self, rows: torch.Tensor) -> None:
        """Keep only ``rows`` (int64 positions) of every parameter and moment."""
        self.params = tuple(
            p.detach().index_select(0, rows).clone().requires_grad_(True) for p in self.params
        )
        self.m = tuple(m.index_select(0, rows) for m in self.m)
        self.v = tuple(v.index_select(0, rows) for v in self.v)


def lr_factor(step: int, total: int, final: float) -> float:
    """Cosine decay from 1 at step 0 to ``final`` at step ``total − 1``."""
    if total <= 1:
        return 1.0
    return final + (1.0 - final) * 0.5 * (1.0 + math.cos(math.pi * step / (total - 1)))


def halving_steps(fractions: Iterable[float], iterations: int) -> set[int]:
    """The iterations (before whose step) the worse half stops: each fraction of
    ``iterations``, rounded; iteration 0 never."""
    return {int(round(f * iterations)) for f in fractions} - {0}


def better_half(totals: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
    """Positions of the ⌈n/2⌉ lowest of the n running restarts' ``totals`` (ties: the earlier
    restart), in increasing order."""
    return np.sort(np.argsort(totals, kind="stable")[: (totals.size + 1) // 2])
