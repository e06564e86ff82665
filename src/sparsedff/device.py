"""Where the method's tensors run: ``--device auto|cpu|cuda[:N]`` (issue 18).

One definition of the option for every command (``fit``, ``transfer``, ``corr``, ``bench run``,
``bench corr``, ``bench perf``, ``demo``) and of the library's ``device=`` arguments
(:func:`sparsedff.pipeline.fit`, :func:`sparsedff.pipeline.scene_features`,
:func:`sparsedff.grasp_transfer.transfer`, …):

- ``cpu``: today's path, bit for bit (pykdtree for the field's neighbours, the optimiser's
  thread choice);
- ``cuda`` / ``cuda:N``: the DINOv2 backbone, φ's training and inference, the fields (a torch
  brute-force kNN, :mod:`sparsedff.field.knn`) and the optimiser run on that GPU; the results
  come back as CPU arrays. The weights-free backbones (``combined``, …) are NumPy and stay on
  the CPU;
- ``auto``: ``cuda`` when torch sees a GPU, else ``cpu``.

:func:`check_device_spec` checks the spelling without importing torch (the CLI's settings
models use it); :func:`resolve_device` gives the :class:`torch.device`.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

from sparsedff.errors import InputError

if TYPE_CHECKING:
    import torch

#: The default of every ``--device`` option.
DEFAULT_DEVICE = "auto"

_SPEC = re.compile(r"^(auto|cpu|cuda(:[0-9]+)?)$")


def check_device_spec(spec: str) -> str:
    """``spec`` unchanged if it is ``auto``, ``cpu``, ``cuda`` or ``cuda:N`` (lower case).

    Raises:
        ValueError: for anything else (a settings model turns it into the flag's one-line error).
    """
    if not isinstance(spec, str) or not _SPEC.match(spec):
        raise ValueError(f"must be auto, cpu, cuda or cuda:N, got {spec!r}")
    return spec


def resolve_device(spec: str | torch.device | None = DEFAULT_DEVICE, flag: str = "--device") -> torch.device:
    """The :class:`torch.device` of a ``--device`` spelling (``None`` = ``auto``).

    Args:
        spec: ``auto`` (CUDA if torch sees a GPU, else the CPU), ``cpu``, ``cuda``, ``cuda:N``,
            or a :class:`torch.device` (returned as it is after the same checks).
        flag: the option named in errors.

    Raises:
        InputError: a misspelt device, or a CUDA device that torch does not see (no GPU, a
            CPU-only torch build, or ``N`` beyond the GPUs present).
    """
    import torch

    if isinstance(spec, torch.device):
        text = str(spec)
    else:
        text = DEFAULT_DEVICE if spec is None else spec
        try:
            check_device_spec(text)
        except ValueError as exc:
            raise InputError(flag, str(exc)) from None
    if text == "auto":
        return torch.device("cuda") if torch.cuda.is_available() else torch.device("cpu")
    device = torch.device(text)
    if device.type == "cpu":
        return torch.device("cpu")
    if device.type != "cuda":
        raise InputError(flag, f"must be auto, cpu, cuda or cuda:N, got {text!r}")
    if not torch.cuda.is_available():
        raise InputError(flag, f"{text}: torch sees no CUDA device (torch {torch.__version__}; use --device cpu)")
    count = torch.cuda.device_count()
    if device.index is not None and device.index >= count:
        raise InputError(flag, f"{text}: torch sees {count} CUDA device{'s' if count != 1 else ''} (0 to {count - 1})")
    return device


def is_cpu(device: str | torch.device | None) -> bool:
    """Whether ``device`` (a resolved one, a spelling or ``None`` = the CPU) is the CPU."""
    return device is None or str(device) == "cpu"
