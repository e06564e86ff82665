"""Nearest neighbour in feature space: the matching step of dense correspondence
(:func:`sparsedff.pipeline.correspond`), also used by the benchmarks' matching and metrics.

Depends on NumPy and torch only (no simulator, no hand model), so evaluation code can use it
without MuJoCo.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    import torch


def nearest_feature(
    queries: npt.NDArray[np.float32] | torch.Tensor, features: npt.NDArray[np.float32], block: int = 1024
) -> npt.NDArray[np.int64]:
    """(Q, C) queries, (N, C) features → (Q,) index of the feature nearest each query (L2).

    Queries given as a tensor are matched on its device (the features are copied there)."""
    import torch

    if isinstance(queries, torch.Tensor):
        qs = queries.detach().to(torch.float32)
    else:
        qs = torch.as_tensor(np.ascontiguousarray(queries, dtype=np.float32))
    f = torch.as_tensor(np.ascontiguousarray(features, dtype=np.float32), device=qs.device)
    f_sq = (f * f).sum(1)
    out = [torch.argmin(f_sq[None, :] - 2.0 * qs[s : s + block] @ f.T, dim=1) for s in range(0, len(qs), block)]
    return torch.cat(out).cpu().numpy().astype(np.int64) if out else np.zeros(0, np.int64)
