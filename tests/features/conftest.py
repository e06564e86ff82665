"""Fixtures for the feature tests (the synthetic views live in ``feature_synth``)."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from feature_synth import BALL_CENTER, CAMERA_EYES, look_at, render_view
from sparsedff.scene.types import Scene


@pytest.fixture
def make_scene() -> Callable[..., Scene]:
    """``make_scene(n_views=3, height=96, width=128)`` → a Scene of ray-cast views."""

    def build(n_views: int = 3, height: int = 96, width: int = 128) -> Scene:
        views = tuple(
            render_view(f"cam{i}", look_at(CAMERA_EYES[i], BALL_CENTER), height, width)
            for i in range(n_views)
        )
        return Scene(views=views)

    return build
