# python train.py [group=option ...] [key=value ...] hydra.run.dir=OUT
# Trains a mixture-of-parts pose model (dpm4d_torch.training.run.run) and writes OUT/model.pt,
# OUT/model.mat, OUT/config.yaml, OUT/log.jsonl and the template/tree pictures.
defaults:
  - model: dpm10_rgbd
  - features: hog_rgbd
  - data: synthetic
  - segmentation: mser
  - train: default
  - override hydra/help: train
  - override hydra/job_logging: dpm4d
  - _self_

out_dir: null   # set by train.py from hydra.run.dir

hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
