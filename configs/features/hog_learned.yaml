# RGB-D HOG behind a learnable RGB front-end (dpm4d_torch.features.backbone.HogLearnedBackbone), 64 channels:
# per level, 1x1 colour mixing + per-channel 3x3 filter (initialised to the identity: equals hog_rgbd at the
# start), then the fixed, differentiable HOG; trained end to end with the templates (minibatch SGD).
_target_: dpm4d_torch.features.backbone.HogLearnedBackbone
sbin: 4
depth_scale: 0.25     # grey levels per mm for depth gradients (a 1 m step ~ a full-contrast RGB edge)
fill_iterations: 4    # rounds of normalised-convolution hole filling before the gradients
fill_radius: 2        # half-size of the fill window (pixels)
missing_channel: false # true: channel 63 = fraction of each cell with no depth (as in hog_rgbd)
