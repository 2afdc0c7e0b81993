# COCO keypoints (17, the order of a person category's `keypoints` list; left and right
# are the person's own sides) -> the CAD-60 joint set (configs/skeleton/joint_sets/cad60.yaml),
# read by dpm4d_torch.data.joint_maps. A joint is a weighted mean of source keypoints and is
# labelled only where every keypoint it uses is labelled (v > 0); null: COCO has nothing for it.
# COCO labels no head centre, neck or torso: HEAD is the midpoint of the ears (the head's
# centre seen from the front), NECK the midpoint of the shoulders (where CAD-60's neck
# joint sits), TORSO the mean of shoulders and hips. None of these three is in the
# real-photo metric (shoulders ... ankles); they give training positives their head,
# neck and torso parts.
name: coco17
target: cad60
source: [nose, left_eye, right_eye, left_ear, right_ear, left_shoulder, right_shoulder,
         left_elbow, right_elbow, left_wrist, right_wrist, left_hip, right_hip,
         left_knee, right_knee, left_ankle, right_ankle]
joints:
  HEAD: {left_ear: 1/2, right_ear: 1/2}
  NECK: {left_shoulder: 1/2, right_shoulder: 1/2}
  TORSO: {left_shoulder: 1/4, right_shoulder: 1/4, left_hip: 1/4, right_hip: 1/4}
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
