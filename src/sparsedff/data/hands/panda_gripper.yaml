# The Franka Panda parallel-jaw gripper of robosuite 1.5.2 (MIT): two slide joints, one per
# finger, each with its own position actuator; mesh collision plus a box pad on each finger.
# docs/hand.md ("Hand descriptions") explains every field; the root frame is right_gripper's.
format: sparsedff-hand/1
name: panda-gripper
mjcf: robosuite:models/assets/grippers/panda_gripper.xml
mjcf_install: pip install --no-deps robosuite==1.5.2
root_body: right_gripper
palm_normal: [0.0, 0.0, 1.0]      # the jaws close in front of the hand, along +z
finger_axis: [0.0, 1.0, 0.0]      # across the jaws (they slide along x)
couplings:
  # the two jaws move symmetrically (the MJCF drives each by its own servo)
  - {joint: finger_joint2, source: finger_joint1, coef: -1.0}
open_pose: {finger_joint1: 0.04, finger_joint2: -0.04}
close_direction: {finger_joint1: -1, finger_joint2: 1}
collision:
  meshes: fit
actuation:
  kp: 1000.0                      # N/m, the MJCF's own servo gain (the protocol's 3 is for hinges)
  squeeze: 0.02                   # m: the jaws are driven 2 cm past the pose
  squeeze_min_motion: 0.002       # m
# the jaws face each other across the gap by design: no self-penetration between them
self_collision_exclude:
  - [leftfinger, rightfinger]
  - [finger_joint1_tip, finger_joint2_tip]
  - [leftfinger, finger_joint2_tip]
  - [rightfinger, finger_joint1_tip]
fingers:
  left: leftfinger
  right: rightfinger
thumb: left                       # the opposing jaw
palm_links: [right_gripper]
fingertip_links: [finger_joint1_tip, finger_joint2_tip]
# 64 optimiser restarts instead of 16: the jaws must straddle the object at the right yaw, and 16
# restarts often miss the lower-energy pose that does (validation placements, --seed-offset 1100,
# the box, bowl and mug tasks of paper-rigid: SparseDFF 20 -> 27 and DFF 23 -> 29 of 35, the
# transfer 1.2-1.4x slower; docs/benchmark.md). --restarts N overrides it.
restarts: 64
demo_search:
  # a box is held across its thickness: from above, over its centre (from a side, the jaws reach
  # only the edge, and the box pivots in them: the side grasp stored before tilted box1 by 30
  # degrees in the lift and lifted box2 1/10 in paper-rigid; docs/benchmark.md)
  regions:
    box: {target_parts: [top], allowed_parts: [large_face, narrow_side]}
  # the aim point between the jaw pads: centred across and along, the pads 1-2.5 cm past it
  offset_x_m: [-0.005, 0.005]
  along_m: [-0.01, 0.01]
  standoff_m: [0.0, 0.015]
  perturb_joint_rad: 0.003        # joint units: 3 mm of jaw error (0.05 is for hinges, radians)
synergy:
  grasp:
    finger_joint1: [0.0, 0.0]     # close fully; the sweep stops at contact
  touch:
    finger_joint1: [0.02, 0.04]
