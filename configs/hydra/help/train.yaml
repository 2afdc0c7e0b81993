# `python train.py --help` / `dpm4d-train --help` (hydra's help template; selected in
# configs/train.yaml). `--cfg job` prints the whole composed config, `--hydra-help` hydra's flags.
app_name: train.py
header: "${hydra.help.app_name} (also dpm4d-train): train a pose model, a mixture of parts on RGB(-D) HOG (latent SVM), and write OUT/model.pt."
footer: |-
  The whole composed config, every key with its value: ${hydra.help.app_name} --cfg job
  Hydra's own flags (multirun, logging, ...): ${hydra.help.app_name} --hydra-help
template: |-
  ${hydra.help.header}

  Usage: ${hydra.help.app_name} [GROUP=OPTION ...] [KEY=VALUE ...] hydra.run.dir=OUT

  Writes OUT/model.pt (the estimator; read by eval.py, dpm4d-predict, dpm4d-detect), the
  training state OUT/train_state.pt (a second run resumes from it), log.jsonl, the pictures,
  and hydra's OUT/train.log. The data set of data=synthetic is generated on first use.

  Config groups (GROUP=OPTION; the default first):
    model         dpm10_rgbd, dpm14_rgb, dpm26_rgb: the part tree (10 parts RGB-D: the paper's; 26: PARSE)
    features      hog_rgbd, hog, hog_learned, conv: the backbone (default: the model's own)
    data          synthetic, synthetic_b, cad60, coco_keypoints, mpii (not synthetic_heldout, synthetic_b_heldout, synthetic_tune; test sets): the training set
    segmentation  mser: MSER depth segmentation (segmentation.train=false: off in training)
    train         default, reference: the training settings (reference: the published recipe)

  Common settings (KEY=VALUE):
    data.root=DIR                 the data set's folder (cad60: required)
    data.train_subjects=[1,2,3]   the subjects trained on
    train.rounds=N                stage-2 rounds (relabel, mine negatives, optimise)
    train.num_frames=N            train on at most N frames
    train.init_from=FILE.mat      start from a published pose-release model
    train.device=cuda             cpu | cuda | auto
    train.dtype=float64           float32 | float64
    train.progress=false          no tqdm bars
    train.verbose=false           progress messages at DEBUG (hidden; hydra.verbose=dpm4d_torch)
    hydra.run.dir=OUT             the output folder (default outputs/train/<date>_<time>)

  ${hydra.help.footer}
