"""``python -m sparsedff.cli``: the command line."""

from sparsedff.cli import run

run()
