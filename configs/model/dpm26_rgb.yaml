# Mixture of parts: 26-part PARSE tree (Yang & Ramanan), RGB HOG.
# Built by dpm4d_torch.model.dpm.build_estimator (fresh templates, springs [.01 0 .01 0]);
# hydra: instantiate(cfg.model, backbone=instantiate(cfg.features)).
_target_: dpm4d_torch.model.dpm.build_estimator
skeleton: parse26        # configs/skeleton/parse26.yaml
features: hog        # configs/features/hog.yaml, the backbone this model expects
num_types: 6         # mixture types per part (T)
filter_size: 5       # template size in cells (fs x fs)
interval: 5          # pyramid levels per octave
