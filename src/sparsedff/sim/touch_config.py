"""Settings of the touch test (:mod:`sparsedff.sim.touch`): the protocol and its success
criterion, without the simulator (the benchmark's settings hold one)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class TouchConfig(BaseModel):
    """The touch protocol and its success criterion: one setting for every toy and method."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    settle_s: float = Field(0.3, ge=0.0)
    """Time at the pre-touch before the approach, seconds."""
    approach_s: float = Field(0.7, gt=0.0)
    """Minimum-jerk move from the pre-touch to the pose, seconds."""
    press_m: float = Field(0.01, ge=0.0)
    """Farthest the guarded press goes on beyond the pose along the palm normal, metres."""
    guard_approach: bool = False
    """Guard the approach as the press is guarded: where the palm first touches anything on the
    way to the pose, the hand stays and the press is skipped (an approach that ends on contact)."""
    press_speed_mps: float = Field(0.03, gt=0.0)
    """Speed of the guarded press, m/s."""
    dwell_s: float = Field(0.3, ge=0.0)
    """Hold at the end of the press before judging, seconds."""
    backoff_m: float = Field(0.10, ge=0.0)
    """Pre-touch distance along the palm's +y axis (away from the palm face), metres."""
    max_penetration_m: float = Field(0.01, ge=0.0)
    """Deepest allowed hand contact, at the pose before the run and at the end, metres."""
    require_palm: bool = True
    """Whether the palm (the hand's root link) must touch the part."""
    min_fingers: int = Field(1, ge=0)
    """Fingers (thumb included) that must touch the part."""

    @property
    def duration_s(self) -> float:
        """Longest simulated length of a trial (a full press), seconds."""
        return self.settle_s + self.approach_s + self.press_m / self.press_speed_mps + self.dwell_s
