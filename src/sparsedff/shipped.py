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


def driver_words(text: str) -> str:
    """``text`` (a message) with every shipped copy's path replaced by the driver's path it
    stands for, so that a worker's message reads as the driver's would."""
    for original, copy in sorted(_REDIRECTS.items(), key=lambda item: -len(item[1])):
        text = text.replace(copy, original)
    return text
