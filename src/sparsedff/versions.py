"""The software versions recorded in every result file (so a figure can be traced to its code)."""

from __future__ import annotations


def software_versions() -> dict[str, str]:
    """Versions of sparsedff, Python, NumPy, torch and MuJoCo in this process."""
    import platform

    import mujoco
    import numpy
    import torch

    from sparsedff._version import __version__

    return {"sparsedff": __version__, "python": platform.python_version(), "numpy": numpy.__version__,
            "torch": torch.__version__, "mujoco": mujoco.__version__}
