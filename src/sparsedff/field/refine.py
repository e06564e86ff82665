"""Feature refinement network φ, projection head g and the cross-view contrastive trainer.

Paper §3.1: per-point backbone features ``F`` (N × C) of the fused cloud are refined by a shallow
per-point MLP φ, trained once on the source scene with a contrastive loss between views: pairs of
points from different views closer than 1 cm are positives, the other items of the minibatch
negatives; the loss is computed on a projection head ``g(φ(f))`` that is dropped after training.

**Design of φ (this implementation).** A prototype of the paper's plain MLP made good input
features slightly *worse*: nothing ties the refined features to the input, so the network is free
to discard information the contrastive objective happens not to reward. Here φ is residual and
starts as the identity (up to normalisation)::

    ẑ    = (f − μ) / s                               input normalisation (``input_norm``)
    φ(f) = normalize(ẑ Pᵀ + α · MLP(ẑ))              ``residual=True`` (default)
    φ(f) = normalize(MLP(ẑ))                         ``residual=False`` (the paper's shape)

with ``μ, s`` fixed statistics of the training features (by default none: μ = 0, s = 1, see
:attr:`RefineConfig.input_norm`), ``P`` (D × C) the identity when the
output dimension D equals C, otherwise the top-D principal directions of the normalised training
features (so the skip path keeps as much of the input as D dimensions can), ``α`` =
``residual_scale`` and the MLP's last layer initialised to zero, so that at initialisation
``φ(f) = normalize(ẑ Pᵀ)`` exactly. ``normalize`` is the L2 normalisation: refined features are
unit vectors (``‖φ(f)‖ = 1``), which fixes their scale for pruning (§3.2) and the field's L1
energy. The MLP uses ReLU between layers and no activation on its output.

The measurement behind this design (residual against plain φ on a synthetic ball) is in
``docs/correspondence.md`` ("Why φ is residual").

**Loss** (:func:`info_nce_loss`): SimCLR's NT-Xent, which the paper's eq. (1) follows, with
optional masking of near-positives; see that function for the exact formula.
"""

from __future__ import annotations

import copy

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F
from safetensors import SafetensorError, safe_open
from safetensors.torch import save as safetensors_bytes
from torch import nn

from sparsedff.atomic import write_bytes
from sparsedff.errors import InputError
from sparsedff.field.refine_config import RefineConfig
from sparsedff.field.pairs import as_points, as_view_id, find_positive_pairs, median_point_spacing, pair_candidates
from sparsedff.field.threads import torch_threads

Float32Array = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]

#: ``format`` entry of the safetensors metadata written by :func:`save_refiner`.
REFINER_FORMAT = "sparsedff-refiner/1"
def _linear(a: int, b: int, generator: torch.Generator, zero: bool = False) -> nn.Linear:
    """An ``nn.Linear(a, b)`` with PyTorch's default initialisation drawn from ``generator`` (or
    zeros); the global random state is left untouched."""
    with torch.random.fork_rng(devices=[]):
        layer = nn.Linear(a, b)
    with torch.no_grad():
        if zero:
            layer.weight.zero_()
            layer.bias.zero_()
        else:
            nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5), generator=generator)
            bound = 1.0 / math.sqrt(a)
            nn.init.uniform_(layer.bias, -bound, bound, generator=generator)
    return layer


class Refiner(nn.Module):
    """The refinement network φ: (…, C) features → (…, D) unit-norm refined features.

    Buffers ``mean`` (C,), ``scale`` (C,) hold the input normalisation and, when the residual
    output dimension differs from C, ``basis`` (D, C) the skip path's projection (see the module
    docstring). :meth:`fit_input_stats` sets them from training features.
    """

    mean: torch.Tensor
    scale: torch.Tensor
    basis: torch.Tensor

    def __init__(self, in_dim: int, config: RefineConfig, generator: torch.Generator | None = None):
        super().__init__()
        if in_dim < 1:
            raise ValueError(f"feature dimension must be positive, got {in_dim}")
        self.in_dim = in_dim
        self.out_dim = config.out_dim or in_dim
        self.residual = config.residual
        self.residual_scale = config.residual_scale
        self.input_norm = config.input_norm
        generator = generator if generator is not None else torch.Generator().manual_seed(0)
        self.register_buffer("mean", torch.zeros(in_dim))
        self.register_buffer("scale", torch.ones(in_dim))
        self.has_basis = self.residual and self.out_dim != in_dim
        if self.has_basis:
            self.register_buffer("basis", torch.eye(self.out_dim, in_dim))
        widths = (in_dim, *config.hidden, self.out_dim)
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
            last = i == len(widths) - 2
            layers.append(_linear(a, b, generator, zero=last and self.residual))
            if not last:
                layers.append(nn.ReLU())
        self.mlp = nn.Sequential(*layers)

    @torch.no_grad()
    def fit_input_stats(self, features: torch.Tensor) -> None:
        """Set ``mean``, ``scale`` (and ``basis``) from (N, C) training features."""
        f = features.to(torch.float64)
        if self.input_norm == "none":
            mean = torch.zeros(self.in_dim, dtype=torch.float64)
            scale = torch.ones(self.in_dim, dtype=torch.float64)
        else:
            mean = f.mean(0)
            centred = f - mean
            if self.input_norm in ("center", "scene-center"):
                rms = centred.square().mean().sqrt()
                scale = torch.full((self.in_dim,), float(rms), dtype=torch.float64)
            else:
                scale = centred.square().mean(0).sqrt()
        scale = torch.where(scale > 1e-12, scale, torch.ones_like(scale))
        self.mean.copy_(mean)
        self.scale.copy_(scale)
        if self.has_basis:
            self.basis.copy_(_principal_basis((f - mean) / scale, self.out_dim))

    def normalize_input(self, features: torch.Tensor) -> torch.Tensor:
        """ẑ = (f − μ)/s, (…, C) → (…, C)."""
        return (features - self.mean) / self.scale

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(…, C) float32 features → (…, D) unit-norm refined features."""
        return self.forward_normalized(self.normalize_input(features))

    def forward_normalized(self, z: torch.Tensor) -> torch.Tensor:
        """φ on already normalised (…, C) input ẑ (see :meth:`normalize_input`) → (…, D)."""
        y = self.mlp(z)
        if self.residual:
            skip = z @ self.basis.T if self.has_basis else z
            y = skip + self.residual_scale * y
        return F.normalize(y, dim=-1)


def _principal_basis(z: torch.Tensor, d: int) -> torch.Tensor:
    """(d, C) orthonormal rows: the top-d eigenvectors of the second-moment matrix ``zᵀz / N`` of
    (N, C) normalised features ``z`` (their principal directions when ``z`` is centred), sign
    fixed so that each row's largest-magnitude entry is positive; rows beyond C are zero."""
    c = z.shape[1]
    basis = torch.zeros(d, c, dtype=torch.float64)
    cov = z.T @ z / max(z.shape[0], 1)
    _, vecs = torch.linalg.eigh(cov)
    top = vecs[:, torch.arange(c - 1, -1, -1)][:, : min(d, c)].T
    sign = torch.sign(top.gather(1, top.abs().argmax(1, keepdim=True)))
    basis[: top.shape[0]] = top * torch.where(sign == 0, torch.ones_like(sign), sign)
    return basis


class ProjectionHead(nn.Module):
    """The projection head g: (…, D) refined features → (…, head_dim), used only in training."""

    def __init__(self, in_dim: int, head_dim: int, generator: torch.Generator) -> None:
        super().__init__()
        self.linear = _linear(in_dim, head_dim, generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(…, D) → (…, head_dim)."""
        return self.linear(x)


# --------------------------------------------------------------------------------------------
# Positive radius


def resolve_positive_radius(
    points: npt.ArrayLike, view_id: npt.ArrayLike, config: RefineConfig
) -> float:
    """The positive-pair radius in metres: ``config.positive_radius``, or for ``"auto"``
    ``min(auto_radius_factor × median_point_spacing, max_positive_radius)`` (the cap alone when
    the spacing is undefined). The spacing is the within-view sampling density of the sensor;
    a point seen from two views has an other-view partner within about that distance plus the
    depth noise, so the paper's fixed 1 cm is the safer default on noisy depth."""
    if config.positive_radius != "auto":
        return float(config.positive_radius)
    spacing = median_point_spacing(points, view_id)
    if spacing is None or spacing <= 0:
        return float(config.max_positive_radius)
    return float(min(config.auto_radius_factor * spacing, config.max_positive_radius))


# --------------------------------------------------------------------------------------------
# Loss and training


def info_nce_loss(
    embeddings: torch.Tensor,
    temperature: float,
    negative_mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Symmetric NT-Xent (SimCLR) loss of N positive pairs, the paper's eq. (1).

    With ``u_1 … u_2N`` the L2-normalised rows of ``embeddings`` (items ``n`` and ``N + n`` form
    the n-th positive pair, ``p(i) = i ± N`` the partner of item i) and ``s_ij = u_i · u_j / τ``::

        ℓ_i = −log( exp(s_i,p(i)) / Σ_{j ∈ D(i)} exp(s_ij) ),    L = (1 / 2N) Σ_i ℓ_i

    where the denominator set ``D(i)`` is every item except i itself — the positive and the
    2(N − 1) other items as negatives — minus the items that ``negative_mask`` removes. The
    paper's eq. (1) writes the denominator of the pair (x_kn, x_lm) as
    ``Σ_{i=1}^{2N} 1[i ≠ n] exp(sim(g_kn, g_li)/τ)``: the 2N candidates of the minibatch except
    the anchor itself, i.e. exactly SimCLR's NT-Xent it cites; averaging over all 2N anchors makes
    it symmetric in the two views of each pair.

    Args:
        embeddings: (2N, E) projected features, pairs as above.
        temperature: τ > 0.
        negative_mask: optional (2N, 2N) bool, True where item j must not appear in i's
            denominator (never set for j = p(i); the diagonal is always excluded).

    Returns:
        Scalar loss.
    """
    two_n = embeddings.shape[0]
    if two_n % 2 or two_n < 2:
        raise ValueError(f"expected 2N embeddings, got {two_n}")
    n = two_n // 2
    u = F.normalize(embeddings, dim=-1)
    logits = u @ u.T / temperature
    eye = torch.eye(two_n, dtype=torch.bool, device=u.device)
    mask = eye if negative_mask is None else negative_mask | eye
    target = torch.arange(two_n, device=u.device).roll(n)
    mask = mask.clone()
    mask[torch.arange(two_n, device=u.device), target] = False
    logits = logits.masked_fill(mask, float("-inf"))
    return F.cross_entropy(logits, target)


@dataclass(eq=False)
class _Step:
    """One optimisation step of φ and g on a minibatch of positive pairs."""

    phi: Refiner
    head: ProjectionHead
    features: torch.Tensor
    points: torch.Tensor
    temperature: float
    exclude_radius: float
    learning_rate: float
    optimizer: torch.optim.Optimizer = field(init=False)
    normalized: torch.Tensor = field(init=False)

    def __post_init__(self) -> None:
        with torch.no_grad():
            self.normalized = self.phi.normalize_input(self.features)
        params = [*self.phi.parameters(), *self.head.parameters()]
        self.optimizer = torch.optim.Adam(params, lr=self.learning_rate)

    def __call__(self, a: torch.Tensor, b: torch.Tensor) -> float:
        """Train on the pairs ``(a[n], b[n])`` of (N,) int64 point indices; returns the loss."""
        idx = torch.cat([a, b])
        mask = idx[:, None] == idx[None, :]
        if self.exclude_radius > 0:
            p = self.points[idx]
            mask |= torch.cdist(p, p) < self.exclude_radius
        refined = self.phi.forward_normalized(self.normalized[idx])
        loss = info_nce_loss(self.head(refined), self.temperature, mask)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return float(loss.detach())


@dataclass(frozen=True, eq=False)
class TrainedRefiner:
    """A trained refinement network φ (the projection head g is discarded).

    Attributes:
        phi: the network, in eval mode.
        config: the configuration it was built (and trained) with.
        positive_radius: positive-pair radius used in training, metres (NaN if unknown).
        n_pairs: number of cross-view positive pairs found in training (-1 if unknown).
        losses: (iterations,) float32 training loss per step (empty when loaded from a file).
    """

    phi: Refiner
    config: RefineConfig
    positive_radius: float = float("nan")
    n_pairs: int = -1
    losses: Float32Array = field(default_factory=lambda: np.zeros((0,), np.float32))

    @property
    def in_dim(self) -> int:
        """C, the input feature dimension."""
        return self.phi.in_dim

    @property
    def out_dim(self) -> int:
        """D, the refined feature dimension."""
        return self.phi.out_dim

    def apply(self, features: npt.ArrayLike | torch.Tensor, *, device: str | torch.device = "cpu") -> Float32Array:
        """Refine (N, C) features → (N, D) float32 unit-norm features (batched, no gradient),
        φ run on ``device`` (a copy of it there; the result is a CPU array).

        With ``input_norm="scene-center"`` the rows must be one whole scene's features: their mean
        replaces the training mean μ."""
        if isinstance(features, torch.Tensor):
            f = features.detach().to(torch.float32)
        else:
            f = torch.from_numpy(np.ascontiguousarray(features, dtype=np.float32))
        if f.ndim != 2 or f.shape[1] != self.in_dim:
            raise ValueError(f"features must be (N, {self.in_dim}), got {tuple(f.shape)}")
        device = torch.device(device)
        phi = self.phi if device.type == "cpu" else copy.deepcopy(self.phi).to(device)
        f = f.to(device)
        out = torch.empty((f.shape[0], self.out_dim), dtype=torch.float32, device=device)
        step = self.config.apply_batch
        scene_mean = self.phi.input_norm == "scene-center" and f.shape[0] > 0
        mean = f.to(torch.float64).mean(0).to(torch.float32) if scene_mean else phi.mean
        with torch_threads(self.config.threads), torch.no_grad():
            for s in range(0, f.shape[0], step):
                out[s : s + step] = phi.forward_normalized((f[s : s + step] - mean) / phi.scale)
        return out.cpu().numpy()

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write φ to ``path`` (safetensors; see :func:`save_refiner`)."""
        save_refiner(self, path)


def train_refiner(
    features: npt.ArrayLike,
    points: npt.ArrayLike,
    view_id: npt.ArrayLike,
    config: RefineConfig | None = None,
    progress: Callable[[int, float], None] | None = None,
    *,
    source: str | os.PathLike[str] = "scene",
    device: str | torch.device = "cpu",
) -> TrainedRefiner:
    """Train φ (with a projection head g) on one scene by cross-view contrastive learning.

    Each iteration samples ``batch_pairs`` positive pairs uniformly without replacement from all
    cross-view pairs closer than the positive radius (:func:`find_positive_pairs`; in a dense
    cloud, among the points of :func:`pair_candidates`) and takes an
    Adam step on :func:`info_nce_loss` of ``g(φ(f))`` for both sides of every pair, with items
    whose points lie within ``exclude_radius_factor × radius`` of the anchor's point (other than
    its positive) masked out of the anchor's denominator. Deterministic for ``config.seed`` (and
    thread count): a private torch generator initialises the weights and a NumPy generator
    samples the minibatches; the global random state is not touched.

    Args:
        features: (N, C) float32 per-point backbone features.
        points: (N, 3) world points, metres.
        view_id: (N,) integer view of each point.
        config: parameters (defaults: :class:`RefineConfig`).
        progress: called as ``progress(iteration, loss)`` after every iteration (1-based).
        source: the scene (path or name) reported when the views do not overlap.
        device: where φ and g train (:mod:`sparsedff.device`). The weights are initialised and
            the minibatches drawn on the CPU as on any device, so only the arithmetic's rounding
            differs; the returned φ is on the CPU.

    Returns:
        The trained φ, its configuration, the radius, the number of pairs and the losses.

    Raises:
        InputError: fewer than ``config.min_pairs`` cross-view pairs closer than the radius, or
            non-finite features.
    """
    config = config or RefineConfig()
    f = np.ascontiguousarray(features, dtype=np.float32)
    x = as_points(points)
    if f.ndim != 2 or f.shape[0] != x.shape[0]:
        raise ValueError(f"features must be (N, C) with N = {x.shape[0]}, got {f.shape}")
    v = as_view_id(view_id, x.shape[0])
    if not np.isfinite(f).all():
        raise InputError(source, "features contain NaN or infinite values")
    radius, pairs = _training_pairs(x, v, config, source)
    with torch_threads(config.threads):
        generator = torch.Generator().manual_seed(config.seed)
        phi = Refiner(f.shape[1], config, generator)
        feats = torch.from_numpy(f)
        phi.fit_input_stats(feats)
        head = ProjectionHead(phi.out_dim, config.head_dim, generator)
        exclude = (config.exclude_radius_factor or 0.0) * radius
        phi, head, feats = phi.to(device), head.to(device), feats.to(device)  # on the CPU: the same objects
        step = _Step(
            phi, head, feats, torch.from_numpy(x).to(device), config.temperature, exclude, config.learning_rate
        )
        rng = np.random.default_rng(config.seed)
        pairs_t = torch.from_numpy(pairs).to(device)
        batch = min(config.batch_pairs, pairs.shape[0])
        losses = np.empty((config.iterations,), dtype=np.float32)
        phi.train()
        for it in range(config.iterations):
            sel = torch.from_numpy(rng.choice(pairs.shape[0], size=batch, replace=False)).to(device)
            chosen = pairs_t[sel]
            losses[it] = step(chosen[:, 0], chosen[:, 1])
            if progress is not None:
                progress(it + 1, float(losses[it]))
        phi.eval()
        phi.requires_grad_(False)
    return TrainedRefiner(phi.cpu(), config, radius, int(pairs.shape[0]), losses)


def _training_pairs(
    x: npt.NDArray[np.float64], v: npt.NDArray[np.int64], config: RefineConfig, source: str | os.PathLike[str]
) -> tuple[float, npt.NDArray[np.int64]]:
    """:func:`train_refiner`'s positive radius and its (P, 2) cross-view pairs (i < j, sorted).

    Raises:
        InputError: fewer than ``config.min_pairs`` pairs (the views do not overlap).
    """
    radius = resolve_positive_radius(x, v, config)
    subset = pair_candidates(x, radius, config.max_pair_density, config.seed)
    if subset is None:
        pairs = find_positive_pairs(x, v, radius, config.max_neighbors)
    else:  # subset is increasing, so the pairs stay (i < j) and lexicographically sorted
        pairs = subset[find_positive_pairs(x[subset], v[subset], radius, config.max_neighbors)]
    if pairs.shape[0] < config.min_pairs:
        raise InputError(
            source,
            f"views do not overlap: only {pairs.shape[0]} cross-view point pairs closer than "
            f"{radius:.4g} m",
        )
    return radius, pairs


def time_train_steps(
    in_dim: int,
    config: RefineConfig | None = None,
    steps: int = 50,
    warmup: int = 5,
    n_points: int = 4096,
) -> float:
    """Seconds per training step of φ and g on random data (for performance figures).

    Runs the trainer's step (``config.batch_pairs`` pairs, the configured network, exclusion
    masking at 1 cm on random points in a 10 cm cube) under ``config.threads``.
    """
    config = config or RefineConfig()
    gen = torch.Generator().manual_seed(config.seed)
    with torch_threads(config.threads):
        feats = torch.randn(n_points, in_dim, generator=gen)
        pts = torch.rand(n_points, 3, generator=gen, dtype=torch.float64) * 0.1
        phi = Refiner(in_dim, config, gen)
        phi.fit_input_stats(feats)
        head = ProjectionHead(phi.out_dim, config.head_dim, gen)
        step = _Step(phi, head, feats, pts, config.temperature, 0.01, config.learning_rate)
        n = config.batch_pairs
        draws = [torch.randperm(n_points, generator=gen)[: 2 * n] for _ in range(warmup + steps)]
        for d in draws[:warmup]:
            step(d[:n], d[n:])
        start = time.perf_counter()
        for d in draws[warmup:]:
            step(d[:n], d[n:])
        return (time.perf_counter() - start) / max(steps, 1)


# --------------------------------------------------------------------------------------------
# Safetensors IO


def save_refiner(refiner: TrainedRefiner, path: str | os.PathLike[str]) -> None:
    """Write φ's parameters and buffers to ``path`` as safetensors (atomically).

    Tensors are φ's ``state_dict`` (float32); the metadata holds ``format``
    (:data:`REFINER_FORMAT`), ``in_dim``, ``out_dim``, ``architecture`` (JSON of the fields
    of :meth:`RefineConfig.architecture`), ``positive_radius`` and ``n_pairs``.
    """
    target = Path(path)
    tensors = {
        k: t.detach().to(torch.float32).contiguous() for k, t in refiner.phi.state_dict().items()
    }
    metadata = {
        "format": REFINER_FORMAT,
        "in_dim": str(refiner.in_dim),
        "out_dim": str(refiner.out_dim),
        "architecture": json.dumps(refiner.config.architecture(), sort_keys=True),
        "positive_radius": repr(float(refiner.positive_radius)),
        "n_pairs": str(int(refiner.n_pairs)),
    }
    write_bytes(target, safetensors_bytes(tensors, metadata=metadata))


def load_refiner(path: str | os.PathLike[str], config: RefineConfig) -> TrainedRefiner:
    """Read φ written by :func:`save_refiner` and check it against ``config``.

    Never unpickles: the file is parsed by safetensors only.

    Raises:
        InputError: naming ``path`` when it is missing, not a valid safetensors file, of another
            format, built with another architecture than ``config``, or has missing, extra,
            mis-shaped, non-float32 or non-finite tensors.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(p, "refiner weights not found")
    try:
        with safe_open(str(p), framework="pt") as fh:
            metadata = fh.metadata() or {}
            tensors = {k: fh.get_tensor(k) for k in fh.keys()}
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise InputError(p, f"not a valid safetensors file ({exc})") from exc
    if metadata.get("format") != REFINER_FORMAT:
        found = metadata.get("format")
        raise InputError(p, f"not a refiner file (format {found!r}, expected {REFINER_FORMAT!r})")
    try:
        in_dim = int(metadata["in_dim"])
        architecture = json.loads(metadata["architecture"])
        radius = float(metadata.get("positive_radius", "nan"))
        n_pairs = int(metadata.get("n_pairs", "-1"))
    except (KeyError, ValueError, TypeError) as exc:
        raise InputError(p, f"invalid refiner metadata ({exc})") from exc
    expected_arch = config.architecture()
    if architecture != expected_arch:
        raise InputError(
            p, f"refiner architecture {architecture} does not match the configuration's "
            f"{expected_arch}",
        )
    if in_dim < 1:
        raise InputError(p, f"invalid input dimension {in_dim}")
    phi = Refiner(in_dim, config)
    expected = phi.state_dict()
    missing = sorted(set(expected) - set(tensors))
    extra = sorted(set(tensors) - set(expected))
    if missing or extra:
        raise InputError(
            p,
            f"refiner tensors do not match the architecture (missing {missing}, "
            f"unexpected {extra})",
        )
    for name, ref in expected.items():
        t = tensors[name]
        if tuple(t.shape) != tuple(ref.shape):
            shape, want = tuple(t.shape), tuple(ref.shape)
            raise InputError(p, f"tensor {name} has shape {shape}, expected {want}")
        if t.dtype != torch.float32:
            raise InputError(p, f"tensor {name} has dtype {t.dtype}, expected torch.float32")
        if not torch.isfinite(t).all():
            raise InputError(p, f"tensor {name} contains NaN or infinite values")
    phi.load_state_dict(tensors)
    phi.eval()
    phi.requires_grad_(False)
    return TrainedRefiner(phi, config, radius, n_pairs)
