"""The hand: kinematics from a MuJoCo-compiled MJCF, query points, energies and pose files.

* :mod:`~sparsedff.hand.model` — :class:`HandModel` (batched torch FK ``T_world_link``
  ``(B, L, 4, 4)``, joints, limits, tendon couplings, collision primitives, visual meshes,
  keypoints).
* :mod:`~sparsedff.hand.description` — the ``sparsedff-hand/1`` description (YAML) of a hand;
  :mod:`~sparsedff.hand.hands` — the built-in hands by name (``shadow``, ``inspire``,
  ``panda-gripper``) and :func:`load_hand`; :func:`shadow_hand` is the default hand.
* :mod:`~sparsedff.hand.mjcf` — reading a hand from a MuJoCo-compiled MJCF (links, joints,
  couplings, geometry).
* :mod:`~sparsedff.hand.geometry` — geometry in link frames: collision primitives, meshes,
  points, keypoints.
* :mod:`~sparsedff.hand.surface` — query points on the hand's surface, denser on the fingers.
* :mod:`~sparsedff.hand.energy` — :class:`GraspEnergy`, the energy the optimiser minimises,
  its terms and their paper weights (the penetration term in :mod:`~sparsedff.hand.penetration`).
* :mod:`~sparsedff.hand.pose` — :class:`HandPose` and the ``sparsedff-hand-pose/1`` JSON file.
* :mod:`~sparsedff.hand.init` — where the restarts start (:func:`initial_poses`).
* :mod:`~sparsedff.hand.optimize` — the batched optimisation (:func:`optimize_grasp`; its
  Adam and successive halving in :mod:`~sparsedff.hand.schedule`, its result in
  :mod:`~sparsedff.hand.result`).

See ``docs/hand.md``.
"""

from sparsedff.hand.energy import (
    EnergyTerms,
    EnergyWeights,
    GraspEnergy,
    e_feature,
    e_joint_limits,
    e_self_penetration,
    e_surface_distance,
)
from sparsedff.hand.geometry import PRIMITIVE_TYPES, CollisionPrimitives, LinkMesh, LinkPoints, PosedPrimitives
from sparsedff.hand.init import InitConfig, InitialPoses, initial_poses
from sparsedff.hand.description import HandDescription, read_description
from sparsedff.hand.hands import BUILTIN_HANDS, load_hand, shadow_hand
from sparsedff.hand.mjcf import Coupling, JointInfo
from sparsedff.hand.model import HandModel
from sparsedff.hand.optimize import (
    OptimizeConfig,
    optimize_grasp,
    query_points,
    source_distances,
    source_features,
)
from sparsedff.hand.penetration import e_penetration, signed_distance
from sparsedff.hand.pose import POSE_FORMAT, HandPose, read_pose
from sparsedff.hand.result import OptimizeResult
from sparsedff.hand.surface import sample_query_points
from sparsedff.hand.surface_config import SurfaceSamplingConfig

__all__ = [
    "PRIMITIVE_TYPES",
    "POSE_FORMAT",
    "BUILTIN_HANDS",
    "CollisionPrimitives",
    "Coupling",
    "EnergyTerms",
    "EnergyWeights",
    "GraspEnergy",
    "HandDescription",
    "HandModel",
    "HandPose",
    "InitConfig",
    "InitialPoses",
    "JointInfo",
    "LinkMesh",
    "LinkPoints",
    "OptimizeConfig",
    "OptimizeResult",
    "PosedPrimitives",
    "SurfaceSamplingConfig",
    "e_feature",
    "e_joint_limits",
    "e_penetration",
    "e_self_penetration",
    "e_surface_distance",
    "initial_poses",
    "load_hand",
    "optimize_grasp",
    "query_points",
    "read_description",
    "read_pose",
    "sample_query_points",
    "shadow_hand",
    "signed_distance",
    "source_distances",
    "source_features",
]
