# MPII Human Pose (16 joints in the order of the list format's `joints`; left and right are
# the person's own sides) -> the CAD-60 joint set, read by dpm4d_torch.data.joint_maps (see
# coco17.yaml for the rules). HEAD: midpoint of head top and upper neck (the head's centre,
# CAD-60's head joint); NECK: the thorax point between the shoulders (where CAD-60's neck
# joint sits); TORSO: midpoint of thorax and pelvis.
name: mpii16
target: cad60
source: [r_ankle, r_knee, r_hip, l_hip, l_knee, l_ankle, pelvis, thorax, upper_neck,
         head_top, r_wrist, r_elbow, r_shoulder, l_shoulder, l_elbow, l_wrist]
joints:
  HEAD: {head_top: 1/2, upper_neck: 1/2}
  NECK: {thorax: 1}
  TORSO: {thorax: 1/2, pelvis: 1/2}
  LEFT_SHOULDER: {l_shoulder: 1}
  LEFT_ELBOW: {l_elbow: 1}
  RIGHT_SHOULDER: {r_shoulder: 1}
  RIGHT_ELBOW: {r_elbow: 1}
  LEFT_HIP: {l_hip: 1}
  LEFT_KNEE: {l_knee: 1}
  RIGHT_HIP: {r_hip: 1}
  RIGHT_KNEE: {r_knee: 1}
  LEFT_HAND: {l_wrist: 1}
  RIGHT_HAND: {r_wrist: 1}
  LEFT_FOOT: {l_ankle: 1}
  RIGHT_FOOT: {r_ankle: 1}
