"""dpm4d_torch: a differentiable PyTorch reimplementation of the 4D (RGB-D) deformable parts
model pose estimator of Martinez et al., *Optimized 4D DPM for Pose Estimation on RGBD
Channels using Polisphere Models* (VISIGRAPP 2017), built on the Yang & Ramanan flexible
mixture-of-parts model.

Conventions used throughout the package:

* images and feature maps are tensors ``(B, C, H, W)``;
* pixels are 0-based, x to the right, y down (the :mod:`dpm4d_torch.compat` module is the one
  place that speaks the reference's 1-based, H x W x C conventions);
* 3-D points are millimetres in the camera frame (x right, y down, z forward) unless a
  docstring says otherwise;
* float64 reproduces the published reference, float32 is the fast default.
"""

__version__ = "0.1.0"
