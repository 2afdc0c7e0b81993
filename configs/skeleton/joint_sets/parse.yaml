# The 14 PARSE (and LSP) joints in their standard annotation order. Left/right are the
# person's own sides (for a person facing the camera, the person's right is image-left).
# `group`: evaluation column (see cad60.yaml); the neck is not evaluated in the tables.
name: parse
joints:
  - {name: RIGHT_ANKLE, group: ankle}
  - {name: RIGHT_KNEE, group: knee}
  - {name: RIGHT_HIP, group: hip}
  - {name: LEFT_HIP, group: hip}
  - {name: LEFT_KNEE, group: knee}
  - {name: LEFT_ANKLE, group: ankle}
  - {name: RIGHT_WRIST, group: wrist}
  - {name: RIGHT_ELBOW, group: elbow}
  - {name: RIGHT_SHOULDER, group: shoulder}
  - {name: LEFT_SHOULDER, group: shoulder}
  - {name: LEFT_ELBOW, group: elbow}
  - {name: LEFT_WRIST, group: wrist}
  - {name: NECK, group: null}
  - {name: HEAD_TOP, group: head}
# Lines drawn between joints in the pictures (evaluation/plots.py).
bones:
  - [HEAD_TOP, NECK]
  - [NECK, RIGHT_SHOULDER]
  - [RIGHT_SHOULDER, RIGHT_ELBOW]
  - [RIGHT_ELBOW, RIGHT_WRIST]
  - [NECK, LEFT_SHOULDER]
  - [LEFT_SHOULDER, LEFT_ELBOW]
  - [LEFT_ELBOW, LEFT_WRIST]
  - [RIGHT_SHOULDER, RIGHT_HIP]
  - [RIGHT_HIP, RIGHT_KNEE]
  - [RIGHT_KNEE, RIGHT_ANKLE]
  - [LEFT_SHOULDER, LEFT_HIP]
  - [LEFT_HIP, LEFT_KNEE]
  - [LEFT_KNEE, LEFT_ANKLE]
  - [RIGHT_HIP, LEFT_HIP]
