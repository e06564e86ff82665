"""Colours for features: a 3-component PCA fitted jointly on several clouds (so that equal
colours mean similar features across them), and a similarity colour map."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Colour of the pruned points in the field pictures and the field report, RGB in [0, 1].
PRUNED_RGB = (0.85, 0.1, 0.1)

#: Colours of the demo hand, the transferred hand, the restarts' end points and the best
#: restart's path in the pictures and the live view, RGB in [0, 1].
DEMO_RGB, RESULT_RGB, RESTART_RGB, PATH_RGB = (1.0, 0.55, 0.1), (0.15, 0.35, 0.95), (0.0, 0.0, 0.0), (0.5, 0.5, 0.5)

#: Rows used to fit the PCA (a deterministic subsample of the stacked features).
PCA_SAMPLE = 20000


def pca_colors(features: Sequence[npt.ArrayLike], percentile: float = 1.0, seed: int = 0) -> list[FloatArray]:
    """RGB in [0, 1] per point from the first three principal components of all feature sets
    together.

    Args:
        features: K arrays (N_k, C) with the same C.
        percentile: each component is scaled so that its ``percentile``-th and
            ``100 − percentile``-th values over all sets map to 0 and 1 (then clipped).
        seed: seed of the fitting subsample.

    Returns:
        K arrays (N_k, 3). The sign of each component is fixed (its largest loading positive),
        so colours do not flip between runs.
    """
    arrays = [np.asarray(f, dtype=np.float64) for f in features]
    if not arrays or any(a.ndim != 2 for a in arrays) or len({a.shape[1] for a in arrays}) != 1:
        raise ValueError("features must be 2-D arrays with the same number of channels")
    stacked = np.concatenate(arrays)
    if len(stacked) == 0:
        return [np.zeros((0, 3)) for _ in arrays]
    rng = np.random.default_rng(seed)
    sample = stacked if len(stacked) <= PCA_SAMPLE else stacked[rng.choice(len(stacked), PCA_SAMPLE, replace=False)]
    mean = sample.mean(0)
    _, _, vt = np.linalg.svd(sample - mean, full_matrices=False)
    basis = vt[:3]
    if basis.shape[0] < 3:
        basis = np.vstack([basis, np.zeros((3 - basis.shape[0], basis.shape[1]))])
    signs = np.sign(basis[np.arange(3), np.abs(basis).argmax(1)])
    basis = basis * np.where(signs == 0, 1.0, signs)[:, None]
    projected = (stacked - mean) @ basis.T
    lo = np.percentile(projected, percentile, axis=0)
    hi = np.percentile(projected, 100 - percentile, axis=0)
    scale = np.where(hi - lo > 1e-12, hi - lo, 1.0)
    colours = np.clip((projected - lo) / scale, 0.0, 1.0)
    splits = np.cumsum([len(a) for a in arrays])[:-1]
    return list(np.split(colours, splits))


def similarity_colors(features: npt.ArrayLike, reference: npt.ArrayLike, cmap: str = "viridis") -> tuple[FloatArray, FloatArray]:
    """Colour every point by the L1 feature difference to ``reference`` (as the optimiser's
    ``E_feat`` per point): yellow = low difference, as in the paper's energy figures.

    Args:
        features: (N, C).
        reference: (C,) the reference feature.

    Returns:
        ``(colours (N, 3), difference (N,))``; the colour map spans the 1st–99th percentile.
    """
    from matplotlib import colormaps

    f = np.asarray(features, dtype=np.float64)
    d = np.abs(f - np.asarray(reference, dtype=np.float64)[None]).mean(1)
    lo, hi = np.percentile(d, [1, 99]) if len(d) else (0.0, 1.0)
    t = 1.0 - np.clip((d - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    return np.asarray(colormaps[cmap](t))[:, :3], d
