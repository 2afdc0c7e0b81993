# @package _global_
# Table 3 of the paper on CAD-60: the published PARSE model (pose-release v1.4, RGB,
# 26 parts; its parts mapped to the CAD-60 joints through configs/skeleton/parse26.yaml),
# the same DPM trained on the target data (DPM-t), and the proposed method.
# Raw CAD-60 is unavailable (../shared/refdata/cad60/FORMAT.md): a synthetic set written
# in the CAD-60 layout and read by data.cad60.CAD60Dataset stands in for it.
# python eval.py +experiment=table3   (real CAD-60: add data.root=DIR data.generate=null)
experiment:
  name: table3
  title: "Table 3: APK and PCK metrics on the CAD60 dataset"
  data_note: >-
    Raw CAD-60 could not be obtained; a synthetic set written in the CAD-60 file layout
    (CAD60Writer, read by CAD60Dataset) stands in for it, so the numbers are not CAD-60's.
  common: [data=synthetic, "data.root=${oc.env:DPM4D_DATA,data}/synthetic_cad60", data.generate.seed=60]
  model_cache: null
  columns: []
  rows:
    - {name: dpm, label: DPM, checkpoint: "shared:refdata/pose-release/v1.4/PARSE_model.mat",
       overrides: [model=dpm26_rgb, features=hog, segmentation.test=false]}
    # DPM-t: "the same" DPM trained on the target data: the published PARSE model fine-tuned
    # on the training subjects (its templates, springs and biases the starting point), each
    # round solved exactly in the dual as the reference does (train.sgd.solver=dual). The
    # full-batch Adam solver, the default for training from scratch, walks away from the
    # published optimum (PCK@0.1 mean 38.4 with the parse26 mining, 53.6 with the hardest
    # first); the dual solver gives 82.8 (docs/results).
    - {name: dpm_t, label: DPM-t,
       overrides: [model=dpm26_rgb, features=hog, segmentation.train=false, segmentation.test=false],
       train: ["train.init_from=shared:refdata/pose-release/v1.4/PARSE_model.mat", "train.sgd.solver=dual"]}
    - {name: ours, label: P. Method,
       overrides: [model=dpm10_rgbd, features=hog_rgbd, segmentation.train=true, segmentation.test=true]}
  compare: [dpm_t, ours]   # Fig. 7: DPM-t against the proposed method
  paper:
    source: "Martinez et al. (VISIGRAPP 2017), Table 3"
    rows:
      dpm:
        APK: {head: 47.42, shoulder: 66.69, wrist: 22.95, hip: 45.98, ankle: 47.10, mean: 46.02}
        PCK: {head: 62.00, shoulder: 70.50, wrist: 39.00, hip: 60.00, ankle: 57.50, mean: 57.80}
        error: {head: 17.35, shoulder: 14.10, wrist: 35.89, hip: 7.06, ankle: 19.57, mean: 18.79}
      dpm_t:
        APK: {head: 73.02, shoulder: 73.53, wrist: 32.26, hip: 66.33, ankle: 42.38, mean: 57.50}
        PCK: {head: 78.50, shoulder: 78.50, wrist: 44.50, hip: 70.50, ankle: 49.50, mean: 64.30}
        error: {head: 15.21, shoulder: 12.30, wrist: 31.02, hip: 6.64, ankle: 16.31, mean: 16.29}
      ours:
        APK: {head: 91.23, shoulder: 87.06, wrist: 51.63, hip: 86.21, ankle: 82.01, mean: 79.63}
        PCK: {head: 92.80, shoulder: 90.00, wrist: 66.00, hip: 89.00, ankle: 90.00, mean: 85.56}
        error: {head: 8.81, shoulder: 7.53, wrist: 19.25, hip: 6.05, ankle: 9.25, mean: 10.17}
