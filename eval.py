"""``python eval.py [overrides]``: evaluate a pose model (Algorithm 1, then PCK/APK/errors).

A thin entry point from a clone: the hydra app is :func:`dpm4d_torch.apps.eval.main` (also
the ``dpm4d-eval`` console script), which fills ``out_dir`` from ``hydra.run.dir`` and calls
:func:`dpm4d_torch.experiments.run`. Examples::

    python eval.py data=cad60 data.root=DIR data.test_subjects=[4] checkpoint=OUT/model.pt hydra.run.dir=OUT2
    python eval.py +experiment=table2 hydra.run.dir=outputs/table2
"""

from dpm4d_torch.apps.eval import main

if __name__ == "__main__":
    main()
