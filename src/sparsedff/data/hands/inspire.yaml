# The Inspire dexterous hand (right) of robosuite 1.5.2 (MIT): 12 hinge joints, each with its
# own position actuator, mesh-only collision. docs/hand.md ("Hand descriptions") explains
# every field; the root frame is r_palm's.
format: sparsedff-hand/1
name: inspire
mjcf: robosuite:models/assets/grippers/inspire_right_hand.xml
mjcf_install: pip install --no-deps robosuite==1.5.2
root_body: r_palm
palm_normal: [-1.0, 0.0, 0.0]        # the fingers flex toward -x
finger_axis: [0.0, -1.0, 0.0]
collision:
  meshes: fit               # each link's collision mesh becomes its least-volume capsule or box
fingers:
  thumb: r_thumb
  index: r_index
  middle: r_middle
  ring: r_ring
  little: r_pinky
thumb: thumb
palm_links: [r_palm]
fingertip_links: [r_thumb_distal, r_index_distal, r_middle_distal, r_ring_distal, r_pinky_distal]
close_direction:
  "*": 1                    # every joint closes toward its upper limit (all ranges start at 0)
demo_search:
  # the drill's handle is narrow for this hand: 4000 candidates per seed find 16 lifts, one on
  # the handle, none robust (3 seeds)
  max_candidates: 12000
synergy:
  grasp:
    joint_r_thumb_proximal_1: [0.9, 1.3]   # the thumb rotates into opposition
    joint_r_thumb_proximal_2: [0.2, 0.6]
    joint_r_thumb_middle: [0.2, 0.6]
    joint_r_thumb_distal: [0.2, 0.7]
    "*_proximal": [0.8, 1.5]
    "*_distal": [0.6, 1.6]
  touch:
    joint_r_thumb_proximal_1: [0.0, 0.6]
    joint_r_thumb_proximal_2: [0.0, 0.3]
    joint_r_thumb_middle: [0.0, 0.3]
    joint_r_thumb_distal: [0.0, 0.3]
    "*_proximal": [0.0, 0.5]
    "*_distal": [0.0, 0.5]
