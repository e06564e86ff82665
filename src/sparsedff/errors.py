"""Errors that the command line reports as one line with exit code 2."""

from __future__ import annotations

import errno
from os import PathLike


class InputError(Exception):
    """A problem with a user-supplied file or argument, or with the machine it lives on.

    The CLI prints ``sparsedff: error: <source>: <problem>`` and exits with code 2.

    Args:
        source: the offending file, directory or option (a path or a short name).
        problem: what is wrong, in one line, lower case, no trailing full stop.
    """

    def __init__(self, source: str | PathLike[str], problem: str) -> None:
        self.source = str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}")

    def __reduce__(self) -> tuple[type[InputError], tuple[str, str]]:
        """Pickle as ``InputError(source, problem)`` (so it crosses process pools intact)."""
        return (type(self), (self.source, self.problem))


#: ``errno`` values that say something about the machine (a full disk, a read-only file
#: system, a permission), never about sparsedff's code: reported like bad input, exit code 2.
ENVIRONMENT_ERRNOS = frozenset({
    errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EISDIR, errno.ENOTDIR,
    errno.EIO, errno.EFBIG, errno.ENAMETOOLONG, errno.ELOOP, errno.EBUSY, errno.EMFILE, errno.ENFILE,
    errno.ETXTBSY, errno.EXDEV, errno.EMLINK,
})


def os_words(exc: OSError) -> str:
    """What the operating system said, in words: ``no space left on device``."""
    text = exc.strerror or str(exc) or type(exc).__name__
    return text[:1].lower() + text[1:]


def environment_fault(exc: BaseException) -> InputError | None:
    """An :class:`OSError` about the machine (:data:`ENVIRONMENT_ERRNOS`) as an
    :class:`InputError` naming its file; ``None`` for anything else (our own bugs)."""
    if not isinstance(exc, OSError) or exc.errno not in ENVIRONMENT_ERRNOS:
        return None
    where = exc.filename if exc.filename is not None else "sparsedff"
    return InputError(where, os_words(exc))
