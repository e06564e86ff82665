"""Settings of the query-point sampling (:mod:`sparsedff.hand.surface`), apart so that a hand
description (:mod:`sparsedff.hand.description`) can carry them without the kinematics."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class SurfaceSamplingConfig(BaseModel):
    """How the query points are placed on the hand."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    num_points: int = Field(
        500, ge=1, description="Q, the number of query points (500 as in the reference code)."
    )
    level_weights: tuple[float, ...] = Field(
        (4.0, 4.0, 2.0),
        description="Density weight by geometric height: distal, middle, proximal phalanges.",
    )
    base_weight: float = Field(
        1.0, gt=0, description="Density weight of the root (palm) and of links further from the tips."
    )
    oversample: int = Field(
        10, ge=1, description="Candidates per kept point before farthest-point thinning."
    )
    source: Literal["visual", "collision"] = Field(
        "visual", description="Sample the visual meshes or the tessellated collision primitives."
    )
    seed: int = Field(0, description="Seed of the candidate draw.")
