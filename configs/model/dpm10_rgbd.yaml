# Mixture of parts: 10-part tree of the paper (Fig. 1), RGB-D HOG (eq. 2: RGB and depth templates are the channel groups of one filter).
# Built by dpm4d_torch.model.dpm.build_estimator (fresh templates, springs [.01 0 .01 0]);
# hydra: instantiate(cfg.model, backbone=instantiate(cfg.features)).
_target_: dpm4d_torch.model.dpm.build_estimator
skeleton: dpm10        # configs/skeleton/dpm10.yaml
features: hog_rgbd        # configs/features/hog_rgbd.yaml, the backbone this model expects
num_types: 6         # mixture types per part (T)
filter_size: 5       # template size in cells (fs x fs)
interval: 5          # pyramid levels per octave
