"""Hand poses and their JSON file (DESIGN §3.3, a contract).

```json
{"format": "sparsedff-hand-pose/1", "hand": "shadow",
 "wrist": {"position": [x, y, z], "quaternion_wxyz": [w, x, y, z]},
 "joints": {"<joint>": 0.0, "...": 0.0}}
```

``wrist`` is the world pose of the hand's root frame (the ``palm`` body for the Shadow Hand),
metres; joint angles are radians (slides metres) under their MJCF names. A result adds the
optional fields ``energy`` (``total``, ``feature``, ``penetration``, ``self_penetration``,
``joint_limits``), ``restarts`` (the final energy of each), ``iterations``, ``timing_s`` (per
stage) and ``inputs`` (model and scene paths). Fields this module does not know are kept in
:attr:`HandPose.extra` and written back unchanged.

Reading checks the structure (:func:`read_pose`); :meth:`HandPose.validate` checks a pose
against a :class:`~sparsedff.hand.model.HandModel`:

* every joint of the model's joint vector must be present, and no name may be unknown;
* a locked joint (the Shadow Hand's wrist joints) may appear; its value must lie inside its range
  (0 is the canonical value). It does not move the hand: the wrist pose is the root frame's
  pose, which already contains the locked joints. Writers leave locked joints out;
* numbers must be finite; the quaternion must be non-zero and is normalised;
* joints outside their limits are an error, or with ``clamp=True`` are clamped and reported
  in the returned warning list (a tolerance of 1e-6 absorbs round-off);
* a coupled joint far from its coupling (beyond the tendon's tolerance) is a warning.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from sparsedff.atomic import atomic_file
from sparsedff.errors import InputError
from sparsedff.hand.description import DEFAULT_HAND
from sparsedff.transforms import matrix_to_quat_np, quat_to_matrix_np

if TYPE_CHECKING:
    from sparsedff.hand.model import HandModel

FloatArray = npt.NDArray[np.float64]

POSE_FORMAT = "sparsedff-hand-pose/1"

#: Slack on joint limits, radians (or metres), so that values written at a limit read back.
LIMIT_TOLERANCE = 1e-6

_KNOWN = ("format", "hand", "wrist", "joints", "energy", "restarts", "iterations", "timing_s", "inputs")


@dataclass(frozen=True, eq=False)
class HandPose:
    """A hand pose: root-frame (``wrist``) pose in the world plus joint values.

    Attributes:
        position: (3,) float64 world position of the root frame, metres.
        quaternion_wxyz: (4,) float64 unit quaternion of the root frame, ``R_world_root``.
        joints: joint name → value (radians for hinges, metres for slides).
        hand: the hand's name (``"shadow"`` for the default hand).
        energy: optional energies of a result (``total``, ``feature``, ...).
        restarts: optional final energy of each restart.
        iterations: optional number of optimisation iterations.
        timing_s: optional seconds per stage.
        inputs: optional input paths (model, scene).
        extra: any other top-level fields, kept verbatim.
    """

    position: FloatArray
    quaternion_wxyz: FloatArray
    joints: dict[str, float]
    hand: str = DEFAULT_HAND
    energy: dict[str, float] | None = None
    restarts: list[float] | None = None
    iterations: int | None = None
    timing_s: dict[str, float] | None = None
    inputs: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    # ---------------------------------------------------------------- arrays

    @property
    def rotation(self) -> FloatArray:
        """(3, 3) ``R_world_root``."""
        return quat_to_matrix_np(self.quaternion_wxyz)

    @classmethod
    def from_arrays(
        cls,
        hand: HandModel,
        position: npt.ArrayLike,
        rotation: npt.ArrayLike,
        q: npt.ArrayLike,
        **fields: Any,
    ) -> HandPose:
        """Build a pose from a root position (3,), rotation (3, 3) and joint vector (J,).

        ``fields`` sets the optional result fields (``energy=...``, ``extra=...``).
        """
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        if q.shape[0] != hand.num_joints:
            raise ValueError(f"q must have {hand.num_joints} entries, got {q.shape[0]}")
        return cls(
            position=np.asarray(position, dtype=np.float64).reshape(3).copy(),
            quaternion_wxyz=matrix_to_quat_np(rotation),
            joints={n: float(v) for n, v in zip(hand.joint_names, q, strict=True)},
            hand=hand.name,
            **fields,
        )

    def to_arrays(self, hand: HandModel) -> tuple[FloatArray, FloatArray, FloatArray]:
        """→ root position (3,), rotation (3, 3), joint vector (J,) in ``hand``'s order.

        Raises ``KeyError`` for a missing joint; call :meth:`validate` first for a clear error.
        """
        q = np.asarray([self.joints[n] for n in hand.joint_names], dtype=np.float64)
        return self.position.copy(), self.rotation, q

    # ---------------------------------------------------------------- validation

    def validate(
        self, hand: HandModel, source: str | Path = "hand pose", *, clamp: bool = False
    ) -> tuple[HandPose, list[str]]:
        """Check the pose against a hand; return the (clamped, normalised) pose and warnings.

        Raises :class:`InputError` naming ``source`` for a wrong hand name, unknown or missing
        joints, non-finite values, a zero quaternion, or (without ``clamp``) joints outside
        their limits.
        """
        if self.hand != hand.name:
            raise InputError(source, f"pose is for hand {self.hand!r}, not {hand.name!r} (--hand {self.hand} if it is a built-in hand)")
        if not np.all(np.isfinite(self.position)) or not np.all(np.isfinite(self.quaternion_wxyz)):
            raise InputError(source, "wrist: non-finite number")
        norm = float(np.linalg.norm(self.quaternion_wxyz))
        if norm < 1e-12:
            raise InputError(source, "wrist.quaternion_wxyz: zero quaternion")
        warnings: list[str] = []
        if abs(norm - 1.0) > 1e-3:
            warnings.append(f"wrist.quaternion_wxyz had norm {norm:.6g}; normalised")
        known = set(hand.joint_names) | set(hand.locked_joint_names)
        unknown = [n for n in self.joints if n not in known]
        if unknown:
            raise InputError(source, f"joints: unknown joint(s) {', '.join(sorted(unknown))} for hand {hand.name!r}")
        missing = [n for n in hand.joint_names if n not in self.joints]
        if missing:
            raise InputError(source, f"joints: missing {', '.join(missing)}")
        bad = [n for n, v in self.joints.items() if not math.isfinite(v)]
        if bad:
            raise InputError(source, f"joints.{bad[0]}: non-finite number")

        limits = {j.name: (j.lower, j.upper) for j in (*hand.joints, *hand.locked)}
        joints = dict(self.joints)
        for n, v in self.joints.items():
            lo, hi = limits[n]
            if lo - LIMIT_TOLERANCE <= v <= hi + LIMIT_TOLERANCE:
                continue
            kind = "locked joint" if n in hand.locked_joint_names else "joint"
            text = f"{kind} {n} = {v:.6g} is outside its range [{lo:.6g}, {hi:.6g}]"
            if not clamp:
                raise InputError(source, f"joints.{n}: {text}")
            joints[n] = float(min(max(v, lo), hi))
            warnings.append(f"{text}; clamped to {joints[n]:.6g}")
        for c in hand.couplings:
            expected = c.coef * joints[c.source] + c.offset
            if abs(joints[c.joint] - expected) > c.tolerance:
                warnings.append(
                    f"joint {c.joint} = {joints[c.joint]:.6g} is {abs(joints[c.joint] - expected):.3g} from "
                    f"its coupling {c.coef:.6g}·{c.source} (tendon {c.tendon} allows {c.tolerance:.3g})"
                )
        pose = replace(self, quaternion_wxyz=self.quaternion_wxyz / norm, joints=joints)
        return pose, warnings

    # ---------------------------------------------------------------- JSON

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the file format (optional fields only where set)."""
        out: dict[str, Any] = {
            "format": POSE_FORMAT,
            "hand": self.hand,
            "wrist": {
                "position": [float(v) for v in self.position],
                "quaternion_wxyz": [float(v) for v in self.quaternion_wxyz],
            },
            "joints": {n: float(v) for n, v in self.joints.items()},
        }
        for key in ("energy", "restarts", "iterations", "timing_s", "inputs"):
            value = getattr(self, key)
            if value is not None:
                out[key] = value
        for key, value in self.extra.items():
            out.setdefault(key, value)
        return out

    @classmethod
    def from_dict(cls, data: Any, source: str | Path = "hand pose") -> HandPose:
        """Parse the JSON object; raises :class:`InputError` naming ``source`` on a bad structure."""
        if not isinstance(data, dict):
            raise InputError(source, "expected a JSON object")
        fmt = data.get("format")
        if fmt != POSE_FORMAT:
            raise InputError(source, f"format: expected {POSE_FORMAT!r}, got {fmt!r}")
        hand = data.get("hand")
        if not isinstance(hand, str) or not hand:
            raise InputError(source, "hand: expected a hand name")
        wrist = data.get("wrist")
        if not isinstance(wrist, dict):
            raise InputError(source, "wrist: expected an object with position and quaternion_wxyz")
        position = _numbers(wrist.get("position"), 3, "wrist.position", source)
        quaternion = _numbers(wrist.get("quaternion_wxyz"), 4, "wrist.quaternion_wxyz", source)
        joints_raw = data.get("joints")
        if not isinstance(joints_raw, dict):
            raise InputError(source, "joints: expected an object of joint name → radians")
        joints = {str(n): _number(v, f"joints.{n}", source) for n, v in joints_raw.items()}

        energy = data.get("energy")
        if energy is not None:
            if not isinstance(energy, dict):
                raise InputError(source, "energy: expected an object of term → value")
            energy = {str(k): _number(v, f"energy.{k}", source) for k, v in energy.items()}
        restarts = data.get("restarts")
        if restarts is not None:
            if not isinstance(restarts, list):
                raise InputError(source, "restarts: expected a list of energies")
            restarts = [_number(v, f"restarts[{i}]", source) for i, v in enumerate(restarts)]
        iterations = data.get("iterations")
        if iterations is not None and (isinstance(iterations, bool) or not isinstance(iterations, int)):
            raise InputError(source, "iterations: expected an integer")
        timing = data.get("timing_s")
        if timing is not None:
            if not isinstance(timing, dict):
                raise InputError(source, "timing_s: expected an object of stage → seconds")
            timing = {str(k): _number(v, f"timing_s.{k}", source) for k, v in timing.items()}
        inputs = data.get("inputs")
        if inputs is not None and not isinstance(inputs, dict):
            raise InputError(source, "inputs: expected an object")
        return cls(
            position=position,
            quaternion_wxyz=quaternion,
            joints=joints,
            hand=hand,
            energy=energy,
            restarts=restarts,
            iterations=iterations,
            timing_s=timing,
            inputs=inputs,
            extra={k: v for k, v in data.items() if k not in _KNOWN},
        )

    def write(self, path: str | Path) -> None:
        """Write the JSON file atomically (a temporary sibling, then a rename).

        Raises ``ValueError`` for a non-finite number (JSON has none) before touching the file.
        """
        text = json.dumps(self.to_dict(), indent=2, allow_nan=False)
        with atomic_file(Path(path)) as tmp:
            tmp.write_text(text + "\n", encoding="utf-8")


def read_pose(
    path: str | Path, hand: HandModel | None = None, *, clamp: bool = False
) -> tuple[HandPose, list[str]]:
    """Read a hand pose file and, given a hand, validate it (:meth:`HandPose.validate`).

    Returns the pose and the list of warnings (empty without a hand). Every problem is an
    :class:`InputError` naming the file.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read: {exc}") from None
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise InputError(path, f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except ValueError as exc:
        raise InputError(path, str(exc)) from None
    pose = HandPose.from_dict(data, path)
    if hand is None:
        return pose, []
    return pose.validate(hand, path, clamp=clamp)


def _reject_constant(name: str) -> float:
    raise ValueError(f"non-finite number {name} (JSON has no NaN or Infinity)")


def _number(value: Any, where: str, source: str | Path) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(source, f"{where}: expected a number, got {json.dumps(value)}")
    out = float(value)
    if not math.isfinite(out):
        raise InputError(source, f"{where}: non-finite number")
    return out


def _numbers(value: Any, n: int, where: str, source: str | Path) -> FloatArray:
    if not isinstance(value, list) or len(value) != n:
        raise InputError(source, f"{where}: expected a list of {n} numbers")
    return np.asarray([_number(v, f"{where}[{i}]", source) for i, v in enumerate(value)], dtype=np.float64)
