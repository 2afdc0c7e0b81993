# @package _global_
# Section 3.3 of the paper: seconds per 320x240 frame of the original 26-part RGB DPM and
# the proposed 10-part RGB-D pipeline (MSER + detection + 3-D + kinematics), measured in
# the same run on the same frames (the paper: 99 frames, 9.21 s and 7.26 s per frame on a
# Windows 7 machine with 4 GB RAM). python eval.py +experiment=timing
experiment:
  name: timing
  title: "Time complexity (section 3.3): seconds per 320x240 frame"
  data_note: >-
    Frames from the synthetic Kinect-like set (320x240, CAD-60 layout); both models are
    the Table 2 models (same training configs, so a shared model_cache reuses them).
  common: [data=synthetic]
  model_cache: null
  columns: []
  timing: true             # the report leads with seconds per frame
  rows:
    - {name: dpm, label: "DPM (26 parts, RGB)",
       overrides: [model=dpm26_rgb, features=hog, segmentation.train=false, segmentation.test=false]}
    - {name: ours, label: "Ours (10 parts, RGB-D)",
       overrides: [model=dpm10_rgbd, features=hog_rgbd, segmentation.train=true, segmentation.test=true]}
  compare: [dpm, ours]
  paper:
    source: "Martinez et al. (VISIGRAPP 2017), section 3.3"
    seconds_per_frame: {dpm: 9.21, ours: 7.26}

# the paper timed 99 frames; the run's eval settings apply to every row
eval:
  max_frames: 99
