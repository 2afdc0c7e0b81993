# The paper's 10-part model (section 2.3, Figure 1): head, neck, left/right shoulder,
# left/right hand, left/right hip, left/right foot. Elbows and knees are not parts: they
# come from inverse kinematics (section 2.5), so they map to null in `to_joints`.
# Tree: the parse26 tree contracted over the parts this model lacks: head -> neck ->
# shoulders -> hand, shoulder -> hip -> foot. Parents precede children.
name: dpm10
parts:
  - {name: head,           parent: null,           side: center}
  - {name: neck,           parent: head,           side: center}
  - {name: left_shoulder,  parent: neck,           side: left}
  - {name: right_shoulder, parent: neck,           side: right}
  - {name: left_hand,      parent: left_shoulder,  side: left}
  - {name: right_hand,     parent: right_shoulder, side: right}
  - {name: left_hip,       parent: left_shoulder,  side: left}
  - {name: right_hip,      parent: right_shoulder, side: right}
  - {name: left_foot,      parent: left_hip,       side: left}
  - {name: right_foot,     parent: right_hip,      side: right}
flip_pairs:
  - [left_shoulder, right_shoulder]
  - [left_hand, right_hand]
  - [left_hip, right_hip]
  - [left_foot, right_foot]
from_joints:
  cad60:
    head: {HEAD: 1}
    neck: {NECK: 1}
    left_shoulder: {LEFT_SHOULDER: 1}
    right_shoulder: {RIGHT_SHOULDER: 1}
    left_hand: {LEFT_HAND: 1}
    right_hand: {RIGHT_HAND: 1}
    left_hip: {LEFT_HIP: 1}
    right_hip: {RIGHT_HIP: 1}
    left_foot: {LEFT_FOOT: 1}
    right_foot: {RIGHT_FOOT: 1}
  parse:
    head: {HEAD_TOP: 1}
    neck: {NECK: 1}
    left_shoulder: {LEFT_SHOULDER: 1}
    right_shoulder: {RIGHT_SHOULDER: 1}
    left_hand: {LEFT_WRIST: 1}
    right_hand: {RIGHT_WRIST: 1}
    left_hip: {LEFT_HIP: 1}
    right_hip: {RIGHT_HIP: 1}
    left_foot: {LEFT_ANKLE: 1}
    right_foot: {RIGHT_ANKLE: 1}
to_joints:
  cad60:
    HEAD: {head: 1}
    NECK: {neck: 1}
    TORSO: null
    LEFT_SHOULDER: {left_shoulder: 1}
    LEFT_ELBOW: null     # from kinematics
    RIGHT_SHOULDER: {right_shoulder: 1}
    RIGHT_ELBOW: null    # from kinematics
    LEFT_HIP: {left_hip: 1}
    LEFT_KNEE: null      # from kinematics
    RIGHT_HIP: {right_hip: 1}
    RIGHT_KNEE: null     # from kinematics
    LEFT_HAND: {left_hand: 1}
    RIGHT_HAND: {right_hand: 1}
    LEFT_FOOT: {left_foot: 1}
    RIGHT_FOOT: {right_foot: 1}
  parse:
    RIGHT_ANKLE: {right_foot: 1}
    RIGHT_KNEE: null
    RIGHT_HIP: {right_hip: 1}
    LEFT_HIP: {left_hip: 1}
    LEFT_KNEE: null
    LEFT_ANKLE: {left_foot: 1}
    RIGHT_WRIST: {right_hand: 1}
    RIGHT_ELBOW: null
    RIGHT_SHOULDER: {right_shoulder: 1}
    LEFT_SHOULDER: {left_shoulder: 1}
    LEFT_ELBOW: null
    LEFT_WRIST: {left_hand: 1}
    NECK: {neck: 1}
    HEAD_TOP: {head: 1}
