"""Benchmark suites (DESIGN §3.6): which demo goes to which target, how often, and where.

A suite is a YAML file::

    suite: paper-rigid
    tasks:
      - name: bowl1_to_mug
        demo:   {object: bowl1}          # library name or mesh path; pose fields as in `sim scene`
        target: {object: mug}
        trials: 10
        seed: 0
        placement: {x: [-0.08, 0.08], y: [-0.08, 0.08], yaw_deg: [0, 360]}

The built-in suites ``paper-rigid`` and ``paper-deformable`` mirror the paper's Tables 1 and 2
task by task (package data ``sparsedff/data/suites/*.yaml``, with the paper's real-robot
success rates under ``paper:``); ``paper`` is both. ``paper-beyond`` holds the paper's §4.2
contact poses (``action: touch``: head caressing, butt patting; the paper reports no rates for
them). ``rigid-reposing`` moves box1, mug, bowl1
and drill to random poses, for the pose-accuracy figures. A user's suite names its own mesh
paths (relative to the YAML file) the same way. The demo grasp of a task is, in this order,
``demo.pose`` (a pose file, relative to the YAML file), the stored demo of a library object
on its canonical source scene, or one searched in simulation (:func:`sparsedff.sim.demo_search.synthesize_demo`).

Each trial draws the target's placement from ``placement`` with the seed
``(task.seed, trial)``: x and y offsets and a yaw, a fresh articulation for the toys (unless
``articulate: false``) and, for a scene with clutter, a fresh clutter layout. Every method sees
the same target scenes.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from sparsedff.errors import InputError
from sparsedff.sim.tabletop import SceneRequest
from sparsedff.validation import file_error

#: The built-in suites (files ``sparsedff/data/suites/<name>.yaml``); ``paper`` = the paper's
#: Tables 1 and 2; ``paper-beyond`` = its §4.2 touches; ``rigid-reposing`` = issue 4's
#: pose-accuracy targets.
BUILTIN_SUITES = ("paper-rigid", "paper-deformable", "paper-beyond", "rigid-reposing")
SUITE_ALIASES = {"paper": ("paper-rigid", "paper-deformable")}

Range = Annotated[tuple[float, float], Field(description="[low, high]")]


class ObjectSpec(BaseModel):
    """An object on the table: the part of ``sim scene``'s options that a task fixes."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    object: str
    """Library name or a mesh path (relative paths are relative to the suite file)."""
    scale: float = Field(1.0, gt=0)
    position: tuple[float, float] = (0.0, 0.0)
    """x, y of the object before settling, metres."""
    yaw_deg: float = 0.0
    articulation: int | None = None
    """Articulation seed of a toy (the demo's default: 0, the canonical source pose)."""
    clutter: int | None = Field(None, ge=0)
    """Distractors (``None``: the library default, 4 for ``monkey_scene``)."""
    pose: str | None = None
    """Demo only: a demo hand-pose JSON on this scene (relative to the suite file)."""
    mass_kg: float | None = Field(None, gt=0, allow_inf_nan=False)
    """A mesh's mass, kg (default: 500 kg/m³ × its volume, clamped to 0.05–1.5 kg; docs/objects.md)."""
    density: float | None = Field(None, gt=0, allow_inf_nan=False)
    """A mesh's density, kg/m³ (not with ``mass_kg``)."""

    @model_validator(mode="after")
    def _one_mass(self) -> ObjectSpec:
        if self.mass_kg is not None and self.density is not None:
            raise ValueError("give mass_kg or density, not both")
        return self

    @property
    def mass_fields(self) -> dict[str, float]:
        """The :class:`~sparsedff.sim.tabletop.SceneRequest` fields of the mass (none when unset)."""
        return {k: v for k, v in (("mass_kg", self.mass_kg), ("density", self.density)) if v is not None}


class Placement(BaseModel):
    """The random placement of the target in each trial."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    x: Range = (-0.08, 0.08)
    y: Range = (-0.08, 0.08)
    yaw_deg: Range = (0.0, 360.0)
    articulate: bool = True
    """Draw a new articulation for articulated toys in every trial."""

    @field_validator("x", "y", "yaw_deg")
    @classmethod
    def _ordered(cls, r: tuple[float, float]) -> tuple[float, float]:
        if not (np.isfinite(r).all() and r[0] <= r[1]):
            raise ValueError(f"expected finite [low, high] with low ≤ high, got {list(r)}")
        return r


class TaskSpec(BaseModel):
    """One row of a paper table: a demo object, a target object, and its trials."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    action: Literal["grasp", "touch"] = "grasp"
    """``grasp``: the lift test (:mod:`sparsedff.sim.grasp`); ``touch``: a contact pose judged
    by the body part it touches (:mod:`sparsedff.sim.touch`, paper §4.2)."""
    part: str | None = None
    """The body part a ``touch`` task aims at, on the demo and the target toy (``head``, ``rear``)."""
    demo: ObjectSpec
    target: ObjectSpec
    trials: int = Field(10, gt=0)
    seed: int = 0
    placement: Placement = Placement()
    paper: dict[str, float] = Field(default_factory=dict)
    """The paper's real-robot success rate per method (0–1), shown beside ours."""

    @model_validator(mode="after")
    def _demo_only_pose(self) -> TaskSpec:
        if self.target.pose is not None:
            raise ValueError("target.pose: a pose is given for the demo only")
        if (self.action == "touch") != (self.part is not None):
            raise ValueError("part: a touch task names the body part it touches, a grasp task none")
        return self


class Suite(BaseModel):
    """A benchmark suite: tasks with their trials."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    suite: str
    tasks: list[TaskSpec] = Field(min_length=1)
    root: Path | None = Field(None, exclude=True)
    """The directory of the suite file (relative mesh and pose paths start here)."""

    @model_validator(mode="after")
    def _unique(self) -> Suite:
        names = [t.name for t in self.tasks]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"task names must be unique, repeated: {', '.join(dup)}")
        return self

    def resolve(self, path: str) -> str:
        """A library name unchanged; a mesh or pose path made absolute against :attr:`root`."""
        from sparsedff.sim.objects import LIBRARY_NAMES

        if path in LIBRARY_NAMES or Path(path).is_absolute() or self.root is None:
            return path
        return str((self.root / path).resolve())


def _builtin_path(name: str) -> Path:
    return Path(str(importlib.resources.files("sparsedff").joinpath("data", "suites", f"{name}.yaml")))


def load_suite(name_or_path: str | Path) -> Suite:
    """A built-in suite by name (``paper`` joins the built-ins) or a suite YAML file.

    Raises:
        InputError: naming the file, for a missing or malformed file, an invalid field, an
            unknown library object, a missing or unreadable mesh or a missing pose file.
    """
    text = str(name_or_path)
    if text in SUITE_ALIASES:
        parts = [load_suite(n) for n in SUITE_ALIASES[text]]
        return Suite(suite=text, tasks=[t for s in parts for t in s.tasks], root=parts[0].root)
    path = _builtin_path(text) if text in BUILTIN_SUITES else Path(text)
    return parse_suite(path)


def parse_suite(path: Path) -> Suite:
    """Read and validate a suite YAML file (never executes anything: ``yaml.safe_load``)."""
    import yaml

    from sparsedff.sim.meshes import load_mesh_object
    from sparsedff.sim.objects import LIBRARY_NAMES, make_object

    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read ({exc})") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(path, f"malformed YAML{where}") from None
    if not isinstance(data, dict):
        raise InputError(path, "expected a mapping with 'suite' and 'tasks'")
    try:
        suite = Suite.model_validate({**data, "root": path.parent.resolve()})
    except ValidationError as exc:
        raise file_error(path, exc) from None
    for i, task in enumerate(suite.tasks):
        for role, spec in (("demo", task.demo), ("target", task.target)):
            resolved = suite.resolve(spec.object)
            if resolved in LIBRARY_NAMES:
                if spec.mass_fields:
                    raise InputError(path, f"tasks.{i}.{role}.{next(iter(spec.mass_fields))}: for a mesh file; "
                                           f"{spec.object!r} has its own mass")
                if task.part is not None and task.part not in {r.name for r in make_object(resolved).regions}:
                    raise InputError(path, f"tasks.{i}.{role}.object: {spec.object!r} has no body part {task.part!r}")
                continue
            if task.part is not None:
                raise InputError(path, f"tasks.{i}.{role}.object: a mesh file has no named body parts")
            if not Path(resolved).is_file():
                kind = "mesh file not found" if Path(spec.object).suffix else "not a library object or a mesh file"
                raise InputError(path, f"tasks.{i}.{role}.object: {spec.object!r}: {kind}")
            try:  # read now, so that a bad mesh fails before any output is written
                load_mesh_object(Path(resolved), spec.scale, spec.mass_kg, spec.density)
            except InputError as exc:
                raise InputError(path, f"tasks.{i}.{role}.object: {exc.source}: {exc.problem}") from None
        if task.demo.pose is not None and not Path(suite.resolve(task.demo.pose)).is_file():
            raise InputError(path, f"tasks.{i}.demo.pose: {task.demo.pose!r}: file not found")
    return suite


def _articulated(obj: str) -> bool:
    from sparsedff.sim.objects import LIBRARY_NAMES, make_object

    return obj in LIBRARY_NAMES and make_object(obj).articulated


def source_request(suite: Suite, task: TaskSpec, width: int = 640, height: int = 480) -> SceneRequest:
    """The task's source scene: the demo object at its given pose (toys at articulation 0).

    For a library object at the default pose this is
    :func:`sparsedff.sim.demo_store.canonical_source_request`, the scene its stored demo was made on.
    """
    d = task.demo
    articulation = d.articulation if d.articulation is not None else (0 if _articulated(d.object) else None)
    return SceneRequest(
        object=suite.resolve(d.object), scale=d.scale, position=None if d.position == (0.0, 0.0) else (*d.position, 0.0),
        yaw_deg=d.yaw_deg,
        articulation=articulation, clutter=d.clutter, width=width, height=height, **d.mass_fields,
    )


def target_request(
    suite: Suite, task: TaskSpec, trial: int, width: int = 640, height: int = 480, depth_noise_m: float | None = None
) -> SceneRequest:
    """The target scene of trial ``trial``: the placement drawn with seed ``(task.seed, trial)``
    (the same for every method)."""
    rng = np.random.default_rng([task.seed, trial])
    p, t = task.placement, task.target
    x = t.position[0] + rng.uniform(*p.x)
    y = t.position[1] + rng.uniform(*p.y)
    yaw = t.yaw_deg + rng.uniform(*p.yaw_deg)
    draw = int(rng.integers(1, 2**31 - 1))
    articulation = t.articulation
    if p.articulate and _articulated(t.object):
        articulation = draw
    fields = dict(
        object=suite.resolve(t.object), scale=t.scale, position=(float(x), float(y), 0.0), yaw_deg=float(yaw % 360.0),
        articulation=articulation, clutter=t.clutter, seed=draw % 100_000, width=width, height=height,
        **t.mass_fields,
    )
    if depth_noise_m is not None:
        fields["depth_noise_m"] = depth_noise_m
    return SceneRequest(**fields)


def has_clutter(request: SceneRequest) -> bool:
    """Whether the scene holds distractors or companions (then the method gets no object mask,
    as in the paper's multi-object scenes, and removes the table by RANSAC instead)."""
    from sparsedff.sim.tabletop import extra_count

    return extra_count(request) > 0

