# The default training plus the two additions of session 6 (docs/training.md, "Wrong-pose
# constraints and occluded copies"): every part of every positive must beat its best wrong
# placement by a margin (train.structured), and 30 % of the positives get a copy with a box
# in front of the legs (train.positives.occluders). python train.py train=structured
# The 26-part baseline keeps the reference's training through train.by_skeleton.
defaults:
  - default
  - _self_

structured:
  weight: 1.0
positives:
  occluders:
    copies: 0.3
