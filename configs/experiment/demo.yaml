# @package _global_
# `make demo` (python -m dpm4d_torch.demo): the proposed 10-part RGB-D model trained and
# evaluated on a small synthetic set, end to end in minutes on a CPU (small training
# settings: one stage-2 round, few positives; the numbers are a smoke level, not the paper's).
# python eval.py +experiment=demo hydra.run.dir=outputs/demo/run
experiment:
  name: demo
  title: "Demo: Algorithm 1 on a small synthetic RGB-D set"
  data_note: >-
    A small synthetic Kinect-like set (4 subjects, 1 video of 6 frames each; test subject 4)
    and deliberately short training: a smoke-level result, not a reproduction of the paper.
  common: [data=synthetic, "data.root=${oc.env:DPM4D_DATA,data}/demo", data.generate.subjects=4,
           data.generate.videos=1, data.generate.frames=6, data.generate.empty_frames=10,
           "data.train_subjects=[1,2,3]", "data.test_subjects=[4]"]
  model_cache: null
  columns: []
  only: [ours]             # rows to run (null: all; the demo's --with-parse runs the PARSE row too)
  rows:
    - {name: ours, label: "Ours (10 parts, RGB-D)",
       overrides: [model=dpm10_rgbd, features=hog_rgbd, segmentation.train=true, segmentation.test=true],
       train: [train.rounds=1, train.num_frames=12, train.stage1.steps=50, train.sgd.steps=30,
               train.negatives.random_windows=200, "train.positives.angles=[]", train.clusters.restarts=3,
               train.pictures=false, train.progress=false]}
    - {name: parse, label: "DPM (published PARSE model)", checkpoint: "shared:refdata/pose-release/v1.4/PARSE_model.mat",
       overrides: [model=dpm26_rgb, features=hog, segmentation.test=false]}
  compare: [parse, ours]
  paper:
    source: "Martinez et al. (VISIGRAPP 2017), Table 2 (Ours) and Table 3 (DPM, the published model on CAD-60)"
    rows:
      ours:
        APK: {head: 100, shoulder: 100, wrist: 95.63, hip: 100, ankle: 100, mean: 99.12}
        PCK: {head: 100, shoulder: 100, wrist: 96.46, hip: 100, ankle: 100, mean: 99.29}
        error: {head: 2.55, shoulder: 4.70, wrist: 5.62, hip: 3.41, ankle: 2.64, mean: 3.78}
      parse:
        APK: {head: 47.42, shoulder: 66.69, wrist: 22.95, hip: 45.98, ankle: 47.10, mean: 46.02}
        PCK: {head: 62.00, shoulder: 70.50, wrist: 39.00, hip: 60.00, ankle: 57.50, mean: 57.80}
        error: {head: 17.35, shoulder: 14.10, wrist: 35.89, hip: 7.06, ankle: 19.57, mean: 18.79}
