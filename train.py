"""Train a pose model: ``python train.py [group=option ...] hydra.run.dir=OUT``.

A thin entry point from a clone: the hydra app is :func:`dpm4d_torch.apps.train.main` (also
the ``dpm4d-train`` console script), which composes ``configs/train.yaml`` and calls
:func:`dpm4d_torch.training.run.run`, writing ``OUT/model.pt`` and friends.
"""

from dpm4d_torch.apps.train import main

if __name__ == "__main__":
    main()
