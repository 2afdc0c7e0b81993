# Held-out test set of domain A (configs/data/synthetic.yaml): new people, rooms and videos of
# the same generator (another seed), more of them than its test subject has: 10 subjects x 6
# videos x 4 frames (240 frames, 60 videos), every subject a test subject. For eval.py: the
# accuracy of a model trained on A over the range of scenes A's settings draw, and of a model
# trained elsewhere on A. Subject 4 of data=synthetic holds 3 videos.
defaults:
  - synthetic
  - _self_
root: ${oc.env:DPM4D_DATA,data}/synthetic_heldout
train_subjects: []
test_subjects: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
generate:
  subjects: 10
  videos: 6
  frames: 4
  seed: 11
  empty_frames: 0
  config: synthetic
