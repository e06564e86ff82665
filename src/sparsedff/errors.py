"""Errors that the command line reports as one line with exit code 2."""

from __future__ import annotations

from os import PathLike


class InputError(Exception):
    """A problem with a user-supplied file or argument.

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
