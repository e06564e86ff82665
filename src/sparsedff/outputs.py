"""Directory outputs: which existing ``--out`` sparsedff may replace, and how it knows (issue 20).

A command that writes a whole directory (a model, a scene, a demo's outputs, a benchmark's
results) replaces an existing ``--out`` only when it is empty or holds the same kind of output,
written by sparsedff, and nothing else. Anything else (a file, a symlink, a directory with other
content) is refused with one line and left exactly as it is::

    sparsedff: error: results: exists and is not a model directory written by sparsedff
    (its content is left as it is; choose another --out, or empty it)

How a directory is recognised as an :class:`OutputKind`:

1. its **format marker** (``config.json`` of a model, ``scene.json`` of a scene,
   ``work/run.json`` of a benchmark run, …) is a regular file holding a JSON object that the
   kind accepts (its ``format`` key);
2. every file and directory in it belongs to the kind: the marker, the kind's fixed
   :attr:`OutputKind.files` and :attr:`OutputKind.trees`, and the files listed in the
   **manifest** :data:`MANIFEST` that :func:`sparsedff.atomic.atomic_directory` writes last
   into every directory it completes (the exact list of the files it wrote). Symlinks, devices
   and files not on those lists are someone else's.

A directory that fails either test is not replaced, whoever made it: a scene directory that a
user assembled by hand (it has a ``scene.json`` but no manifest) is their data, not ours.
"""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, Literal

from sparsedff.errors import InputError, os_words

MANIFEST = ".sparsedff-output.json"
"""The manifest's file name, inside every directory output written atomically."""
MANIFEST_FORMAT = "sparsedff-output/1"
_MAX_JSON_BYTES = 256 << 20  # a marker or manifest larger than this is not read


@dataclass(frozen=True)
class OutputKind:
    """One kind of directory output and how to recognise an earlier one.

    Attributes:
        id: short stable name recorded in the manifest (``"model"``).
        name: what error messages call it (``"model directory"``).
        marker: relative POSIX path of the format marker (``"config.json"``).
        accepts: whether the marker's parsed JSON object is this kind's (its ``format``).
        files: relative paths of files this kind always owns, manifest or not (the fixed
            layout of a model; what a resumable run rewrites).
        trees: relative directories whose whole content belongs to the kind (a run's
            ``work/``, written incrementally and never listed in a manifest).
    """

    id: str
    name: str
    marker: str
    accepts: Callable[[Mapping[str, Any]], bool]
    files: frozenset[str] = field(default_factory=frozenset)
    trees: frozenset[str] = field(default_factory=frozenset)

    def refusal(self, target: Path) -> InputError:
        """The one-line error for a ``target`` that is not this kind's."""
        return InputError(
            target,
            f"exists and is not a {self.name} written by sparsedff "
            "(its content is left as it is; choose another --out, or empty it)",
        )


def format_is(*formats: str) -> Callable[[Mapping[str, Any]], bool]:
    """An :attr:`OutputKind.accepts` that checks the marker's ``format`` key."""
    return lambda doc: doc.get("format") in formats


def _read_json(path: Path) -> Any:
    """The JSON in ``path`` if it is a regular file (not a symlink) of sane size, else ``None``."""
    try:
        info = os.lstat(path)
        if not stat.S_ISREG(info.st_mode) or info.st_size > _MAX_JSON_BYTES:
            return None
        return json.loads(path.read_bytes())
    except (OSError, ValueError):
        return None


def _manifest_files(root: Path, kind: OutputKind) -> frozenset[str]:
    """The files a valid manifest of ``kind`` in ``root`` lists (empty without one)."""
    doc = _read_json(root / MANIFEST)
    if not isinstance(doc, dict) or doc.get("format") != MANIFEST_FORMAT or doc.get("kind") != kind.id:
        return frozenset()
    files = doc.get("files")
    if not isinstance(files, list) or not all(isinstance(f, str) and _is_relative(f) for f in files):
        return frozenset()
    return frozenset(files)


def _is_relative(rel: str) -> bool:
    parts = PurePosixPath(rel).parts
    return bool(rel) and not rel.startswith("/") and "\\" not in rel and all(p not in ("", ".", "..") for p in parts)


def foreign_entry(root: Path, kind: OutputKind, ignore: Iterable[str] = ()) -> str | None:
    """The first entry of the directory ``root`` that does not belong to an output of ``kind``
    (relative POSIX path; a directory ends with ``/``), or ``None`` when all of it does.

    A missing or unaccepted marker is itself the answer. ``ignore``: top-level names to skip
    (the temporary directories of a write in progress).
    """
    doc = _read_json(root / kind.marker)
    if not isinstance(doc, dict) or not kind.accepts(doc):
        return kind.marker
    files = {kind.marker, MANIFEST, *kind.files, *_manifest_files(root, kind)}
    owned_dirs = {str(p) for rel in (*files, *kind.trees) for p in PurePosixPath(rel).parents if str(p) != "."}
    skip = set(ignore)

    def walk(directory: Path, prefix: str) -> str | None:
        with os.scandir(directory) as entries:
            for entry in sorted(entries, key=lambda e: e.name):
                rel = prefix + entry.name
                if not prefix and entry.name in skip:
                    continue
                if entry.is_symlink():
                    return rel
                if entry.is_dir(follow_symlinks=False):
                    if rel in kind.trees:
                        continue
                    if rel not in owned_dirs:
                        return rel + "/"
                    if (found := walk(Path(entry.path), rel + "/")) is not None:
                        return found
                elif not entry.is_file(follow_symlinks=False) or rel not in files:
                    return rel
        return None

    return walk(root, "")


DirectoryState = Literal["absent", "empty", "own"]


def claim_directory(target: Path, kind: OutputKind, ignore: Iterable[str] = ()) -> DirectoryState:
    """Whether sparsedff may write the directory output ``target`` of ``kind``, and what is there.

    Returns ``"absent"`` (nothing there), ``"empty"`` (an empty directory) or ``"own"`` (an
    earlier output of the same kind and nothing else: it may be replaced, or resumed).

    Raises:
        InputError: ``target`` is a file, a symlink, or a directory with anything else in it
            (:meth:`OutputKind.refusal`), or it cannot be read; or the nearest existing
            directory above it cannot be written (read-only file system, permission denied).
            Nothing is touched.
    """
    target = Path(target)
    if not os.path.lexists(target):
        _check_writable_parent(target)
        return "absent"
    if target.is_symlink() or not target.is_dir():
        raise kind.refusal(target)
    skip = set(ignore)
    try:
        with os.scandir(target) as entries:
            empty = not any(e.name not in skip for e in entries)
        if empty:
            state: DirectoryState = "empty"
        elif foreign_entry(target, kind, skip) is None:
            state = "own"
        else:
            raise kind.refusal(target)
    except OSError as exc:
        raise InputError(target, f"cannot read: {os_words(exc)}") from None
    _check_writable(target, target)
    return state


def _check_writable_parent(target: Path) -> None:
    """Fail early when the nearest existing directory above ``target`` cannot be written."""
    above = target.parent
    while not os.path.lexists(above) and above.parent != above:
        above = above.parent
    if not above.is_dir():
        raise InputError(target, f"cannot create the output: {above} is not a directory")
    _check_writable(above, target)


def _check_writable(directory: Path, target: Path) -> None:
    if os.access(directory, os.W_OK | os.X_OK):
        return
    try:
        read_only = bool(os.statvfs(directory).f_flag & os.ST_RDONLY)
    except OSError:
        read_only = False
    reason = "read-only file system" if read_only else "permission denied"
    where = "" if Path(directory) == Path(target) else f" ({directory})"
    raise InputError(target, f"cannot write: {reason}{where}")


def write_manifest(root: Path, kind: OutputKind) -> None:
    """List every file under ``root`` (as written so far) in ``root/``:data:`MANIFEST`."""
    files = []
    for directory, dirnames, filenames in os.walk(root):
        dirnames.sort()
        rel_dir = Path(directory).relative_to(root)
        files += [(rel_dir / name).as_posix() for name in filenames]
    doc = {"format": MANIFEST_FORMAT, "kind": kind.id, "software": _version(), "files": sorted(files)}
    (root / MANIFEST).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


def _version() -> str:
    from sparsedff._version import __version__

    return f"sparsedff {__version__}"


def claim_file(path: Path) -> None:
    """Fail early (before the work) when the file output ``path`` cannot be written: it is a
    directory, or the nearest existing directory above it is a file or not writable. A file
    output replaces the file it names (atomically, :func:`sparsedff.atomic.atomic_file`).

    Raises:
        InputError: naming ``path``; nothing is touched.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(path, "cannot write: is a directory")
    _check_writable_parent(path)


def output_folder(path: Path) -> Path:
    """A directory that a command adds its own files to (``viz … --out DIR``), created if
    missing; nothing else in it is touched.

    Raises:
        InputError: ``path`` exists and is not a directory, or cannot be created.
    """
    path = Path(path)
    if os.path.lexists(path) and not path.is_dir():
        raise InputError(path, "exists and is not a directory (its content is left as it is; choose another --out)")
    if not path.is_dir():
        _check_writable_parent(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(path, f"cannot create the output directory: {os_words(exc)}") from None
    _check_writable(path, path)
    return path
