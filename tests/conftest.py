"""Shared fixtures."""

import os
import zlib

os.environ.setdefault("MUJOCO_GL", "egl")  # before any test module imports mujoco

import numpy as np
import pytest


@pytest.fixture
def rng(request) -> np.random.Generator:
    """A fresh generator per test, seeded from the test's id so that a failure reproduces."""
    return np.random.default_rng(zlib.crc32(request.node.nodeid.encode()))
