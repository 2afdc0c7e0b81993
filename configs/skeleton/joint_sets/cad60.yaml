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
