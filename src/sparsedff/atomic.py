"""Write outputs so that a failure never leaves a half-written file or directory behind.

Both helpers create what is missing of the parent directory, give the result the modes the
process umask implies (``mkstemp``/``mkdtemp`` alone would give 0600/0700), and report an
unwritable destination as :class:`~sparsedff.errors.InputError` naming it.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sparsedff.errors import InputError


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _parent(target: Path) -> Path:
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(target, f"cannot create the output directory: {exc.strerror or exc}") from None
    if not os.access(target.parent, os.W_OK):
        raise InputError(target, f"cannot write: directory {target.parent} is not writable")
    return target.parent


@contextmanager
def atomic_directory(target: Path) -> Iterator[Path]:
    """Yield a fresh temporary sibling directory; on success it replaces ``target``.

    An existing ``target`` directory is replaced only after the new one is complete (and put
    back if the final rename fails). On any exception the temporary directory is removed and
    ``target`` is untouched.
    """
    target = Path(target)
    if target.is_symlink() or (target.exists() and not target.is_dir()):
        raise InputError(target, "exists and is not a directory; refusing to replace it")
    parent = _parent(target)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".partial", dir=parent))
        os.chmod(tmp, 0o777 & ~_umask())
    except OSError as exc:
        raise InputError(target, f"cannot create the output directory: {exc.strerror or exc}") from None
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
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise InputError(target, f"cannot write: {exc.strerror or exc}") from None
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
    if target.is_dir():
        raise InputError(target, "cannot write: is a directory")
    parent = _parent(target)
    try:
        fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=f".partial{target.suffix}", dir=parent)
        os.close(fd)
        os.chmod(name, 0o666 & ~_umask())
    except OSError as exc:
        raise InputError(target, f"cannot write: {exc.strerror or exc}") from None
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(target, f"cannot write: {exc.strerror or exc}") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
