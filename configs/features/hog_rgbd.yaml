# RGB HOG (+) depth HOG on the same cells (dpm4d_torch.features.backbone.HogRGBDBackbone), 64 channels:
# groups rgb = 0..31, depth = 32..63; depth in mm registered to RGB, 0 = no reading.
_target_: dpm4d_torch.features.backbone.HogRGBDBackbone
sbin: 4
depth_scale: 0.25     # grey levels per mm for depth gradients (a 1 m step ~ a full-contrast RGB edge)
fill_iterations: 4    # rounds of normalised-convolution hole filling before the gradients
fill_radius: 2        # half-size of the fill window (pixels)
missing_channel: false # true: channel 63 = fraction of each cell with no depth (outside the MSER foreground, big holes);
                       # measured worse, also with the current defaults (seeds 0, 1 on every domain: docs/results/crossdomain.md)
