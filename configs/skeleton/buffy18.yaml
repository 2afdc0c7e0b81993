# The 18-part BUFFY (upper body) model of Yang & Ramanan (pose-release, BUFFY_model.mat).
#
# Tree: the published parents (1-based, 0 = root)
#   0 1 2 3 4 5 6 3 8 9 2 11 12 13 14 11 16 17
# written here by name; parts[k] is components{1}(k+1) of the .mat file.
#
# Evidence. Mean shape of v1.4 BUFFY_model.mat (anchors averaged over the valid defids,
# chained from the root; cells, x right, y down); v1.3 gives the same picture:
#    1 (0.00, 0.00) topmost -> head;  2 (1.19, 4.95) -> neck
#    3 (-1.43, 6.83) and 11 (5.84, 6.60): either side of the neck -> shoulders
#    3-4-5-6-7 and 11-12-13-14-15: arms, 4 and 6 midway (4 (-1.22, 9.72) vs. mid(3, 5)
#      (-1.27, 9.69); 6 (0.32, 14.07) vs. mid(5, 7) (0.25, 14.23))
#    8 (-0.16, 9.92), 9 (1.39, 12.70) at 1/3 and 2/3 of shoulder 3 -> 10 (2.76, 15.61):
#      (-0.03, 9.76), (1.36, 12.68): two torso points and the torso's bottom corner, taken
#      as the hip (16, 17 -> 18 likewise). The bottom corners are 4.75 cells apart, the
#      shoulders 7.27: a torso narrowing to the waist.
# Parts 3-10 lie image-left of 11-18; as for PARSE (parse26.yaml) the image-left chain is
# taken as the person's right side (people facing the camera).
name: buffy18
parts:
  - {name: head,              parent: null,              side: center}
  - {name: neck,              parent: head,              side: center}
  - {name: right_shoulder,    parent: neck,              side: right}
  - {name: right_upper_arm,   parent: right_shoulder,    side: right}
  - {name: right_elbow,       parent: right_upper_arm,   side: right}
  - {name: right_forearm,     parent: right_elbow,       side: right}
  - {name: right_wrist,       parent: right_forearm,     side: right}
  - {name: right_torso_upper, parent: right_shoulder,    side: right}
  - {name: right_torso_lower, parent: right_torso_upper, side: right}
  - {name: right_hip,         parent: right_torso_lower, side: right}
  - {name: left_shoulder,     parent: neck,              side: left}
  - {name: left_upper_arm,    parent: left_shoulder,     side: left}
  - {name: left_elbow,        parent: left_upper_arm,    side: left}
  - {name: left_forearm,      parent: left_elbow,        side: left}
  - {name: left_wrist,        parent: left_forearm,      side: left}
  - {name: left_torso_upper,  parent: left_shoulder,     side: left}
  - {name: left_torso_lower,  parent: left_torso_upper,  side: left}
  - {name: left_hip,          parent: left_torso_lower,  side: left}
flip_pairs:
  - [right_shoulder, left_shoulder]
  - [right_upper_arm, left_upper_arm]
  - [right_elbow, left_elbow]
  - [right_forearm, left_forearm]
  - [right_wrist, left_wrist]
  - [right_torso_upper, left_torso_upper]
  - [right_torso_lower, left_torso_lower]
  - [right_hip, left_hip]
from_joints:
  parse:
    head: {HEAD_TOP: 1}
    neck: {NECK: 1}
    right_shoulder: {RIGHT_SHOULDER: 1}
    right_upper_arm: {RIGHT_SHOULDER: 1/2, RIGHT_ELBOW: 1/2}
    right_elbow: {RIGHT_ELBOW: 1}
    right_forearm: {RIGHT_ELBOW: 1/2, RIGHT_WRIST: 1/2}
    right_wrist: {RIGHT_WRIST: 1}
    right_torso_upper: {RIGHT_SHOULDER: 2/3, RIGHT_HIP: 1/3}
    right_torso_lower: {RIGHT_SHOULDER: 1/3, RIGHT_HIP: 2/3}
    right_hip: {RIGHT_HIP: 1}
    left_shoulder: {LEFT_SHOULDER: 1}
    left_upper_arm: {LEFT_SHOULDER: 1/2, LEFT_ELBOW: 1/2}
    left_elbow: {LEFT_ELBOW: 1}
    left_forearm: {LEFT_ELBOW: 1/2, LEFT_WRIST: 1/2}
    left_wrist: {LEFT_WRIST: 1}
    left_torso_upper: {LEFT_SHOULDER: 2/3, LEFT_HIP: 1/3}
    left_torso_lower: {LEFT_SHOULDER: 1/3, LEFT_HIP: 2/3}
    left_hip: {LEFT_HIP: 1}
  cad60:
    head: {HEAD: 1}
    neck: {NECK: 1}
    right_shoulder: {RIGHT_SHOULDER: 1}
    right_upper_arm: {RIGHT_SHOULDER: 1/2, RIGHT_ELBOW: 1/2}
    right_elbow: {RIGHT_ELBOW: 1}
    right_forearm: {RIGHT_ELBOW: 1/2, RIGHT_HAND: 1/2}
    right_wrist: {RIGHT_HAND: 1}
    right_torso_upper: {RIGHT_SHOULDER: 2/3, RIGHT_HIP: 1/3}
    right_torso_lower: {RIGHT_SHOULDER: 1/3, RIGHT_HIP: 2/3}
    right_hip: {RIGHT_HIP: 1}
    left_shoulder: {LEFT_SHOULDER: 1}
    left_upper_arm: {LEFT_SHOULDER: 1/2, LEFT_ELBOW: 1/2}
    left_elbow: {LEFT_ELBOW: 1}
    left_forearm: {LEFT_ELBOW: 1/2, LEFT_HAND: 1/2}
    left_wrist: {LEFT_HAND: 1}
    left_torso_upper: {LEFT_SHOULDER: 2/3, LEFT_HIP: 1/3}
    left_torso_lower: {LEFT_SHOULDER: 1/3, LEFT_HIP: 2/3}
    left_hip: {LEFT_HIP: 1}
# Upper body only: no knees or ankles.
to_joints:
  parse:
    RIGHT_ANKLE: null
    RIGHT_KNEE: null
    RIGHT_HIP: {right_hip: 1}
    LEFT_HIP: {left_hip: 1}
    LEFT_KNEE: null
    LEFT_ANKLE: null
    RIGHT_WRIST: {right_wrist: 1}
    RIGHT_ELBOW: {right_elbow: 1}
    RIGHT_SHOULDER: {right_shoulder: 1}
    LEFT_SHOULDER: {left_shoulder: 1}
    LEFT_ELBOW: {left_elbow: 1}
    LEFT_WRIST: {left_wrist: 1}
    NECK: {neck: 1}
    HEAD_TOP: {head: 1}
  cad60:
    HEAD: {head: 1}
    NECK: {neck: 1}
    TORSO: null
    LEFT_SHOULDER: {left_shoulder: 1}
    LEFT_ELBOW: {left_elbow: 1}
    RIGHT_SHOULDER: {right_shoulder: 1}
    RIGHT_ELBOW: {right_elbow: 1}
    LEFT_HIP: {left_hip: 1}
    LEFT_KNEE: null
    RIGHT_HIP: {right_hip: 1}
    RIGHT_KNEE: null
    LEFT_HAND: {left_wrist: 1}
    RIGHT_HAND: {right_wrist: 1}
    LEFT_FOOT: null
    RIGHT_FOOT: null
