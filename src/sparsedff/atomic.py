"""Write outputs so that a failure never leaves a half-written file or directory behind."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sparsedff.errors import InputError


def _check_parent(target: Path) -> Path:
    parent = target.parent
    if not parent.exists():
        raise InputError(target, f"cannot write: directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise InputError(target, f"cannot write: directory {parent} is not writable")
    return parent


@contextmanager
def atomic_directory(target: Path) -> Iterator[Path]:
    """Yield a fresh temporary sibling directory; on success it replaces ``target``.

    An existing ``target`` directory is replaced only after the new one is complete. On any
    exception the temporary directory is removed and ``target`` is untouched.
    """
    target = Path(target)
    parent = _check_parent(target)
    if target.exists() and not target.is_dir():
        raise InputError(target, "cannot write: exists and is not a directory")
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".partial", dir=parent))
    try:
        yield tmp
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=parent))
            os.replace(target, old / "d")
            try:
                os.replace(tmp, target)
            except OSError:
                os.replace(old / "d", target)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextmanager
def atomic_file(target: Path) -> Iterator[Path]:
    """Yield a temporary sibling file path; on success it is renamed onto ``target``.

    The temporary name ends with ``target``'s suffix, so writers that pick a format from the
    extension (NumPy, OpenCV, PIL) behave as they would on ``target``.
    """
    target = Path(target)
    parent = _check_parent(target)
    if target.is_dir():
        raise InputError(target, "cannot write: is a directory")
    fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=f".partial{target.suffix}", dir=parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
