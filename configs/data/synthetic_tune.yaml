# Tuning draw of domain A (configs/data/synthetic.yaml): new people, rooms and videos of the same
# generator (seed 21), 6 subjects x 4 videos x 3 frames (72 frames), every subject a test subject.
# The evaluation-time settings (eval.parts_on_depth, the lifting's near_window / near_band) were
# chosen on it, so that the held-out sets and the test subjects stay untouched by that choice.
defaults:
  - synthetic
  - _self_
root: ${oc.env:DPM4D_DATA,data}/synthetic_tune
train_subjects: []
test_subjects: [1, 2, 3, 4, 5, 6]
generate:
  subjects: 6
  videos: 4
  frames: 3
  seed: 21
  empty_frames: 0
  config: synthetic
