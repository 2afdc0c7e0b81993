# A 14-part model: the 14 PARSE joints as parts (Yang & Ramanan's 14-part variant), with
# the tree of parse26.yaml contracted over its in-between parts (upper-arm/forearm mids,
# the two torso points, thigh/shin mids): head -> neck -> shoulders -> elbow -> wrist,
# shoulder -> hip -> knee -> ankle. Parents precede children.
name: dpm14
parts:
  - {name: head,           parent: null,           side: center}
  - {name: neck,           parent: head,           side: center}
  - {name: right_shoulder, parent: neck,           side: right}
  - {name: right_elbow,    parent: right_shoulder, side: right}
  - {name: right_wrist,    parent: right_elbow,    side: right}
  - {name: right_hip,      parent: right_shoulder, side: right}
  - {name: right_knee,     parent: right_hip,      side: right}
  - {name: right_ankle,    parent: right_knee,     side: right}
  - {name: left_shoulder,  parent: neck,           side: left}
  - {name: left_elbow,     parent: left_shoulder,  side: left}
  - {name: left_wrist,     parent: left_elbow,     side: left}
  - {name: left_hip,       parent: left_shoulder,  side: left}
  - {name: left_knee,      parent: left_hip,       side: left}
  - {name: left_ankle,     parent: left_knee,      side: left}
flip_pairs:
  - [right_shoulder, left_shoulder]
  - [right_elbow, left_elbow]
  - [right_wrist, left_wrist]
  - [right_hip, left_hip]
  - [right_knee, left_knee]
  - [right_ankle, left_ankle]
from_joints:
  parse:
    head: {HEAD_TOP: 1}
    neck: {NECK: 1}
    right_shoulder: {RIGHT_SHOULDER: 1}
    right_elbow: {RIGHT_ELBOW: 1}
    right_wrist: {RIGHT_WRIST: 1}
    right_hip: {RIGHT_HIP: 1}
    right_knee: {RIGHT_KNEE: 1}
    right_ankle: {RIGHT_ANKLE: 1}
    left_shoulder: {LEFT_SHOULDER: 1}
    left_elbow: {LEFT_ELBOW: 1}
    left_wrist: {LEFT_WRIST: 1}
    left_hip: {LEFT_HIP: 1}
    left_knee: {LEFT_KNEE: 1}
    left_ankle: {LEFT_ANKLE: 1}
  cad60:
    head: {HEAD: 1}
    neck: {NECK: 1}
    right_shoulder: {RIGHT_SHOULDER: 1}
    right_elbow: {RIGHT_ELBOW: 1}
    right_wrist: {RIGHT_HAND: 1}
    right_hip: {RIGHT_HIP: 1}
    right_knee: {RIGHT_KNEE: 1}
    right_ankle: {RIGHT_FOOT: 1}
    left_shoulder: {LEFT_SHOULDER: 1}
    left_elbow: {LEFT_ELBOW: 1}
    left_wrist: {LEFT_HAND: 1}
    left_hip: {LEFT_HIP: 1}
    left_knee: {LEFT_KNEE: 1}
    left_ankle: {LEFT_FOOT: 1}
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
    TORSO: null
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
