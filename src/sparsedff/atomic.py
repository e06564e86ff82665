"""Write outputs so that a failure never leaves a half-written file or directory behind, and a
directory output never removes what sparsedff did not write.

Both helpers create what is missing of the parent directory, give the result the modes the
process umask implies (``mkstemp``/``mkdtemp`` alone would give 0600/0700), and report a
destination that cannot be written (a full disk, a read-only file system, a permission) as
:class:`~sparsedff.errors.InputError` naming it, in the operating system's words. On any
failure the previous output, if any, is left as it was.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sparsedff.errors import InputError, os_words
from sparsedff.outputs import OutputKind, claim_directory, foreign_entry, write_manifest


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _parent(target: Path) -> Path:
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(target, f"cannot create the output directory: {os_words(exc)}") from None
    return target.parent


def _in_place(target: Path) -> bool:
    """Whether ``target`` cannot be renamed away: a mount point, or the current directory or
    one above it (``--out .``)."""
    if not target.is_dir():
        return False
    here, there = os.path.realpath(os.getcwd()), os.path.realpath(target)
    return os.path.ismount(target) or here == there or here.startswith(there.rstrip(os.sep) + os.sep)


@contextmanager
def atomic_directory(target: Path, kind: OutputKind) -> Iterator[Path]:
    """Yield a fresh temporary directory; on success its content becomes ``target``.

    ``target`` may be missing, an empty directory, or an earlier output of ``kind`` and nothing
    else (:func:`sparsedff.outputs.claim_directory`); anything else is refused before the body
    runs, and checked again before the swap. The manifest (:data:`sparsedff.outputs.MANIFEST`)
    is written last. An existing ``target`` is replaced only after the new content is
    complete (and put back if the final rename fails); a target that cannot be renamed (a
    mount point, the current directory) has its entries swapped instead. On any exception the
    temporary directory is removed and ``target`` is untouched.
    """
    target = Path(os.path.abspath(target))
    claim_directory(target, kind)
    in_place = _in_place(target)
    home = target if in_place else _parent(target)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".partial", dir=home))
        os.chmod(tmp, 0o777 & ~_umask())
    except OSError as exc:
        raise InputError(target, f"cannot write: {os_words(exc)}") from None
    try:
        yield tmp
        write_manifest(tmp, kind)
        if in_place:
            _swap_entries(tmp, target, kind)
        else:
            _swap_directory(tmp, target, kind)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise InputError(target, f"cannot write: {os_words(exc)}") from None
    except InputError as exc:  # from a writer inside: name the file where it will be, not the temporary one
        shutil.rmtree(tmp, ignore_errors=True)
        inside = os.path.relpath(exc.source, tmp) if exc.source.startswith(f"{tmp}{os.sep}") else None
        if inside is None:
            raise
        raise InputError(target / inside, exc.problem) from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _swap_directory(tmp: Path, target: Path, kind: OutputKind) -> None:
    """Rename ``tmp`` onto ``target``; an existing own ``target`` is moved aside first, checked
    once more where nobody else writes to it, and removed after."""
    if not os.path.lexists(target):
        os.replace(tmp, target)  # rename(2) refuses a non-empty directory that appeared meanwhile
        return
    if claim_directory(target, kind) == "empty":
        os.replace(tmp, target)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=target.parent))
    try:
        os.replace(target, old / "d")
        if foreign_entry(old / "d", kind) is not None:  # someone wrote into it since the first check
            os.replace(old / "d", target)
            raise kind.refusal(target)
        try:
            os.replace(tmp, target)
        except OSError:
            os.replace(old / "d", target)
            raise
    except BaseException:
        if not os.listdir(old):
            old.rmdir()
        raise
    shutil.rmtree(old, ignore_errors=True)


def _swap_entries(tmp: Path, target: Path, kind: OutputKind) -> None:
    """The swap of :func:`_swap_directory` for a ``target`` that must stay where it is: its own
    entries are moved into a hidden sibling of ``tmp`` inside it, ``tmp``'s entries moved in."""
    ignore = {tmp.name}
    claim_directory(target, kind, ignore)
    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=target))
    ignore.add(old.name)
    moved_out: list[str] = []
    moved_in: list[str] = []
    try:
        for name in sorted(set(os.listdir(target)) - ignore):
            os.replace(target / name, old / name)
            moved_out.append(name)
        for name in sorted(os.listdir(tmp)):
            os.replace(tmp / name, target / name)
            moved_in.append(name)
    except BaseException:
        for name in moved_in:
            os.replace(target / name, tmp / name)
        for name in moved_out:
            os.replace(old / name, target / name)
        shutil.rmtree(old, ignore_errors=True)
        raise
    shutil.rmtree(old, ignore_errors=True)
    tmp.rmdir()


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
        raise InputError(target, f"cannot write: {os_words(exc)}") from None
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(target, f"cannot write: {os_words(exc)}") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(target: Path, data: bytes) -> None:
    """Write ``data`` to ``target`` atomically (:func:`atomic_file`)."""
    with atomic_file(target) as tmp:
        tmp.write_bytes(data)


def write_json(target: Path, document: object) -> None:
    """Write ``document`` as JSON (indent 1, no NaN or infinity, a final newline) to ``target``
    atomically (:func:`atomic_file`): the outcome files of the simulation's tests."""
    text = json.dumps(document, indent=1, allow_nan=False) + "\n"
    with atomic_file(Path(target)) as tmp:
        tmp.write_text(text, encoding="utf-8")
