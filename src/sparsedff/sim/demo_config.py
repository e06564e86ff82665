"""Settings of the demo searches: where on an object a demo should be, and the search settings
of grasps (:class:`DemoConfig`) and touches (:class:`TouchDemoConfig`), with a hand's own
overrides (:func:`hand_search_config`).
"""

from __future__ import annotations

from collections.abc import Mapping

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from sparsedff.errors import InputError
from sparsedff.hand.model import HandModel

from sparsedff.sim.grasp_config import GraspConfig
from sparsedff.sim.touch_config import TouchConfig
from sparsedff.validation import validation_problem

class RegionPrior(BaseModel):
    """Where on an object a demo grasp should be.

    Attributes:
        target_parts: part labels the aim point is sampled on.
        allowed_parts: part labels the fingers (every link but the root) may touch.
        min_allowed_fraction: share of the fingers' normal force on the object that must be
            on ``allowed_parts``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    target_parts: tuple[str, ...]
    allowed_parts: tuple[str, ...]
    min_allowed_fraction: float = Field(0.7, ge=0.0, le=1.0)


#: Region priors by object name, then by category (:mod:`sparsedff.sim.objects`).
REGION_PRIORS: dict[str, RegionPrior] = {
    "box": RegionPrior(target_parts=("large_face", "narrow_side"), allowed_parts=("large_face", "narrow_side")),
    "bowl": RegionPrior(target_parts=("rim",), allowed_parts=("rim", "inner_wall", "outer_wall")),
    "mug": RegionPrior(target_parts=("outer_wall", "rim"), allowed_parts=("outer_wall", "rim", "inner_wall")),
    "drill": RegionPrior(target_parts=("handle",), allowed_parts=("handle",), min_allowed_fraction=0.6),
    "toy": RegionPrior(target_parts=("body", "head"), allowed_parts=("body", "head", "ears", "nose", "arms")),
    "big_bear": RegionPrior(target_parts=("head", "nose"), allowed_parts=("head", "nose", "ears")),
    "mesh": RegionPrior(target_parts=("object",), allowed_parts=("object",)),
}


class DemoConfig(BaseModel):
    """Settings of the demo search (one setting for every object)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_candidates: int = Field(4000, ge=1)
    """Palm poses sampled before giving up."""
    keep: int = Field(3, ge=1)
    """Robust candidates to find before choosing the best."""
    perturbations: int = Field(8, ge=0)
    """Pose perturbations each candidate that lifts is re-tested under."""
    allowed_failures: int = Field(1, ge=0)
    """Perturbed trials that may fail in a robust candidate (each perturbation is the full
    5 mm and 5°, so one of eight failing still leaves a wide basin)."""
    perturb_translation_m: float = Field(0.005, ge=0.0)
    """Size of each perturbation's translation (random direction), metres."""
    perturb_rotation_deg: float = Field(5.0, ge=0.0)
    """Size of each perturbation's rotation (random axis through the palm origin), degrees."""
    perturb_joint_rad: float = Field(0.05, ge=0.0)
    """σ of the Gaussian error added to each free joint in every perturbation, radians: the
    size of the joint errors transfers make (0.03–0.07 rad rms on the drill, docs/benchmark.md).
    A demo that holds only at its own joints fails transfers that land within millimetres."""
    refine_steps: int = Field(2, ge=0)
    """Times a candidate that fails some perturbations is re-centred on the ones it passed
    (the mean palm pose) and re-tested with fresh perturbations."""
    refine_min_passes: int = Field(4, ge=0)
    """Perturbation passes a candidate needs to be re-centred rather than dropped."""
    approach_tilt_deg: float = Field(25.0, ge=0.0)
    """Spread of the palm normal around the inward surface normal, degrees (Gaussian σ)."""
    max_approach_up: float = Field(0.2, ge=-1.0, le=1.0)
    """Largest world-z component of the approach direction (the palm normal): no grasps from
    below."""
    offset_x_m: tuple[float, float] = (-0.01, 0.04)
    """Range of the aim point's palm-frame x (across the palm, + toward the thumb), metres."""
    standoff_m: tuple[float, float] = (0.0, 0.04)
    """Range of the gap between the palm face and the aim point, metres."""
    along_m: tuple[float, float] = (0.04, 0.12)
    """Range of the aim point's palm-frame z (along the fingers), metres."""
    clearance_m: float = Field(0.002, ge=0.0)
    """Deepest penetration the open hand may have at the grasp pose and the pre-grasp, metres."""
    sweep_s: float = Field(0.8, gt=0.0)
    """Duration of the closing sweep, seconds."""
    min_fingers: int = Field(3, ge=1)
    """Fingers (thumb included) that must touch the object after the sweep (at most the
    hand's number of fingers)."""
    require_thumb: bool = True
    """Whether the thumb must be one of them (an opposing grasp; for a hand whose description
    names a thumb)."""
    hold_fingers: int = Field(1, ge=1)
    """Fingers (the thumb counted) that must touch the object at the end of the squeeze of a
    candidate that lifts (1: any lift counts; 2 or more rule out an object that hangs from one
    hooked finger, a hold that carries over to no other shape)."""
    hold_thumb: bool = False
    """Whether the thumb must be one of the fingers that hold the object at the end of the
    squeeze: an opposed grasp (for a hand whose description names a thumb)."""
    grasp: GraspConfig = GraspConfig()
    """The execution protocol the candidates are judged by (the benchmark's)."""
    regions: dict[str, RegionPrior] = Field(default_factory=dict)
    """Region priors that replace :data:`REGION_PRIORS` entries (by object or category name)
    in this search: a hand's own, e.g. a top grasp of a box for a parallel gripper."""
    stop_hopeless_lifts: bool = True
    """End a candidate's lift trial once the object can no longer be lifted (it lies still,
    below the whole hand: :func:`~sparsedff.sim.grasp.lift_is_hopeless`). The verdicts, and so
    the demo found, are the same as with every trial run to its end (tested); only the
    failures are shorter."""


class TouchDemoConfig(BaseModel):
    """Settings of the touch demo search (:func:`~sparsedff.sim.touch_demo.synthesize_touch_demo`;
    one setting for every toy).

    The palm is aimed as in :class:`DemoConfig` (the aim point in front of it), then the flat
    hand is lowered along the palm normal from the pre-touch until it first touches the object
    and pressed ``press_m`` further (a palm laid on the part, not sunk into a bulge beside it);
    the fingers curl from the flat hand toward a random shape of the hand's touch synergy (its description's ``synergy.touch``) until they
    touch, and the pose must pass the touch test (:func:`~sparsedff.sim.touch.run_touch`) and
    ``perturbations`` perturbed copies of it with at most ``allowed_failures`` failures.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_candidates: int = Field(3000, ge=1)
    """Palm poses sampled before giving up."""
    keep: int = Field(3, ge=1)
    """Robust candidates to find before choosing the best."""
    perturbations: int = Field(8, ge=0)
    """Pose perturbations each touching candidate is re-tested under."""
    allowed_failures: int = Field(2, ge=0)
    """Perturbed trials that may fail in a robust candidate."""
    perturb_translation_m: float = Field(0.003, ge=0.0)
    """Size of each perturbation's translation (random direction), metres (smaller than a
    grasp's: a touch has no closing to absorb a pose error along the palm normal)."""
    perturb_rotation_deg: float = Field(3.0, ge=0.0)
    """Size of each perturbation's rotation (random axis through the palm origin), degrees."""
    approach_tilt_deg: float = Field(15.0, ge=0.0)
    """Spread of the palm normal around the inward surface normal, degrees (Gaussian σ)."""
    max_approach_up: float = Field(-0.3, ge=-1.0, le=1.0)
    """Largest world-z component of the approach direction (the palm normal): a touch comes
    from above (a pat on a toy's rear, a caress of its head)."""
    offset_x_m: tuple[float, float] = (-0.01, 0.03)
    """Range of the aim point's palm-frame x (across the palm), metres."""
    standoff_m: tuple[float, float] = (0.0, 0.0)
    """Gap between the palm face and the aim point before the landing (which then sets the
    depth), metres."""
    along_m: tuple[float, float] = (0.01, 0.07)
    """Range of the aim point's palm-frame z (along the fingers; the palm is about 0–9 cm), metres."""
    press_m: tuple[float, float] = (0.002, 0.006)
    """Range of how far the palm is pressed in beyond its first contact, metres."""
    landing_step_m: float = Field(0.002, gt=0.0)
    """Step of the palm's landing search, metres."""
    clearance_m: float = Field(0.002, ge=0.0)
    """Deepest penetration the hand may have at the pre-touch, metres."""
    sweep_s: float = Field(0.8, gt=0.0)
    """Duration of the fingers' curling sweep, seconds."""
    touch: TouchConfig = TouchConfig()
    """The protocol and criterion the candidates are judged by (the benchmark's)."""



def region_prior(name: str, category: str, overrides: Mapping[str, RegionPrior] | None = None) -> RegionPrior:
    """The region prior of an object: by library name, else by category; ``overrides``
    (:attr:`DemoConfig.regions`) before :data:`REGION_PRIORS`."""
    table = {**REGION_PRIORS, **(overrides or {})}
    return table.get(name) or table.get(category) or table["mesh"]


def hand_search_config(hand: HandModel, touch: bool = False) -> DemoConfig | TouchDemoConfig:
    """The demo search's settings for ``hand``: the defaults with its description's
    ``demo_search`` (or, for a touch, ``touch_search``) overrides; one :class:`InputError`
    naming the hand and the field if they do not fit."""
    cls = TouchDemoConfig if touch else DemoConfig
    field = "touch_search" if touch else "demo_search"
    overrides = getattr(hand.description, field) if hand.description is not None else {}
    try:
        return cls(**overrides)
    except ValidationError as exc:
        raise InputError(hand.spec or hand.name, f"{field}: {validation_problem(exc)}") from None
