# The 15 CAD-60 skeleton joints, in the order of the skeleton files
# (../shared/refdata/cad60/FORMAT.md, "Joints (1-based)"). Names exactly as there.
# `group` is the evaluation column the joint is averaged into (left and right together);
# null = not evaluated (the paper's tables have no neck or torso column).
# CAD-60 names hands and feet; they are the wrist and ankle columns of the tables.
name: cad60
joints:
  - {name: HEAD, group: head}
  - {name: NECK, group: null}
  - {name: TORSO, group: null}
  - {name: LEFT_SHOULDER, group: shoulder}
  - {name: LEFT_ELBOW, group: elbow}
  - {name: RIGHT_SHOULDER, group: shoulder}
  - {name: RIGHT_ELBOW, group: elbow}
  - {name: LEFT_HIP, group: hip}
  - {name: LEFT_KNEE, group: knee}
  - {name: RIGHT_HIP, group: hip}
  - {name: RIGHT_KNEE, group: knee}
  - {name: LEFT_HAND, group: wrist}
  - {name: RIGHT_HAND, group: wrist}
  - {name: LEFT_FOOT, group: ankle}
  - {name: RIGHT_FOOT, group: ankle}
# Lines drawn between joints in the pictures (evaluation/plots.py).
bones:
  - [HEAD, NECK]
  - [NECK, TORSO]
  - [NECK, LEFT_SHOULDER]
  - [LEFT_SHOULDER, LEFT_ELBOW]
  - [LEFT_ELBOW, LEFT_HAND]
  - [NECK, RIGHT_SHOULDER]
  - [RIGHT_SHOULDER, RIGHT_ELBOW]
  - [RIGHT_ELBOW, RIGHT_HAND]
  - [TORSO, LEFT_HIP]
  - [LEFT_HIP, LEFT_KNEE]
  - [LEFT_KNEE, LEFT_FOOT]
  - [TORSO, RIGHT_HIP]
  - [RIGHT_HIP, RIGHT_KNEE]
  - [RIGHT_KNEE, RIGHT_FOOT]
  - [LEFT_HIP, RIGHT_HIP]
