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
