"""Settings of the lift test (:mod:`sparsedff.sim.grasp`): the protocol, the success criterion
and the two fields the mounted hand compiles into its model (:mod:`sparsedff.sim.handsim`)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class GraspConfig(BaseModel):
    """The grasp protocol and success criterion: one setting for every object and method.

    Defaults follow DESIGN §6 and the feasibility facts of §6.1 (checked in
    ``docs/grasping.md``). The physics (timestep, cones, friction, solref) are the scene's,
    :class:`~sparsedff.sim.builder.PhysicsConfig`, which the hand's contacts share.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    settle_s: float = Field(0.3, ge=0.0)
    """Time at the pre-grasp with open fingers before the approach, seconds."""
    approach_s: float = Field(0.7, gt=0.0)
    """Minimum-jerk move from the pre-grasp to the grasp pose, seconds."""
    close_s: float = Field(0.8, gt=0.0)
    """Minimum-jerk closing from the open hand to the pose's joints, seconds."""
    squeeze_s: float = Field(0.2, ge=0.0)
    """Ramp of the squeeze beyond the pose's joints, seconds."""
    lift_s: float = Field(1.0, gt=0.0)
    """Minimum-jerk lift of the palm, seconds."""
    hold_s: float = Field(1.0, ge=0.0)
    """Hold at the top before judging, seconds."""
    backoff_m: float = Field(0.10, ge=0.0)
    """Pre-grasp distance along the palm's +y axis (away from the palm face), metres."""
    lift_height_m: float = Field(0.20, gt=0.0)
    """How far the palm rises, metres."""
    squeeze_rad: float = Field(0.15, ge=0.0)
    """Extra target angle of every squeezed joint, radians, in its closing direction."""
    squeeze_min_motion_rad: float = Field(0.05, ge=0.0)
    """Joints that the closing (open hand → pose) moves less than this are not squeezed."""
    finger_kp: float = Field(3.0, gt=0.0)
    """Gain of the finger position servos, N·m/rad (the Shadow Hand MJCF's own 1 is too weak)."""
    weld_solref: tuple[float, float] = (0.01, 1.0)
    """Time constant and damping ratio of the weld between the mocap body and the palm."""
    success_lift_m: float = Field(0.10, gt=0.0)
    """Rise of the object's centre of mass that counts as lifted, metres (the paper's 10 cm)."""
    table_contact_m: float = Field(0.002, ge=0.0)
    """Object–table distance below which the object still touches the table, metres."""
    max_penetration_m: float = Field(0.01, ge=0.0)
    """Deepest allowed penetration of the hand, at the grasp pose, into the object, metres."""

    @property
    def duration_s(self) -> float:
        """Simulated length of a whole trial, seconds."""
        return self.settle_s + self.approach_s + self.close_s + self.squeeze_s + self.lift_s + self.hold_s
