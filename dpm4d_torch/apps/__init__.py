"""The hydra applications: ``dpm4d-train`` and ``dpm4d-eval`` (``train.py`` / ``eval.py``).

The only modules of the package that import hydra: each composes its config from
:func:`dpm4d_torch.paths.config_dir` (the clone's ``configs/``, or the installed package's
copy ``dpm4d_torch/_configs``; an absolute path, so the apps find it whatever the working
folder: ``python train.py`` in a clone, ``python -m dpm4d_torch.apps.train`` and the
``dpm4d-train`` console script are the same app) and calls
the library's ``run(cfg)`` (:func:`dpm4d_torch.training.run.run`,
:func:`dpm4d_torch.evaluation.run.run`), which never imports hydra. ``--help`` prints the
app's description and config groups (``configs/hydra/help/<app>.yaml``); ``--cfg job`` the
whole composed config.
"""
