# The 26-part PARSE model of Yang & Ramanan (pose-release v1.3 / v1.4, PARSE_model.mat).
#
# Tree: the published parents (1-based, 0 = root)
#   0 1 2 3 4 5 6 3 8 9 10 11 12 13 2 15 16 17 18 15 20 21 22 23 24 25
# written here by name; part k below is part k+1 of the .mat file (order is significant:
# parts[k] is components{1}(k+1), and parents precede their children).
#
# Which part is which -- evidence. Mean shape of v1.4 PARSE_model.mat, chaining from the
# root the anchors defs(j).anchor(1:2) averaged over every valid (parent type, child type)
# defid (cells, x right, y down, root at 0,0); v1.3 gives the same picture:
#    1 (0.00, 0.00)  topmost point                                  -> head
#    2 (0.96, 5.31)  below it, between both arms                    -> neck
#    3 (0.40, 6.67) and 15 (3.52, 6.67): same height, either side   -> shoulders
#    3-4-5-6-7 ends (2.85, 13.0); 15-16-17-18-19 ends (8.94, 13.2): -> arms;
#      4 (1.04, 9.15) is the midpoint of 3 and 5 (0.88, 9.09), 6 (2.35, 12.38) of 5 and 7
#      (2.10, 12.25)                                               -> upper-arm / forearm mids
#    8 (1.61, 9.79), 9 (2.70, 12.70) lie at 1/3 and 2/3 of shoulder 3 -> 10 (3.84, 15.93):
#      (1.55, 9.76), (2.69, 12.84): two torso points, 10 is the hip (20, 21 -> 22 likewise)
#    11 (3.75, 19.32) is the midpoint of 10 and 12 (3.75, 22.71); 13 (4.19, 26.16) of 12 and
#      14 (4.97, 29.27), the lowest point of its chain               -> thigh mid, knee, shin mid, ankle
# Parts 3-14 lie image-left of parts 15-26 (see the mean-shape figure made by
# tests/model/test_skeleton.py's geometry test). PARSE labels are person-centric and its
# people face the camera, so the image-left chain is the person's RIGHT side.
# Checked by tests/model/test_skeleton.py (mean shape vs. these joint weights).
name: parse26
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
  - {name: right_thigh,       parent: right_hip,         side: right}
  - {name: right_knee,        parent: right_thigh,       side: right}
  - {name: right_shin,        parent: right_knee,        side: right}
  - {name: right_ankle,       parent: right_shin,        side: right}
  - {name: left_shoulder,     parent: neck,              side: left}
  - {name: left_upper_arm,    parent: left_shoulder,     side: left}
  - {name: left_elbow,        parent: left_upper_arm,    side: left}
  - {name: left_forearm,      parent: left_elbow,        side: left}
  - {name: left_wrist,        parent: left_forearm,      side: left}
  - {name: left_torso_upper,  parent: left_shoulder,     side: left}
  - {name: left_torso_lower,  parent: left_torso_upper,  side: left}
  - {name: left_hip,          parent: left_torso_lower,  side: left}
  - {name: left_thigh,        parent: left_hip,          side: left}
  - {name: left_knee,         parent: left_thigh,        side: left}
  - {name: left_shin,         parent: left_knee,         side: left}
  - {name: left_ankle,        parent: left_shin,         side: left}
flip_pairs:
  - [right_shoulder, left_shoulder]
  - [right_upper_arm, left_upper_arm]
  - [right_elbow, left_elbow]
  - [right_forearm, left_forearm]
  - [right_wrist, left_wrist]
  - [right_torso_upper, left_torso_upper]
  - [right_torso_lower, left_torso_lower]
  - [right_hip, left_hip]
  - [right_thigh, left_thigh]
  - [right_knee, left_knee]
  - [right_shin, left_shin]
  - [right_ankle, left_ankle]
# Part points as weighted means of dataset joints (weights sum to 1; "a/b" fractions allowed).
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
    right_thigh: {RIGHT_HIP: 1/2, RIGHT_KNEE: 1/2}
    right_knee: {RIGHT_KNEE: 1}
    right_shin: {RIGHT_KNEE: 1/2, RIGHT_ANKLE: 1/2}
    right_ankle: {RIGHT_ANKLE: 1}
    left_shoulder: {LEFT_SHOULDER: 1}
    left_upper_arm: {LEFT_SHOULDER: 1/2, LEFT_ELBOW: 1/2}
    left_elbow: {LEFT_ELBOW: 1}
    left_forearm: {LEFT_ELBOW: 1/2, LEFT_WRIST: 1/2}
    left_wrist: {LEFT_WRIST: 1}
    left_torso_upper: {LEFT_SHOULDER: 2/3, LEFT_HIP: 1/3}
    left_torso_lower: {LEFT_SHOULDER: 1/3, LEFT_HIP: 2/3}
    left_hip: {LEFT_HIP: 1}
    left_thigh: {LEFT_HIP: 1/2, LEFT_KNEE: 1/2}
    left_knee: {LEFT_KNEE: 1}
    left_shin: {LEFT_KNEE: 1/2, LEFT_ANKLE: 1/2}
    left_ankle: {LEFT_ANKLE: 1}
  # CAD-60: HEAD is the head centre (PARSE's is the top of the head), HAND/FOOT stand for
  # wrist/ankle.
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
    right_thigh: {RIGHT_HIP: 1/2, RIGHT_KNEE: 1/2}
    right_knee: {RIGHT_KNEE: 1}
    right_shin: {RIGHT_KNEE: 1/2, RIGHT_FOOT: 1/2}
    right_ankle: {RIGHT_FOOT: 1}
    left_shoulder: {LEFT_SHOULDER: 1}
    left_upper_arm: {LEFT_SHOULDER: 1/2, LEFT_ELBOW: 1/2}
    left_elbow: {LEFT_ELBOW: 1}
    left_forearm: {LEFT_ELBOW: 1/2, LEFT_HAND: 1/2}
    left_wrist: {LEFT_HAND: 1}
    left_torso_upper: {LEFT_SHOULDER: 2/3, LEFT_HIP: 1/3}
    left_torso_lower: {LEFT_SHOULDER: 1/3, LEFT_HIP: 2/3}
    left_hip: {LEFT_HIP: 1}
    left_thigh: {LEFT_HIP: 1/2, LEFT_KNEE: 1/2}
    left_knee: {LEFT_KNEE: 1}
    left_shin: {LEFT_KNEE: 1/2, LEFT_FOOT: 1/2}
    left_ankle: {LEFT_FOOT: 1}
# Evaluation joints from part points (null: the model has no part for that joint).
to_joints:
  parse:
    RIGHT_ANKLE: {right_ankle: 1}
    RIGHT_KNEE: {right_knee: 1}
    RIGHT_HIP: {right_hip: 1}
    LEFT_HIP: {left_hip: 1}
    LEFT_KNEE: {left_knee: 1}
    LEFT_ANKLE: {left_ankle: 1}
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
    TORSO: null          # no torso-centre part; not an evaluated joint
    LEFT_SHOULDER: {left_shoulder: 1}
    LEFT_ELBOW: {left_elbow: 1}
    RIGHT_SHOULDER: {right_shoulder: 1}
    RIGHT_ELBOW: {right_elbow: 1}
    LEFT_HIP: {left_hip: 1}
    LEFT_KNEE: {left_knee: 1}
    RIGHT_HIP: {right_hip: 1}
    RIGHT_KNEE: {right_knee: 1}
    LEFT_HAND: {left_wrist: 1}
    RIGHT_HAND: {right_wrist: 1}
    LEFT_FOOT: {left_ankle: 1}
    RIGHT_FOOT: {right_ankle: 1}
