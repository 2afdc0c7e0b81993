# @package _global_
# Table 1 of the paper: MSER foreground segmentation (section 2.2) in training and/or
# testing, the proposed 10-part RGB-D model with kinematics, on "our dataset" (the
# synthetic own recordings stand in for it). python eval.py +experiment=table1
experiment:
  name: table1
  title: "Table 1: APK, PCK and error metrics for foreground segmentation"
  data_note: >-
    The paper's own RGB-D recordings are not public; the synthetic Kinect-like set
    (data=synthetic, CAD-60 layout) stands in for them.
  common: [data=synthetic, model=dpm10_rgbd, features=hog_rgbd]
  model_cache: null        # null: OUT/models; rows reuse a model.pt whose train config hash matches
  columns: ["B. training", "B. testing"]
  rows:
    - {name: model1, label: "1", columns: {B. training: "no", B. testing: "no"},
       overrides: [segmentation.train=false, segmentation.test=false]}
    - {name: model2, label: "2", columns: {B. training: "no", B. testing: "yes"},
       overrides: [segmentation.train=false, segmentation.test=true]}
    - {name: model3, label: "3", columns: {B. training: "yes", B. testing: "no"},
       overrides: [segmentation.train=true, segmentation.test=false]}
    - {name: model4, label: "4", columns: {B. training: "yes", B. testing: "yes"},
       overrides: [segmentation.train=true, segmentation.test=true]}
  # Quoted from ../shared/paper/optimized-4d-dpm-rgbd-polisphere.md, Table 1
  # (columns head, shoulder, wrist, hip, ankle, mean; APK/PCK in percent, error in pixels).
  paper:
    source: "Martinez et al. (VISIGRAPP 2017), Table 1"
    rows:
      model1:
        APK: {head: 100, shoulder: 100, wrist: 89.64, hip: 100, ankle: 100, mean: 97.92}
        PCK: {head: 100, shoulder: 100, wrist: 92.42, hip: 100, ankle: 100, mean: 98.48}
        error: {head: 4.22, shoulder: 3.66, wrist: 7.63, hip: 5.96, ankle: 4.43, mean: 5.18}
      model2:
        APK: {head: 100, shoulder: 100, wrist: 83.79, hip: 100, ankle: 100, mean: 96.75}
        PCK: {head: 100, shoulder: 100, wrist: 89.39, hip: 100, ankle: 100, mean: 97.87}
        error: {head: 4.54, shoulder: 3.61, wrist: 7.70, hip: 3.35, ankle: 3.77, mean: 4.59}
      model3:
        APK: {head: 100, shoulder: 100, wrist: 82.40, hip: 100, ankle: 100, mean: 96.49}
        PCK: {head: 100, shoulder: 100, wrist: 87.37, hip: 100, ankle: 100, mean: 97.47}
        error: {head: 3.03, shoulder: 4.49, wrist: 9.65, hip: 3.38, ankle: 3.09, mean: 4.72}
      model4:
        APK: {head: 100, shoulder: 100, wrist: 95.63, hip: 100, ankle: 100, mean: 99.12}
        PCK: {head: 100, shoulder: 100, wrist: 96.46, hip: 100, ankle: 100, mean: 99.29}
        error: {head: 2.55, shoulder: 4.70, wrist: 5.62, hip: 3.41, ankle: 2.64, mean: 3.78}
