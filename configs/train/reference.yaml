# The reference's training (fmp-reference "Training") for every model: the default without the
# additions of this project (docs/training.md: wrong-pose constraints, occluded copies, part
# offsets): no wrong-pose constraints (train.structured), no occluded copies of the positives
# (train.positives.occluders), the box centres as part points (train.centre_offsets), no size band
# (train.part_size), its 4 rounds
# (the default's 6 are for the constraints), its C = 0.002 and its threshold (the positives'
# percentile, also after init_from).
# python train.py train=reference
# (The 26-part baseline gets this from train.by_skeleton whatever the train option.)
defaults:
  - default
  - _self_

structured:
  weight: 0.0
positives:
  occluders:
    copies: 0.0
rounds: 4
sgd:
  C: 0.002
thresh_at_most_published: false  # the reference's threshold: the positives' percentile only
centre_offsets: false    # the reference's joints: the part boxes' centres
part_size: false         # the reference has no size band
