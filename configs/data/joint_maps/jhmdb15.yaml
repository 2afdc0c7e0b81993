# JHMDB (15 puppet joints, COCO-style files: the order of the category's `keypoints`; left
# and right are the person's own sides) -> the CAD-60 joint set, read by
# dpm4d_torch.data.joint_maps (see coco17.yaml for the rules). JHMDB's head is the head's
# centre and its belly the torso's, as CAD-60's HEAD and TORSO.
name: jhmdb15
target: cad60
source: [neck, belly, head, right_shoulder, left_shoulder, right_hip, left_hip, right_elbow,
         left_elbow, right_knee, left_knee, right_wrist, left_wrist, right_ankle, left_ankle]
joints:
  HEAD: {head: 1}
  NECK: {neck: 1}
  TORSO: {belly: 1}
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
