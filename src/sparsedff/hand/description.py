"""A hand as a data file: the ``sparsedff-hand/1`` description (YAML) and its loader.

A description names what the MJCF does not say: which body is the pose's ``wrist``, which
joints above it are locked, couplings the MJCF does not state, the open hand and how each
joint closes, the collision model (the MJCF's primitives, or primitives fitted to its collision
meshes), the query-point sampling, self-collision exclusions, the fingers, the palm and the
fingertips, and the demo search's finger shapes. Everything else (joint order, limits, tendon
and ``<equality joint>`` couplings, links, geometry) is read from the compiled MJCF by
:mod:`sparsedff.hand.mjcf`.

The built-in hands are files in ``sparsedff/data/hands/`` (:data:`BUILTIN_HANDS`); a user's hand
is a YAML file of the same format::

    format: sparsedff-hand/1
    name: my-hand
    mjcf: my_hand.xml               # relative to this file, or "package:path/in/package"
    root_body: palm
    palm_normal: [0, -1, 0]          # root frame
    fingers: {index: index_base, thumb: thumb_base}
    thumb: thumb

See ``docs/hand.md`` ("Hand descriptions") for every field.
"""

from __future__ import annotations

import fnmatch
import importlib.util
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from sparsedff.errors import InputError
from sparsedff.hand.surface_config import SurfaceSamplingConfig
from sparsedff.validation import file_error

T = TypeVar("T")

#: The ``format`` field of a hand description.
HAND_FORMAT = "sparsedff-hand/1"

#: The hand commands use when none is named (a built-in name, :mod:`sparsedff.hand.hands`).
DEFAULT_HAND = "shadow"

Vector3 = tuple[float, float, float]


class DeclaredCoupling(BaseModel):
    """A joint that follows another by a ratio the MJCF does not state as a tendon or an
    ``<equality joint>``: ``q[joint] = coef·q[source] + offset``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    joint: str
    """The dependent joint."""
    source: str
    """The joint it follows."""
    coef: float
    """Ratio ``dq[joint] / dq[source]``."""
    offset: float = 0.0
    """``q[joint]`` when ``q[source] = 0`` (joint units)."""


class CollisionModel(BaseModel):
    """Where the optimiser's collision primitives come from."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    meshes: Literal["box", "fit"] = "box"
    """How a colliding mesh geom becomes a primitive: ``box``, its axis-aligned bounding box in
    the geom frame (MuJoCo's ``geom_aabb``); ``fit``, the least-volume primitive among
    ``fit_kinds`` that contains the mesh (:mod:`sparsedff.hand.primitive_fit`)."""
    fit_kinds: tuple[Literal["capsule", "box"], ...] = ("capsule", "box")
    """Primitive kinds a fitted mesh may become."""
    exclude_geoms: tuple[str, ...] = ()
    """Colliding geoms left out of the primitives (and disabled in the simulation)."""

    @field_validator("fit_kinds")
    @classmethod
    def _some_kind(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        if not v:
            raise ValueError("needs at least one primitive kind")
        return v


class Actuation(BaseModel):
    """How the simulation drives this hand's joints, where it differs from the execution
    protocol's defaults (:class:`~sparsedff.sim.grasp_config.GraspConfig`), e.g. for slide
    joints, whose units are metres."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kp: float | None = Field(None, gt=0)
    """Gain of the joints' position servos (N·m/rad for hinges, N/m for slides; ``None``: the
    protocol's ``finger_kp``)."""
    squeeze: float | None = Field(None, ge=0)
    """Extra target of every squeezed joint in its closing direction, joint units (``None``:
    the protocol's ``squeeze_rad``)."""
    squeeze_min_motion: float | None = Field(None, ge=0)
    """Joints the closing moves less than this are not squeezed, joint units (``None``: the
    protocol's ``squeeze_min_motion_rad``)."""


class Synergy(BaseModel):
    """The demo search's finger shapes: the range each joint's target is drawn from.

    Keys are joint names or ``fnmatch`` patterns (``"*J3"``); an exact name wins over patterns,
    patterns are tried in file order. Coupled joints follow their source and need no entry.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    grasp: dict[str, tuple[float, float]] = Field(default_factory=dict)
    """Closed targets of a grasp (radians or metres)."""
    touch: dict[str, tuple[float, float]] = Field(default_factory=dict)
    """Targets of a touch (a caress, a pat): slightly curled fingers."""


class HandDescription(BaseModel):
    """A hand (``sparsedff-hand/1``). Link and joint names are the MJCF's."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    format: Literal["sparsedff-hand/1"]
    """The format tag."""
    name: str = Field(min_length=1)
    """The hand's name: the ``hand`` field of its pose files, and what ``--hand`` accepts."""
    mjcf: str = Field(min_length=1)
    """The MJCF (or URDF) file: a path relative to the description file, or
    ``package:path/inside/package`` for an installed package's asset (located without importing
    the package), e.g. ``robosuite:models/assets/grippers/inspire_right_hand.xml``."""
    mjcf_install: str | None = None
    """How to install the package ``mjcf`` names, for the error when it is missing."""
    root_body: str = Field(min_length=1)
    """The body whose frame is the pose's ``wrist``; it and everything below it is the hand."""
    palm_normal: Vector3 | None = None
    """Direction the palm faces in the root frame (the closing's palm advance moves along it;
    ``None``: no palm advance)."""
    finger_axis: Vector3 = (0.0, 0.0, 1.0)
    """Direction along the palm toward the fingertips in the root frame (the open hand; the
    part orthogonal to ``palm_normal`` is used). With ``palm_normal`` it fixes the hand's palm
    frame (:attr:`~sparsedff.hand.model.HandModel.R_root_palm`). For a gripper whose jaws point
    along the palm normal, a direction across the jaws' closing axis."""
    locked_joints: tuple[str, ...] = ()
    """Joints of the root body and its ancestors that pose files may carry (at a value within
    their range); they do not move the hand."""
    couplings: tuple[DeclaredCoupling, ...] = ()
    """Couplings beyond the MJCF's own tight two-joint fixed tendons and ``<equality joint>``
    constraints (which are read from it)."""
    coupling_tolerance: float = Field(0.25, gt=0)
    """A two-joint fixed tendon is a coupling when its range lets the dependent joint stray at
    most this far from the coupled value (joint units)."""
    open_pose: dict[str, float] = Field(default_factory=dict)
    """Joint values of the open hand; a joint not named is at 0 clipped into its range."""
    close_direction: dict[str, Literal[-1, 0, 1]] = Field(default_factory=dict)
    """How each joint closes (+1: towards its upper limit, −1: lower, 0: does not close); names
    or patterns as :class:`Synergy`. A joint not named closes away from the open pose (the
    execution's rule, ``sign(q − q_open)``)."""
    collision: CollisionModel = CollisionModel()
    """The collision model."""
    actuation: Actuation = Actuation()
    """How the simulation drives the joints."""
    keypoint_spacing_m: float = Field(0.015, gt=0)
    """Spacing of the self-penetration keypoints along primitive cores, metres."""
    self_collision_exclude: tuple[tuple[str, str], ...] = ()
    """Link pairs the self-penetration term ignores (beyond a link and its nearest ancestor
    with geometry, always ignored)."""
    query_points: SurfaceSamplingConfig | None = None
    """How the optimiser's query points are placed on this hand (``None``: the optimiser's own
    ``surface`` setting)."""
    restarts: int | None = Field(None, ge=1)
    """The optimiser's restarts B for this hand where the user sets none (``--restarts`` wins;
    ``None``: :class:`~sparsedff.hand.optimize.OptimizeConfig`'s 16)."""
    fingers: dict[str, str]
    """Finger name → its base link; a finger is its base and every link below it."""
    thumb: str | None = None
    """The finger that opposes the others (the demo search requires it to touch), if any."""
    palm_links: tuple[str, ...] = ()
    """Links that count as the palm for the touch criterion (default: the root body)."""
    fingertip_links: tuple[str, ...] = ()
    """The distal links (the field pictures' demo region lies around them; default: the
    tree's leaves)."""
    synergy: Synergy = Synergy()
    """Finger shapes of the demo search."""
    demo_search: dict[str, Any] = Field(default_factory=dict)
    """Settings of the grasp demo search that differ for this hand (fields of
    :class:`~sparsedff.sim.demo_config.DemoConfig`, e.g. the aim point's ranges in the palm
    frame, ``offset_x_m``, ``standoff_m``, ``along_m``)."""
    touch_search: dict[str, Any] = Field(default_factory=dict)
    """The same for the touch demo search (:class:`~sparsedff.sim.demo_config.TouchDemoConfig`)."""

    @model_validator(mode="after")
    def _consistent(self) -> HandDescription:
        if not self.fingers:
            raise ValueError("fingers: needs at least one finger")
        if self.thumb is not None and self.thumb not in self.fingers:
            raise ValueError(f"thumb: {self.thumb!r} is not one of the fingers ({', '.join(self.fingers)})")
        return self


def _package_file(spec: str, install: str | None = None) -> Path:
    """``package:path`` → the file inside the installed package (the package is not imported)."""
    package, _, inner = spec.partition(":")
    found = importlib.util.find_spec(package) if package.isidentifier() else None
    if found is None or not found.submodule_search_locations:
        how = f"; install it with `{install}`" if install else ""
        raise InputError("mjcf", f"package {package!r} is not installed (needed for {spec!r}){how}")
    return Path(next(iter(found.submodule_search_locations))).joinpath(*inner.split("/"))


def mjcf_path(description: HandDescription, base: Path | None) -> Path:
    """The MJCF file a description names (``base``: the description file's folder)."""
    value = description.mjcf
    head = value.partition(":")[0]
    if ":" in value and head.isidentifier() and len(head) > 1:
        path = _package_file(value, description.mjcf_install)
    else:
        path = Path(value)
        if not path.is_absolute() and base is not None:
            path = base / path
    if not path.is_file():
        raise InputError(path, "the hand's MJCF does not exist")
    return path


def read_description(path: str | Path) -> HandDescription:
    """Read and validate a ``sparsedff-hand/1`` file (one :class:`InputError` line on any problem)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such hand description")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise InputError(path, "expected a mapping (a sparsedff-hand/1 description)")
    if data.get("format") != HAND_FORMAT:
        raise InputError(path, f"format: expected {HAND_FORMAT!r}, got {data.get('format')!r}")
    try:
        return HandDescription.model_validate(data)
    except ValidationError as exc:
        raise file_error(path, exc) from None


def match_joints(names: tuple[str, ...], table: Mapping[str, T]) -> dict[str, T]:
    """Joint name → the value of its entry in ``table`` (exact names first, then the first
    matching ``fnmatch`` pattern in table order); joints without an entry are left out."""
    out: dict[str, T] = {}
    patterns = [k for k in table if k not in names]
    for n in names:
        if n in table:
            out[n] = table[n]
            continue
        for p in patterns:
            if fnmatch.fnmatchcase(n, p):
                out[n] = table[p]
                break
    return out
