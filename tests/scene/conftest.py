"""Fixtures for the scene tests: a per-test seeded generator and synthetic scenes."""

from __future__ import annotations

import zlib
from collections.abc import Callable

import numpy as np
import pytest

from scene_synth import SynthScene, make_synth


@pytest.fixture
def rng(request: pytest.FixtureRequest) -> np.random.Generator:
    """A generator seeded from the test's id: fresh inputs per test, reproducible runs."""
    return np.random.default_rng(zlib.crc32(request.node.nodeid.encode()))


@pytest.fixture
def synth(rng: np.random.Generator) -> Callable[..., SynthScene]:
    """Factory: ``synth(n_views=4, width=80, height=60, masks=True, workspace=WORKSPACE)``."""

    def factory(**kwargs: object) -> SynthScene:
        return make_synth(rng, **kwargs)  # type: ignore[arg-type]

    return factory
