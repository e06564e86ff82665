"""Fixtures for the hand tests: the Shadow Hand and a small two-finger gripper MJCF."""

from __future__ import annotations

from pathlib import Path

import pytest

from sparsedff.hand.hands import shadow_hand
from sparsedff.hand.model import HandModel

#: A gripper with slides, a two-joint body, a hinge with ``ref`` and an off-centre anchor,
#: all primitive types, a non-colliding visual geom, and a tendon that couples the slides.
GRIPPER_XML = """
<mujoco model="gripper">
  <compiler angle="radian"/>
  <worldbody>
    <body name="mount" pos="0.1 0.2 0.3" euler="0.3 -0.2 0.5">
      <joint name="mount_x" type="slide" axis="1 0 0"/>
      <joint name="mount_rot" type="hinge" axis="0 0 1"/>
      <geom name="mount_geom" type="sphere" size="0.02"/>
      <body name="base" pos="0 0 0.05" quat="0.9 0.1 0.3 0.2">
        <joint name="base_roll" type="hinge" axis="0 1 0" range="-0.5 0.5"/>
        <geom name="base_box" type="box" size="0.04 0.02 0.01"/>
        <geom name="base_vis" type="sphere" size="0.01" contype="0" conaffinity="0" pos="0 0 0.02"/>
        <body name="left" pos="0.02 0 0.02">
          <joint name="left_slide" type="slide" axis="1 0 0" range="-0.01 0.03"/>
          <geom name="left_pad" type="box" size="0.005 0.01 0.02" pos="0 0 0.02"/>
          <body name="left_tip" pos="0 0 0.04" euler="0.1 0.2 0.3">
            <joint name="left_tip_hinge" type="hinge" axis="1 1 0" pos="0 0 0.005" range="-1 1" ref="0.2"/>
            <joint name="left_tip_twist" type="hinge" axis="0 0 1" pos="0.001 0.002 0" range="-1 1"/>
            <geom name="left_tip_cap" type="capsule" size="0.006 0.01" pos="0 0 0.01"/>
          </body>
        </body>
        <body name="right" pos="-0.02 0 0.02">
          <joint name="right_slide" type="slide" axis="-1 0 0" range="-0.01 0.03"/>
          <geom name="right_pad" type="capsule" fromto="0 0 0 0 0.01 0.04" size="0.006"/>
          <geom name="right_ell" type="ellipsoid" size="0.01 0.005 0.008" pos="0 0 0.045"/>
          <geom name="right_cyl" type="cylinder" size="0.004 0.006" pos="0 0.01 0.02" euler="0.5 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="couple" range="-0.0001 0.0001">
      <joint joint="right_slide" coef="1"/>
      <joint joint="left_slide" coef="-1"/>
    </fixed>
    <fixed name="loose" range="-0.5 0.5">
      <joint joint="left_tip_hinge" coef="1"/>
      <joint joint="left_tip_twist" coef="1"/>
    </fixed>
  </tendon>
</mujoco>
"""


@pytest.fixture(scope="session")
def shadow() -> HandModel:
    return shadow_hand()


@pytest.fixture(scope="session")
def gripper_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("gripper") / "gripper.xml"
    path.write_text(GRIPPER_XML)
    return path


@pytest.fixture(scope="session")
def gripper(gripper_path: Path) -> HandModel:
    return HandModel.from_mjcf(gripper_path, root_body="base", locked_joints=("base_roll",))
