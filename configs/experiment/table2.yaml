# @package _global_
# Table 2 of the paper: the standard DPM (26 parts, RGB, 6 types) against the proposed
# model (10 parts, RGB-D, DH kinematics for elbows/knees, MSER in training and testing),
# both trained on the same samples of "our dataset" (the synthetic own recordings stand
# in). python eval.py +experiment=table2
experiment:
  name: table2
  title: "Table 2: APK, PCK and error metrics for the complete method"
  data_note: >-
    The paper's own RGB-D recordings are not public; the synthetic Kinect-like set
    (data=synthetic, CAD-60 layout) stands in for them.
  common: [data=synthetic]
  model_cache: null
  columns: []
  rows:
    - {name: dpm, label: DPM,
       overrides: [model=dpm26_rgb, features=hog, segmentation.train=false, segmentation.test=false]}
    - {name: ours, label: Ours,
       overrides: [model=dpm10_rgbd, features=hog_rgbd, segmentation.train=true, segmentation.test=true]}
  compare: [dpm, ours]     # the two models of the bar chart and the qualitative rows (Fig. 6)
  paper:
    source: "Martinez et al. (VISIGRAPP 2017), Table 2"
    rows:
      dpm:
        APK: {head: 100, shoulder: 100, wrist: 78.04, hip: 100, ankle: 100, mean: 95.60}
        PCK: {head: 100, shoulder: 100, wrist: 83.33, hip: 100, ankle: 100, mean: 96.66}
        error: {head: 4.48, shoulder: 6.29, wrist: 18.53, hip: 3.94, ankle: 4.25, mean: 7.49}
      ours:
        APK: {head: 100, shoulder: 100, wrist: 95.63, hip: 100, ankle: 100, mean: 99.12}
        PCK: {head: 100, shoulder: 100, wrist: 96.46, hip: 100, ankle: 100, mean: 99.29}
        error: {head: 2.55, shoulder: 4.70, wrist: 5.62, hip: 3.41, ankle: 2.64, mean: 3.78}
