# A learned, differentiable RGB-D feature (dpm4d_torch.features.backbone.ConvBackbone) on the HOG cell grid.
_target_: dpm4d_torch.features.backbone.ConvBackbone
sbin: 4
channels: 32        # output channels, the last one is the truncation channel (1 in the pyramid padding)
hidden: 16          # width of the hidden convolutions
pixel_layers: 1     # 3x3 convolutions at full resolution before the sbin x sbin average pooling
cell_layers: 2      # 3x3 convolutions at cell resolution
use_depth: true     # 4 input channels (rgb/255 - 0.5, depth in m) or 3 (rgb only)
seed: 0             # initialisation seed (null: torch's default initialisation)
