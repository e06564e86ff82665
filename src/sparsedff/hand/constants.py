"""The defaults that name parts of the Shadow Hand; everything else is read from the model.

This is the only place in the package that spells out Shadow Hand names. Joint order, limits,
couplings, link names and collision geometry all come from the MuJoCo-compiled MJCF (see
:class:`sparsedff.hand.model.HandModel`).
"""

from __future__ import annotations

#: The ``hand`` field of a hand pose file (DESIGN §3.3) for the default hand.
SHADOW_HAND_NAME = "shadow"

#: Installed package that ships the Shadow Hand (Apache-2.0) and the MJCF inside it.
SHADOW_PACKAGE = "gymnasium_robotics"
SHADOW_MJCF = ("envs", "assets", "adroit_hand", "adroit_relocate.xml")

#: The hand's root frame: the pose file's ``wrist`` is the world pose of this body
#: (+z along the fingers, -y palm normal, +x thumb side).
SHADOW_ROOT_BODY = "palm"

#: The palm normal in the root frame: the direction the palm faces and the fingers flex to.
SHADOW_PALM_NORMAL = (0.0, -1.0, 0.0)

#: Hand joints that are not optimised. WRJ1 (in ``wrist``) and WRJ0 (in ``palm``) sit above the
#: root frame, so the palm pose already contains them: they are locked, as in the paper.
SHADOW_LOCKED_JOINTS = ("WRJ1", "WRJ0")

#: Collision geoms left out of the hand's primitives: the 1 mm placeholder boxes of the
#: geometry-less thumb bodies (DESIGN §6.1).
SHADOW_EXCLUDED_COLLISION_GEOMS = ("V_thbase", "V_thhub")
