# python eval.py [overrides]: Algorithm 1 of the paper on a test set, then PCK / APK / errors.
# Writes ${out_dir}/metrics.json, report.md and the pictures (see dpm4d_torch.evaluation.run).
defaults:
  - model: dpm10_rgbd
  - features: hog_rgbd
  - data: synthetic
  - segmentation: mser
  - train: default
  - override hydra/help: eval
  - override hydra/job_logging: dpm4d
  - _self_

# A trained checkpoint (OUT/model.pt from train.py) or a published pose-release .mat
# (RGB models, e.g. shared:refdata/pose-release/v1.4/PARSE_model.mat; "shared:" is the
# ../shared folder of dpm4d_torch.paths.shared_dir()). null: an experiment trains its own.
checkpoint: null

# Filled by eval.py from hydra.run.dir when null.
out_dir: null

# Algorithm 1 lines 11-12 (kinematics.lifting.make_lifter): body model of the DH chains and
# polisphere (configs/body/<name>.yaml) and LiftingSettings fields (empty: the defaults).
kinematics:
  body: default
  settings: {}

eval:
  batch_size: 4          # frames per detect() call (equal-size frames only)
  num_workers: 2         # DataLoader worker processes (0: read in the main process)
  thresh: null           # detection threshold on the score of eq. 2; null: the model's own
  depth_support: 0.5     # RGB-D models: keep a detection only where this fraction of its parts has depth at
                         # its centre (after MSER: on the foreground); 0: off, null: the model's own (not the paper's)
  parts_on_depth: 0.1     # RGB-D models: the parts of parts_on_depth_joints are placed only where a reading (after MSER:
                         # the foreground) lies within this fraction of their box side of their box centre, or beyond the
                         # image (a hand drawn to a poster on the segmented-away wall moves back onto the person); 0: off
                         # (the reference; Tables 1-3 were measured without it). docs/results/crossdomain.md
  parts_on_depth_joints: [LEFT_HAND, RIGHT_HAND]  # the CAD-60 joints whose parts it constrains; null: every part
  occluded_floor: 0.9    # RGB-D models: where the raw depth holds a surface nearer than the segmented person by
                         # occluded_margin mm (a counter, a box), the parts of occluded_joints score at least this
                         # quantile of their own responses, so a hidden foot is placed by its spring
                         # (dpm4d_torch.inference.occluded_parts); 0: off (the reference; Tables 1-3 were measured
                         # without it). With the near hands in the test masks: the knees gain on every test set, PCK
                         # within 0.2 but on A's test subject (-0.6) and B's (+2.1) (docs/results/crossdomain.md)
  occluded_margin: 150.0 # mm
  occluded_joints: [LEFT_FOOT, RIGHT_FOOT]  # the CAD-60 joints whose parts it raises; null: every part
  part_size: auto        # RGB-D models: keep a detection only where its part box side at the depth under its parts
                         # lies in this band (mm; dpm4d_torch.inference.part_size); auto: the model's own (train.part_size),
                         # null: off, [low, high]: that band (not the paper's)
  alphas: [0.1, 0.2]     # PCK / APK thresholds, alpha * max(h, w) of the ground-truth box
  report_alpha: 0.1      # the alpha of the paper-layout table in report.md
  max_frames: null       # evaluate the first N test frames only (null: all)
  lift_candidates: 1     # detections per frame lifted to 3-D (IK elbows/knees); the rest get no
                         # elbows/knees for APK (the paper lifts the final pose only; its tables
                         # have no elbow/knee column). More costs lifting time per frame.
  dtype: float32         # float32 (fast) or float64 (the reference path)
  device: cpu            # cpu | cuda | cuda:N | auto (cuda when available): where the model runs; CUDA runs
                         # the tensor code (the C kernels are CPU only), MSER and the metrics stay on the CPU
  compile: null          # true: fuse the message-passing loops with torch.compile (same numbers;
                         # 10-35 s once per run) where the C kernel (inference/native, the default on
                         # CPU; DPM4D_NATIVE=0 turns it off) does not run; null: DPM4D_COMPILE
  progress: true         # tqdm progress bar
  pictures: true         # PR curves, qualitative grid, polisphere fits, bar chart
  qualitative_frames: 6  # frames in the qualitative grid
  seed: 0

hydra:
  run:
    dir: outputs/eval/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
