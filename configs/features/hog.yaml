# The reference's 32-d RGB HOG (dpm4d_torch.features.backbone.HogBackbone), 32 channels.
_target_: dpm4d_torch.features.backbone.HogBackbone
sbin: 4          # cell size in pixels (4 for the PARSE models, 8 for BUFFY)
