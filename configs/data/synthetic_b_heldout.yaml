# Held-out test set of domain B (configs/data/synthetic_b.yaml): new people, rooms and videos of
# the same generator settings (another seed): 10 subjects x 6 videos x 4 frames (240 frames,
# 60 videos), every subject a test subject. For eval.py. Subject 4 of data=synthetic_b holds
# 3 videos.
defaults:
  - synthetic_b
  - _self_
root: ${oc.env:DPM4D_DATA,data}/synthetic_b_heldout
train_subjects: []
test_subjects: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
generate:
  subjects: 10
  videos: 6
  frames: 4
  seed: 111
  empty_frames: 0
  config: synthetic_b
