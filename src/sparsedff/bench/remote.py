"""What travels between a benchmark's driver and its workers when they share no filesystem
(``--executor ray``; :mod:`sparsedff.bench.executor`).

The driver alone reads and writes ``OUT/``. A worker gets everything as bytes — a *bundle*, a
mapping of relative path → file content (a task's fitted models and demo, a user's mesh and
pose files) — writes it into its own directory (:func:`worker_dir`, on the worker's node),
works there with the ordinary code, and returns the files it wrote as a bundle, which the
driver writes under ``OUT/``. Paths that the work records inside its JSON files (a pose's
``inputs``, a model's source label) are translated from the worker's directories to the
driver's (:func:`translate_paths`), so the files read the same whichever executor wrote them.

A user's suite names files by absolute path on the driver (meshes, demo poses). They travel
as :func:`user_files` and a worker reads them through :func:`sparsedff.shipped.local_path`,
which maps a driver path to the worker's copy; on the driver (and with ``--executor local``)
it is the identity.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path

Bundle = dict[str, bytes]
"""Relative POSIX path → file content."""

def read_tree(root: Path) -> Bundle:
    """Every file under ``root`` (recursively) as a bundle; ``{}`` if ``root`` is missing."""
    if not root.is_dir():
        return {}
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def digest(bundle: Mapping[str, bytes]) -> str:
    """A short content hash of ``bundle`` (paths and bytes)."""
    h = hashlib.sha256()
    for name in sorted(bundle):
        h.update(name.encode() + b"\0" + hashlib.sha256(bundle[name]).digest())
    return h.hexdigest()[:16]


def bundle_size(bundle: Mapping[str, bytes]) -> int:
    """Total bytes of the files in ``bundle``."""
    return sum(len(v) for v in bundle.values())


def _safe(name: str) -> Path:
    path = Path(name)
    if path.is_absolute() or ".." in path.parts or not path.parts:
        raise ValueError(f"bundle path {name!r} leaves its directory")
    return path


def write_tree(root: Path, bundle: Mapping[str, bytes]) -> None:
    """Write ``bundle`` under ``root`` (created), each file atomically."""
    from sparsedff.atomic import write_bytes

    for name, data in bundle.items():
        target = root / _safe(name)
        target.parent.mkdir(parents=True, exist_ok=True)
        write_bytes(target, data)


def materialise(root: Path, bundle: Mapping[str, bytes]) -> Path:
    """``bundle`` under ``root/<digest>`` (written once per node: the directory appears whole,
    by a rename, so concurrent workers never see half of it); returns that directory."""
    target = root / digest(bundle)
    if target.is_dir():
        return target
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".partial-", dir=root))
    try:
        for name, data in bundle.items():
            path = tmp / _safe(name)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        os.rename(tmp, target)
    except OSError:
        if not target.is_dir():
            raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def worker_dir() -> Path:
    """This worker's directory on its node: ``$SPARSEDFF_WORKER_DIR`` or the system's
    temporary directory, then ``sparsedff-worker/<node id>`` (nodes simulated on one machine
    keep apart)."""
    base = Path(os.environ.get("SPARSEDFF_WORKER_DIR") or tempfile.gettempdir()) / "sparsedff-worker"
    try:
        import ray

        node = ray.get_runtime_context().get_node_id() if ray.is_initialized() else "local"
    except ImportError:
        node = "local"
    return base / str(node)[:16]


_MTL = re.compile(rb"^\s*(?:mtllib|map_\w+|bump|disp|norm)\s+(.+?)\s*$", re.MULTILINE)


def _companions(path: Path) -> list[Path]:
    """Files a mesh reads beside itself: an OBJ's material libraries and their textures."""
    if path.suffix.lower() != ".obj":
        return []
    out: list[Path] = []
    for lib in _MTL.findall(path.read_bytes()):
        mtl = path.parent / lib.decode(errors="replace")
        if mtl.is_file():
            out.append(mtl)
            out += [mtl.parent / t.decode(errors="replace") for t in _MTL.findall(mtl.read_bytes())
                    if (mtl.parent / t.decode(errors="replace")).is_file()]
    return out


def user_files(paths: Iterable[str]) -> dict[str, Bundle]:
    """The user's files among ``paths`` (absolute paths on the driver; library names are
    skipped), each with the files it reads beside it: driver path → a bundle holding the file
    under its own name and its companions under theirs (relative to the file's directory)."""
    out: dict[str, Bundle] = {}
    for text in sorted(set(paths)):
        path = Path(text)
        if not path.is_absolute() or not path.is_file():
            continue
        files = {path.name: path.read_bytes()}
        for extra in _companions(path):
            try:
                files[extra.resolve().relative_to(path.parent.resolve()).as_posix()] = extra.read_bytes()
            except ValueError:  # a companion outside the mesh's directory stays behind
                continue
        out[text] = files
    return out


def install_user_files(shipped: Mapping[str, Bundle]) -> None:
    """Write the shipped user files into this worker's directory and point
    :func:`sparsedff.shipped.local_path` at them (each file keeps its name, so what is derived
    from the name is unchanged)."""
    from sparsedff.shipped import redirect

    for original, files in shipped.items():
        folder = materialise(worker_dir() / "files", files)
        redirect(original, str(folder / Path(original).name))


def translate_paths(bundle: Mapping[str, bytes], mapping: Mapping[str, str]) -> Bundle:
    """``bundle`` with every occurrence of each worker path in ``mapping`` replaced by the
    driver path it stands for, in the JSON files (longest first, so nested directories map to
    their own counterparts)."""
    order = sorted(mapping, key=len, reverse=True)
    out: Bundle = {}
    for name, data in bundle.items():
        if name.endswith(".json"):
            text = data.decode("utf-8")
            for worker in order:
                text = text.replace(worker, mapping[worker])
            data = text.encode("utf-8")
        out[name] = data
    return out
