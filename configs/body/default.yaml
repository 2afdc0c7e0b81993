# Body model of dpm4d_torch (paper §2.4-2.5): four 6-joint DH limbs on a rigid torso.
# Read by dpm4d_torch.kinematics.body.load_body("default"). Lengths are fractions of
# `height` (mm) unless a key ends in _mm; angles are degrees.
#
# Torso frame (the `root` pose given to BodyModel.pose maps it to the camera frame):
#   origin = CAD-60 TORSO joint; x = the person's LEFT, y = towards the feet, z = from the
#   chest to the back. The identity root is an upright person facing the camera
#   (camera x right, y down, z forward): the person's left is then on the image right.
#   LEFT/RIGHT always mean the person's own left/right.
name: default
height: 1750.0

# Points of the torso frame, fractions of height.
neck: [0.0, -0.16, 0.0]
head_from_neck: [0.0, -0.10, 0.0]      # turned by the head rotation about the neck
shoulders:
  left: [0.10, -0.14, 0.0]
  right: [-0.10, -0.14, 0.0]
hips:
  left: [0.055, 0.13, 0.0]
  right: [-0.055, 0.13, 0.0]

# Limb link lengths [a2, a3] (upper arm / thigh, forearm / shin), fractions of height,
# and d6 (end effector beyond the wrist/ankle centre, frame 6 along z5).
limb_lengths:
  arm: [0.172, 0.157]
  leg: [0.245, 0.245]
end_offset:
  arm: 0.0
  leg: 0.0

# Base frame (frame 0) of every limb, as columns [x0, y0, z0] in the torso frame:
# x0 = down (the limb hanging at q = 0), y0 = the person's left, z0 = forward (joint-1 axis).
# q1 = abduction (+: towards the person's left), q2 = flexion (+: forward),
# q3 = elbow flexion (+: forearm forward) / knee (-: shin backward).
base_rotation:
  - [0.0, 1.0, 0.0]
  - [1.0, 0.0, 0.0]
  - [0.0, 0.0, -1.0]

# Standard DH rows [theta_offset, d, a, alpha] (deg for angles). The strings a2, a3 and d6
# are filled in from limb_lengths / end_offset. Rows 4-6 are a spherical Z-Y-Z wrist; the
# offset of joint 5 keeps q = 0 away from the wrist singularity (theta5 = 0).
dh:
  - [0.0, 0.0, 0.0, 90.0]
  - [0.0, 0.0, a2, 0.0]
  - [0.0, 0.0, a3, 0.0]
  - [0.0, 0.0, 0.0, -90.0]
  - [90.0, 0.0, 0.0, 90.0]
  - [0.0, d6, 0.0, 0.0]

# Joint limits [low, high] deg per joint q1..q6 (used to reject IK solutions) and the
# narrower natural ranges the synthetic generator samples from.
limits:
  left_arm:   [[-30, 170], [-60, 170], [0, 150], [-90, 90], [-80, 80], [-90, 90]]
  right_arm:  [[-170, 30], [-60, 170], [0, 150], [-90, 90], [-80, 80], [-90, 90]]
  left_leg:   [[-30, 60], [-30, 120], [-140, 0], [-45, 45], [-45, 45], [-45, 45]]
  right_leg:  [[-60, 30], [-30, 120], [-140, 0], [-45, 45], [-45, 45], [-45, 45]]
natural:
  left_arm:   [[-10, 80], [-40, 110], [5, 130], [-45, 45], [-45, 45], [-45, 45]]
  right_arm:  [[-80, 10], [-40, 110], [5, 130], [-45, 45], [-45, 45], [-45, 45]]
  left_leg:   [[-5, 25], [-15, 80], [-100, -2], [-20, 20], [-20, 20], [-20, 20]]
  right_leg:  [[-25, 5], [-15, 80], [-100, -2], [-20, 20], [-20, 20], [-20, 20]]
# Swivel of each limb about its base -> end-effector line (the human arm's 7th freedom).
swivel_limits:
  arm: [-90, 90]
  leg: [-45, 45]
swivel_natural:
  arm: [-40, 40]
  leg: [-20, 20]

# Polisphere radii (fractions of height) at the articulations; spheres between two
# articulations interpolate linearly (dpm4d_torch.kinematics.polisphere places them).
radii:
  head: 0.060
  neck: 0.030
  torso: 0.080
  shoulder: 0.030
  elbow: 0.024
  hand: 0.025
  hip: 0.045
  knee: 0.032
  foot: 0.028
spheres_per_link: 5

# Which joints (CAD-60 names, dpm4d_torch.joints; a `joint_order:` list here would give another
# order of the 15) each limb gives [base, middle, end].
limbs:
  left_arm: [LEFT_SHOULDER, LEFT_ELBOW, LEFT_HAND]
  right_arm: [RIGHT_SHOULDER, RIGHT_ELBOW, RIGHT_HAND]
  left_leg: [LEFT_HIP, LEFT_KNEE, LEFT_FOOT]
  right_leg: [RIGHT_HIP, RIGHT_KNEE, RIGHT_FOOT]

# How far (fraction of height) each joint lifted from depth lies behind the observed
# surface at its pixel (lifting adds it along the viewing ray). Medians of (true z - robust
# depth) over 200 random poses of this body rendered as polispheres (configs/body/polisphere.yaml
# layout): the torso grid's radius dominates at the shoulders and hips.
surface_offset:
  HEAD: 0.058
  NECK: 0.071
  TORSO: 0.082
  LEFT_SHOULDER: 0.076
  RIGHT_SHOULDER: 0.076
  LEFT_HAND: 0.024
  RIGHT_HAND: 0.024
  LEFT_HIP: 0.080
  RIGHT_HIP: 0.080
  LEFT_FOOT: 0.058
  RIGHT_FOOT: 0.058
