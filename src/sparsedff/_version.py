"""The package version (one definition; ``sparsedff.__version__`` re-exports it)."""

__version__ = "0.1.0"
