"""Files that a benchmark worker received instead of reading the driver's
(:mod:`sparsedff.bench.remote`): a user's mesh or pose file named by its path on the driver is
read from the worker's copy. Everywhere else (the CLI, ``--executor local``) no file is
shipped and :func:`local_path` is the identity."""

from __future__ import annotations

import os

_REDIRECTS: dict[str, str] = {}
"""Driver path → this process's copy."""


def local_path(path: str | os.PathLike[str]) -> str:
    """Where this process reads the file named ``path``: its shipped copy, else ``path``."""
    return _REDIRECTS.get(str(path), str(path))


def redirect(original: str, copy: str) -> None:
    """Read ``original`` from ``copy`` in this process from now on."""
    _REDIRECTS[original] = copy
