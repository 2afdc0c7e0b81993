# `python eval.py --help` / `dpm4d-eval --help` (hydra's help template; selected in
# configs/eval.yaml). `--cfg job` prints the whole composed config, `--hydra-help` hydra's flags.
app_name: eval.py
header: "${hydra.help.app_name} (also dpm4d-eval): evaluate a pose model on a test set (Algorithm 1, then PCK, APK and joint errors), or run an experiment (the paper's tables)."
footer: |-
  The whole composed config, every key with its value: ${hydra.help.app_name} --cfg job
  Hydra's own flags (multirun, logging, ...): ${hydra.help.app_name} --hydra-help
template: |-
  ${hydra.help.header}

  Usage: ${hydra.help.app_name} checkpoint=FILE [GROUP=OPTION ...] [KEY=VALUE ...] hydra.run.dir=OUT
         ${hydra.help.app_name} +experiment=NAME [KEY=VALUE ...] hydra.run.dir=OUT

  Writes OUT/metrics.json, OUT/report.md (the paper's table layout), the pictures,
  OUT/predictions.jsonl (every frame's predictions: python -m dpm4d_torch.evaluation.score
  recomputes metrics.json from it) and hydra's OUT/eval.log. An experiment writes one
  folder per row and the table over the rows, training the rows' models it does not find.

  Config groups (GROUP=OPTION; the default first):
    data          synthetic, synthetic_b, synthetic_heldout, synthetic_b_heldout, synthetic_tune, cad60, coco_keypoints, mpii: the test set
    segmentation  mser: MSER depth segmentation at test time (segmentation.test=false: off)
    experiment    table1, table2, table3, timing, crossdomain, demo (+experiment=NAME): the paper's
                  tables, the timing of section 3.3, the cross-domain benchmark, the small demo
  Groups an experiment trains its rows' models with (a checkpoint=FILE carries its own):
    model         dpm10_rgbd, dpm14_rgb, dpm26_rgb
    features      hog_rgbd, hog, hog_learned, conv
    train         default, reference: not chosen for an evaluation; the training settings of
                  the models an experiment trains (see train.py --help)

  Common settings (KEY=VALUE):
    checkpoint=FILE               OUT/model.pt of train.py, or a pose-release .mat
                                  (shared:refdata/pose-release/v1.4/PARSE_model.mat)
    data.root=DIR                 the test set's folder (cad60: required)
    data.test_subjects=[4]        the subjects tested on
    eval.max_frames=N             the first N test frames only
    eval.batch_size=N             frames per detector call
    eval.num_workers=N            data-loading processes (0: in the main process)
    eval.thresh=T                 detection threshold (default: the model's)
    eval.dtype=float64            float32 | float64
    eval.pictures=false           no pictures
    eval.progress=false           no tqdm bar
    hydra.run.dir=OUT             the output folder (default outputs/eval/<date>_<time>)

  ${hydra.help.footer}
