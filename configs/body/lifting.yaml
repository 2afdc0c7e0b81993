# Settings of the lifting step (Algorithm 1 lines 11-12), read by
# dpm4d_torch.kinematics.lifting.load_lifting_settings() and used by make_lifter() (the
# evaluation pipeline's lifter). Field meanings: lifting.LiftingSettings. Units: mm, pixels, rad.
# The values equal LiftingSettings' defaults except scale_to_torso (one body config for
# subjects of any size, so the link lengths follow each frame's torso).
window: 5                 # robust depth window (px, odd)
band: 150.0               # near-mode band (mm)
near_quantile: 0.1
swivel_steps: 13          # coarse swivel samples per elbow branch
refine_steps: 9
refine_rounds: 1
free_scale: 50.0          # free-space cost: min(e, free_cap) / free_scale per sphere
free_cap: 300.0
occluded_weight: 0.1
occluded_free: 0.0
hole_cost: 1.0
background_cost: 6.0
tolerance: 15.0           # width of the on-surface reward (mm)
surface_bonus: 0.5
swivel_prior: 0.05
depth_search: 40.0        # hand/foot moved along its ray by up to this (mm)
base_depth_search: 80.0   # shoulder/hip likewise
depth_steps: 5
depth_prior: 0.0
scale_to_torso: true
mirrored_labels: false    # true for NITE labels that name the image side
retry_window: 15
implausible: 1.3
detected_weight: 2.0      # evidence of detected 2-D elbows/knees, where the model has them
detected_sigma: 5.0
detected_cap: 10.0
push_to_centre: true
