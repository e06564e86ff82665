# The Shadow Hand of gymnasium-robotics (Apache-2.0), as the paper uses it: rooted at the palm,
# the two wrist joints locked. docs/hand.md ("Hand descriptions") explains every field.
format: sparsedff-hand/1
name: shadow
mjcf: gymnasium_robotics:envs/assets/adroit_hand/adroit_relocate.xml
root_body: palm                 # +z along the fingers, -y the palm normal, +x the thumb side
palm_normal: [0.0, -1.0, 0.0]
finger_axis: [0.0, 0.0, 1.0]
# WRJ1 (in wrist) and WRJ0 (in palm) sit above the root frame: the palm pose contains them.
locked_joints: [WRJ1, WRJ0]
# J0 follows J1 through the MJCF's fixed tendons (read from it); nothing declared here.
collision:
  meshes: box                   # the MJCF has primitives; it has no colliding meshes
  # the 1 mm placeholder boxes of the geometry-less thumb bodies
  exclude_geoms: [V_thbase, V_thhub]
keypoint_spacing_m: 0.015
fingers:
  first: ffknuckle
  middle: mfknuckle
  ring: rfknuckle
  little: lfmetacarpal
  thumb: thbase
thumb: thumb
palm_links: [palm]
fingertip_links: [ffdistal, mfdistal, rfdistal, lfdistal, thdistal]
synergy:
  # Closed targets of the demo search: J3 spread, J2 proximal, J1 middle flexion (J0 follows
  # J1); the thumb rotates into opposition (THJ4, THJ3) and curls (THJ1, THJ0 toward -).
  grasp:
    LFJ4: [0.0, 0.5]
    THJ4: [0.6, 1.047]
    THJ3: [0.6, 1.3]
    THJ2: [-0.26, 0.26]
    THJ1: [-0.5, 0.5]
    THJ0: [-1.0, 0.0]
    "*J3": [-0.2, 0.2]
    "*J2": [0.9, 1.5]
    "*J1": [0.6, 1.4]
  # A touch (a caress, a pat): slightly curled fingers, the thumb along the palm.
  touch:
    LFJ4: [0.0, 0.3]
    THJ4: [0.0, 0.8]
    THJ3: [0.0, 0.6]
    THJ2: [-0.2, 0.2]
    THJ1: [-0.3, 0.3]
    THJ0: [-0.5, 0.0]
    "*J3": [-0.2, 0.2]
    "*J2": [0.0, 0.8]
    "*J1": [0.0, 0.8]
